"""OctoMap scan graphs: binary layout, .log parsing, OctoMap-exact node transforms.

References: pyoctomap (the real OctoMap): ``Pointcloud.writeBinary``/``readBinary`` for the
point block layout and ``Pointcloud.transform(x, y, z, roll, pitch, yaw)`` — the very call
graph2tree makes per node — for bit-exact map-frame points; hand-computed byte offsets.
"""

import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapqual.core.base.errors import FormatError
from mapqual.core.base.scan import Scan
from mapqual.formats.octomap.graph import GraphSource, describe_graph, read_graph, write_graph
from mapqual.formats.octomap.pose import Pose6D
from mapqual.formats.sources.registry import IngestOptions, detect_kind, open_scan_source

pyoctomap = pytest.importorskip("pyoctomap")


def _octomap_cloud(points):
    pc = pyoctomap.Pointcloud()
    for x, y, z in np.asarray(points, dtype=np.float32).tolist():
        pc.push_back(x, y, z)
    return pc


def _scans(rng, n=3, m=40):
    out = []
    for i in range(n):
        o = rng.normal(scale=5.0, size=3)
        q = Rotation.from_euler("xyz", rng.uniform(-np.pi, np.pi, 3)).as_quat()
        out.append(Scan(i, o, q, o + rng.normal(scale=10.0, size=(m, 3))))
    return out


def test_binary_layout_matches_octomap_pointcloud_and_hand_offsets(tmp_path, rng):
    scans = _scans(rng, n=2, m=5)
    f = tmp_path / "g.graph"
    write_graph(f, scans)
    raw = f.read_bytes()
    graph = read_graph(f)
    (n_nodes,) = struct.unpack_from("<I", raw, 0)
    assert n_nodes == 2
    # node 0's Pointcloud block, byte for byte what OctoMap writes for the same points
    ref = tmp_path / "pc.bin"
    _octomap_cloud(graph.nodes[0].points).writeBinary(str(ref))
    block = ref.read_bytes()
    assert len(block) == 4 + 5 * (4 + 24)
    assert raw[4 : 4 + len(block)] == block
    # then Pose6D: int32 3 + 3 doubles, int32 4 + 4 doubles (w x y z), then uint32 id
    pos = 4 + len(block)
    n3, x, y, z, n4, w, qx, qy, qz = struct.unpack_from("<i3di4d", raw, pos)
    assert (n3, n4) == (3, 4)
    np.testing.assert_allclose([x, y, z], scans[0].origin, atol=1e-5)
    q = np.array([qx, qy, qz, w])
    assert np.allclose(q, scans[0].orientation, atol=1e-6) or np.allclose(q, -scans[0].orientation, atol=1e-6)
    assert struct.unpack_from("<I", raw, pos + 64)[0] == 0
    # OctoMap reads the block back into the same points
    seg = tmp_path / "seg.bin"
    seg.write_bytes(raw[4 : 4 + len(block)])
    back = pyoctomap.Pointcloud()
    back.readBinary(str(seg))
    np.testing.assert_array_equal(back.to_numpy().astype(np.float32), graph.nodes[0].points)
    # edges: one chain edge, 80 bytes; the file ends there
    node_size = len(block) + 64 + 4  # both nodes hold 5 points
    (n_edges,) = struct.unpack_from("<I", raw, 4 + 2 * node_size)
    assert n_edges == 1 and len(raw) == 4 + 2 * node_size + 4 + 80
    first, second = struct.unpack_from("<II", raw, 4 + 2 * node_size + 4)
    assert (first, second) == (0, 1)
    assert struct.unpack_from("<d", raw, len(raw) - 8)[0] == 1.0


def test_map_frame_points_are_bit_identical_to_octomap(tmp_path, rng):
    """graph2tree calls scan->transform(node pose) per node: compare with pyoctomap's."""
    lines, nodes = ["# OctoMap scan-graph log"], []
    for _ in range(4):
        pose = [float(np.float32(v)) for v in (*rng.normal(scale=20, size=3), *rng.uniform(-3, 3, 3))]
        pts = rng.normal(scale=15, size=(300, 3)).astype(np.float32)
        nodes.append((pose, pts))
        lines.append("NODE " + " ".join(repr(v) for v in pose))
        lines += [" ".join(repr(float(c)) for c in p) for p in pts]
    f = tmp_path / "run.log"
    f.write_text("\n".join(lines) + "\n")
    scans = list(open_scan_source(f))
    assert len(scans) == 4
    for scan, (pose, pts) in zip(scans, nodes):
        pc = _octomap_cloud(pts)
        pc.transform(*pose)
        expected = pc.to_numpy().astype(np.float32)
        assert np.array_equal(scan.points.view(np.uint32), expected.view(np.uint32))
        np.testing.assert_allclose(scan.origin, pose[:3], rtol=1e-6, atol=1e-5)
        assert scan.points.dtype == np.float32


