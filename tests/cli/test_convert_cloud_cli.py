"""`mapqual convert MAP cloud.ply|.pcd|.las|.laz`: the occupied voxel centres with their probability,
read back with mapqual's own cloud readers."""

import json

import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.clouds.reader import read_cloud
from mapqual.formats.octomap.tree_files import write_ot
from mapqual.formats.products.grid_npz import save_grid_npz

RES = 0.1
ORIGIN = np.array([KEY_OFFSET - 4, KEY_OFFSET + 7, KEY_OFFSET - 2])  # x from -0.4, y 0.7, z -0.2 m
FORMATS = (".ply", ".pcd", ".las", ".laz")


@pytest.fixture
def small_map(tmp_path, rng):
    """A 9 x 6 x 5 log-odds grid, a quarter unknown, written as .npz and .ot."""
    v = rng.uniform(-3.0, 3.0, (9, 6, 5)).astype(np.float32)
    v[rng.random(v.shape) < 0.25] = np.nan
    grid = VoxelGrid(v, RES, ORIGIN, kind="logodds")
    save_grid_npz(grid, tmp_path / "map.npz")
    write_ot(tmp_path / "map.ot", grid, res=RES)
    return tmp_path, v


def expected(v, threshold):
    """Hand-computed: centre = (key - 32768 + 0.5) * res of each voxel with 1 / (1 + e^-l) > p̂."""
    p = 1.0 / (1.0 + np.exp(-v.astype(np.float64)))
    idx = np.argwhere(np.nan_to_num(p, nan=0.0) > threshold)
    centres = (idx + ORIGIN - KEY_OFFSET + 0.5) * RES
    return centres, p[tuple(idx.T)]


def sorted_rows(points, prob):
    order = np.lexsort(np.round(points / (RES / 2)).T[::-1])
    return points[order], prob[order]


@pytest.mark.parametrize("suffix", FORMATS)
@pytest.mark.parametrize("source", ["map.npz", "map.ot"])
def test_occupied_centres_and_probability_read_back(small_map, capsys, source, suffix):
    tmp, v = small_map
    out = tmp / f"cloud{suffix}"
    code, _, err = run_cli(["convert", tmp / source, out], capsys)
    assert code == 0, err
    (st,) = read_cloud(out)
    want_xyz, want_p = sorted_rows(*expected(v, 0.5))
    got_xyz, got_p = sorted_rows(st.points, np.asarray(st.fields["probability"]))
    assert len(got_xyz) == len(want_xyz) > 20
    if suffix in (".las", ".laz"):  # LAS stores millimetres: voxel centres of res 0.1 are whole mm
        np.testing.assert_allclose(got_xyz, want_xyz, rtol=0, atol=1e-9)
        assert "intensity" not in st.fields or not np.asarray(st.fields["intensity"]).any()
    else:
        np.testing.assert_array_equal(got_xyz, want_xyz)
    assert np.asarray(st.fields["probability"]).dtype == np.float32
    np.testing.assert_array_equal(got_p, want_p.astype(np.float32))
    assert source.encode() in out.read_bytes()[:20000]  # provenance names the map


def test_occ_threshold_and_provenance(small_map, capsys):
    tmp, v = small_map
    out = tmp / "hi.ply"
    code, _, err = run_cli(["convert", tmp / "map.npz", out, "--occ-threshold", "0.9"], capsys)
    assert code == 0, err
    (st,) = read_cloud(out)
    want_xyz, want_p = sorted_rows(*expected(v, 0.9))
    got_xyz, got_p = sorted_rows(st.points, np.asarray(st.fields["probability"]))
    np.testing.assert_array_equal(got_xyz, want_xyz)
    assert got_p.min() > 0.9 and np.array_equal(got_p, want_p.astype(np.float32))
    head = out.read_bytes()[:20000].decode("latin-1")
    prov = json.loads(head.split("comment mapqual provenance ", 1)[1].split("\n", 1)[0])
    assert prov["parameters"]["occ_threshold"] == 0.9 and prov["source"].endswith("map.npz")
    # again: mapqual's own cloud is replaced; somebody else's is not
    assert run_cli(["convert", tmp / "map.npz", out], capsys)[0] == 0
    theirs = tmp / "survey.las"
    theirs.write_bytes(b"LASF" + bytes(400))
    code, _, err = run_cli(["convert", tmp / "map.npz", theirs], capsys)
    assert code == 1 and "was not written by mapqual" in error_line(err)
    assert theirs.read_bytes() == b"LASF" + bytes(400)


def test_pruned_tree_leaves_give_each_voxel(tmp_path, capsys):
    pyoctomap = pytest.importorskip("pyoctomap")
    tree = pyoctomap.OcTree(RES)
    for i in range(2):  # the 8 voxels of one depth-15 node, all occupied: OctoMap prunes them to one leaf
        for j in range(2):
            for k in range(2):
                for _ in range(3):
                    tree.updateNode(np.array([0.05 + i * RES, 0.05 + j * RES, 0.05 + k * RES]), True)
    tree.updateNode(np.array([1.05, 0.05, 0.05]), False)  # one free voxel
    src = tmp_path / "pruned.ot"
    tree.write(str(src))
    assert tree.getNumLeafNodes() == 2  # the pruned node and the free voxel
    out = tmp_path / "pruned.pcd"
    code, _, err = run_cli(["convert", src, out], capsys)
    assert code == 0, err
    (st,) = read_cloud(out)
    want = np.array(
        [[0.05 + i * RES, 0.05 + j * RES, 0.05 + k * RES] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    got, _ = sorted_rows(st.points, np.asarray(st.fields["probability"]))
    np.testing.assert_allclose(got, sorted_rows(want, np.zeros(8))[0], rtol=0, atol=1e-12)
    l3 = tree.search(np.array([0.05, 0.05, 0.05])).getLogOdds()  # three hits (float32 sums)
    np.testing.assert_array_equal(st.fields["probability"], np.float32(1.0 / (1.0 + np.exp(-l3))))


def test_bad_requests_are_one_line_and_write_nothing(small_map, capsys):
    tmp, _ = small_map
    before = sorted(p.name for p in tmp.iterdir())
    code, _, err = run_cli(["convert", tmp / "map.npz", tmp / "none.ply", "--occ-threshold", "0.999"], capsys)
    assert code == 1 and "no voxel has p > 0.999; nothing written (lower --occ-threshold)" in error_line(err)
    code, _, err = run_cli(["convert", tmp / "map.npz", tmp / "x.pcd", "--occ-threshold", "1.5"], capsys)
    assert code == 1 and "--occ-threshold must be a probability in [0, 1); got 1.5" in error_line(err)
    code, _, err = run_cli(["convert", tmp / "map.npz", tmp / "m.ot", "--occ-threshold", "0.6"], capsys)
    assert code == 1 and "--occ-threshold applies to a cloud OUT" in error_line(err)
    code, _, err = run_cli(["convert", tmp / "map.npz", tmp / "x.e57"], capsys)
    assert code == 1 and "unknown output type '.e57'" in error_line(err)
    assert sorted(p.name for p in tmp.iterdir()) == before
