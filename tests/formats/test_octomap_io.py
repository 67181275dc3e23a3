"""OctoMap .ot/.bt files: mapqual <-> the real OctoMap (pyoctomap), both directions."""

import struct

import numpy as np
import pytest

from mapqual.core.base.errors import FormatError
from mapqual.core.base.grid import VoxelGrid, coord_to_key
from mapqual.formats.octomap import tree_files as io

pyoctomap = pytest.importorskip("pyoctomap")
RES = 0.1


def tree_with_scans(rng, n_scans=3, lazy=True, res=RES):
    t = pyoctomap.OcTree(res)
    for _ in range(n_scans):
        o = rng.uniform(-1, 1, 3)
        d = rng.normal(size=(700, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = (o + d * rng.uniform(0.5, 4.0, (700, 1))).astype(np.float32).astype(np.float64)
        t.insertPointCloud(p, o, 3.0, lazy, False)
    if lazy:
        t.updateInnerOccupancy()
    return t


def octomap_leaves(tree, res=RES):
    """(min-corner keys, depth, float32 log-odds), sorted, from pyoctomap's own leaf iterator."""
    rows = []
    for it in tree.begin_leafs():
        size = it.getSize()
        c = np.array(it.getCoordinate(), np.float64) - size / 2 + res / 2  # centre of the min voxel
        rows.append((*c, it.getDepth(), it.current_node.getLogOdds()))
    a = np.array(rows, np.float64).reshape(-1, 5)
    keys = coord_to_key(a[:, :3], res)
    order = np.lexsort(keys.T[::-1])
    return keys[order], a[order, 3].astype(np.int64), a[order, 4].astype(np.float32)


def sorted_leaves(lv):
    order = np.lexsort(lv.keys.T[::-1])
    return lv.keys[order], lv.depth[order], lv.values[order]


def assert_leaves_equal(a, b):
    assert len(a[0]) == len(b[0])
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.array_equal(a[2].view(np.uint32), b[2].view(np.uint32))


def test_ot_written_by_octomap_is_read_exactly(tmp_path, rng):
    tree = tree_with_scans(rng)
    path = tmp_path / "octomap.ot"
    tree.write(str(path))
    lv = io.read_octree_leaves(path)
    assert lv.tree_type == "OcTree" and lv.res == pytest.approx(RES) and lv.nodes == tree.size()
    assert_leaves_equal(sorted_leaves(lv), octomap_leaves(tree))


def test_ot_written_by_mapqual_is_read_by_octomap_and_byte_identical(tmp_path, rng):
    tree = tree_with_scans(rng)
    k, d, v = octomap_leaves(tree)
    assert np.all(d == 16)
    path = tmp_path / "mapqual.ot"
    io.write_ot(path, (k, v), res=RES)
    assert path.read_bytes() == bytes(tree.write())  # OctoMap's own serialisation, byte for byte
    back = pyoctomap.OcTree(RES).read(str(path))
    assert back is not None
    assert_leaves_equal(octomap_leaves(back), (k, d, v))
    # with provenance: OctoMap still reads it (header comment), mapqual returns it
    io.write_ot(path, (k, v), res=RES, provenance={"producer": "mapqual", "x": 1})
    assert pyoctomap.OcTree(RES).read(str(path)).getNumLeafNodes() == len(k)
    assert io.describe_octree(path)["provenance"]["x"] == 1


def test_bt_both_directions(tmp_path, rng):
    tree = tree_with_scans(rng)
    k, _, v = octomap_leaves(tree)
    mine = tmp_path / "mapqual.bt"
    io.write_bt(mine, (k, v), res=RES)
    ref = bytes(tree.writeBinary())  # max-likelihood + prune in memory, then write
    assert mine.read_bytes() == ref
    # OctoMap reads ours; its leaves (pruned, ML) equal what mapqual reads from OctoMap's
    back = pyoctomap.OcTree(RES)
    assert back.readBinary(str(mine))
    ref_leaves = octomap_leaves(back)
    assert np.any(ref_leaves[1] < 16)  # pruning happened
    lv = io.read_octree_leaves(mine)
    assert lv.binary
    assert_leaves_equal(sorted_leaves(lv), ref_leaves)
    # occupancy of every voxel preserved: occupied iff log-odds >= 0 (OctoMap's isNodeOccupied)
    g = lv.to_grid()
    idx = k - g.origin_key
    occ_file = g.values[tuple(idx.T)] > 0
    assert np.array_equal(occ_file, v >= 0)


def test_pruned_ot_like_octomap_server(tmp_path, rng):
    """lazy_eval=False prunes while inserting (octomap_server's default): leaves above depth 16."""
    tree = tree_with_scans(rng, n_scans=4, lazy=False)
    path = tmp_path / "server.ot"
    tree.write(str(path))
    lv = io.read_octree_leaves(path)
    ref = octomap_leaves(tree)
    assert np.any(ref[1] < 16)
    assert_leaves_equal(sorted_leaves(lv), ref)
    g = io.read_octree(path)
    # every voxel of the dense grid equals OctoMap's search at its centre
    sel = np.argwhere(g.known)[rng.choice(int(g.known.sum()), 400, replace=False)]
    for i, j, kk in sel:
        c = g.centers(np.array([i, j, kk]))
        assert np.float32(tree.search(c).getLogOdds()) == g.values[i, j, kk]
    assert g.known.sum() == lv.counts()["known"]
    # writing it back keeps the pruned leaves and OctoMap reads it
    out = tmp_path / "again.ot"
    io.write_ot(out, lv)
    assert out.read_bytes() == path.read_bytes()


def test_grid_kinds_written_as_trees(tmp_path):
    vals = np.full((4, 4, 4), np.nan, np.float32)
    vals[0, 0, 0] = 1.0
    vals[1, 2, 3] = 0.0
    g = VoxelGrid(vals, RES, [32768, 32770, 32760], kind="binary")
    io.write_ot(tmp_path / "b.ot", g)
    back = io.read_octree(tmp_path / "b.ot")
    assert back.known.sum() == 2 and back.occupied().sum() == 1
    assert back.values[tuple(np.array([0, 0, 0]) + g.origin_key - back.origin_key)] == io.CLAMP_MAX_LOG
    t = pyoctomap.OcTree(RES).read(str(tmp_path / "b.ot"))
    assert t.getNumLeafNodes() == 2


@pytest.mark.parametrize("cls", ["ColorOcTree", "OcTreeStamped"])
def test_other_tree_types_are_refused_by_name(tmp_path, cls):
    t = getattr(pyoctomap, cls)(RES)
    t.updateNode(np.array([0.05, 0.05, 0.05]), True)
    path = tmp_path / "other.ot"
    t.write(str(path))
    with pytest.raises(FormatError, match=cls):
        io.read_octree(path)


def test_truncated_and_foreign_files(tmp_path, rng):
    tree = tree_with_scans(rng, n_scans=1)
    bt = bytes(tree.writeBinary())
    ot = bytes(tree.write())
    (tmp_path / "cut.bt").write_bytes(bt[: len(bt) - 7])
    with pytest.raises(FormatError, match="cut.bt: truncated"):
        io.read_octree(tmp_path / "cut.bt")
    (tmp_path / "cut.ot").write_bytes(ot[: len(ot) // 2])
    with pytest.raises(FormatError, match="truncated"):
        io.read_octree(tmp_path / "cut.ot")
    (tmp_path / "head.bt").write_bytes(bt[:40])
    with pytest.raises(FormatError, match="head.bt"):
        io.read_octree(tmp_path / "head.bt")
    (tmp_path / "x.ot").write_text("hello\n")
    with pytest.raises(FormatError, match="not an OctoMap file"):
        io.read_octree(tmp_path / "x.ot")
    with pytest.raises(FormatError, match="not found"):
        io.read_octree(tmp_path / "missing.ot")
    # a wrong node count in the header is caught like OctoMap's size check
    bad = ot.replace(f"size {tree.size()}".encode(), f"size {tree.size() + 1}".encode())
    (tmp_path / "size.ot").write_bytes(bad)
    with pytest.raises(FormatError, match="size mismatch"):
        io.read_octree(tmp_path / "size.ot")


def test_legacy_binary_header(tmp_path, rng):
    tree = tree_with_scans(rng, n_scans=1)
    bt = bytes(tree.writeBinary())
    data = bt[bt.index(b"data\n") + 5 :]
    legacy = struct.pack("<idI", 3, RES, tree.size()) + data
    (tmp_path / "old.bt").write_bytes(legacy)
    ref = pyoctomap.OcTree(RES)
    assert ref.readBinary(str(tmp_path / "old.bt"))
    assert_leaves_equal(sorted_leaves(io.read_octree_leaves(tmp_path / "old.bt")), octomap_leaves(ref))


def test_describe(tmp_path, rng):
    tree = tree_with_scans(rng, n_scans=2)
    tree.write(str(tmp_path / "a.ot"))
    d = io.describe_octree(tmp_path / "a.ot")
    assert d["tree_type"] == "OcTree" and d["format"] == "ot"
    assert d["nodes"] == tree.size() and d["leaves"] == tree.getNumLeafNodes()
    mn, mx = tree.getMetricMin(), tree.getMetricMax()
    assert np.allclose(d["bbox_min"], mn, atol=1e-5) and np.allclose(d["bbox_max"], mx, atol=1e-5)
    assert d["voxels_known"] == d["leaves"] and d["pruned_leaves"] == 0