def test_pose_arithmetic_matches_octomap_for_many_poses(rng):
    pts = rng.normal(scale=30, size=(64, 3)).astype(np.float32)
    for _ in range(40):
        pose = (*rng.normal(scale=100, size=3), *rng.uniform(-4, 4, 3))
        pc = _octomap_cloud(pts)
        pc.transform(*[float(v) for v in pose])
        mine = Pose6D.from_euler(*pose).transform_points(pts)
        assert np.array_equal(mine, pc.to_numpy().astype(np.float32))


def test_scan_round_trip_and_describe(tmp_path, rng):
    scans = _scans(rng)
    f = tmp_path / "r.graph"
    write_graph(f, scans)
    assert detect_kind(f) == "graph"
    back = list(open_scan_source(f))
    for a, b in zip(scans, back):
        np.testing.assert_allclose(b.points, a.points, atol=5e-5)
        np.testing.assert_allclose(b.origin, a.origin, atol=1e-5)
    d = describe_graph(f)
    assert d["nodes"] == 3 and d["edges"] == 2 and d["points"] == 120 and d["format"] == "binary"
    allp = np.concatenate([s.points for s in scans])
    np.testing.assert_allclose(d["bbox"]["min"], allp.min(axis=0), atol=1e-4)
    expected_len = sum(np.linalg.norm(scans[i + 1].origin - scans[i].origin) for i in range(2))
    assert d["trajectory_length"] == pytest.approx(expected_len, abs=1e-4)
    assert (tmp_path / "r.graph.json").exists()


def test_source_options_every_start_end(tmp_path, rng):
    f = tmp_path / "o.graph"
    write_graph(f, _scans(rng, n=6, m=10))
    src = GraphSource(f, IngestOptions(every=2))
    assert [s.extra["node_id"] for s in src] == [0, 2, 4]
    assert src.summary.scans_read == 6 and src.summary.scans_kept == 3
    src = GraphSource(f, IngestOptions(start=0.15, end=0.45))  # nominal 0.1 s per node
    assert [s.stamp_ns for s in src] == [200_000_000, 300_000_000, 400_000_000]
    assert src.notes["outside --start/--end"].startswith("3 of 6 scans lie outside")


def test_log_parsing_rules_and_errors(tmp_path):
    f = tmp_path / "a.log"
    f.write_text(
        "# comment\n\nNODE 0 0 0 0 0 0\n1 2 3\n skipped because it starts with a space\nNODE 1 0 0 0 0 "
        "1.5707963\n1 0 0\n4 5 6"
    )
    g = read_graph(f)
    assert [len(n.points) for n in g.nodes] == [1, 2] and len(g.edges) == 1
    f.write_text("1 2 3\nNODE 0 0 0 0 0 0\n")
    with pytest.raises(FormatError, match=r"a\.log: line 1: point before the first NODE"):
        read_graph(f)
    f.write_text("NODE 0 0 0 0 0\n")
    with pytest.raises(FormatError, match=r"line 1: expected 'NODE x y z roll pitch yaw'"):
        read_graph(f)
    f.write_text("NODE 0 0 0 0 0 0\n1 2 x\n")
    with pytest.raises(FormatError, match=r"line 2: expected a point 'x y z'"):
        read_graph(f)
    f.write_text("# nothing\n")
    with pytest.raises(FormatError, match="no NODE line"):
        read_graph(f)


def test_corrupt_binary_graphs(tmp_path, rng):
    f = tmp_path / "g.graph"
    write_graph(f, _scans(rng, n=2, m=5))
    raw = f.read_bytes()
    cut = tmp_path / "cut.graph"
    cut.write_bytes(raw[:100])
    with pytest.raises(FormatError, match=r"cut\.graph: scan graph is truncated while reading node 0 points"):
        read_graph(cut)
    bad = bytearray(raw)
    struct.pack_into("<i", bad, 8, 7)  # first point's vector size
    (tmp_path / "v.graph").write_bytes(bytes(bad))
    with pytest.raises(FormatError, match="node 0 points are corrupt"):
        read_graph(tmp_path / "v.graph")
    (tmp_path / "t.graph").write_bytes(raw + b"\0\0")
    with pytest.raises(FormatError, match="2 unexpected bytes after the last edge"):
        read_graph(tmp_path / "t.graph")
    (tmp_path / "e.graph").write_bytes(b"")
    with pytest.raises(FormatError, match="file is empty"):
        read_graph(tmp_path / "e.graph")
