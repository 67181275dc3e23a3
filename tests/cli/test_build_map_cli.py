"""`mapqual build-map` and `mapqual convert` end to end, checked against the real OctoMap."""

import json

import numpy as np
import pytest
from cli_helpers import run_cli

from mapqual.core.base.grid import coord_to_key
from mapqual.core.base.scan import Scan
from mapqual.formats.octomap import tree_files as octomap_io
from mapqual.formats.products.grid_npz import load_grid_npz

pyoctomap = pytest.importorskip("pyoctomap")
RES = 0.1


def run(args, capsys):
    return run_cli(args, capsys, quiet=False)


def make_scans(rng, n=4, pts=900):
    scans = []
    for i in range(n):
        o = np.array([0.3 * i, -0.2 * i, 1.0]) + rng.uniform(-0.1, 0.1, 3)
        d = rng.normal(size=(pts, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = rng.uniform(0.5, 6.0, pts)
        down = d[:, 2] < -0.05
        r[down] = np.minimum(r[down], o[2] / -d[down, 2])
        p = (o + d * r[:, None]).astype(np.float32)
        scans.append(Scan(i * 100_000_000, o, [0, 0, 0, 1], p))
    return scans


@pytest.fixture
def scanlog(tmp_path, rng):
    from mapqual.formats.recordings.scanlog import write_scanlog

    scans = make_scans(rng)
    path = write_scanlog(tmp_path / "run.mcap", scans)
    return path, scans


def octomap_of(scans, max_range):
    t = pyoctomap.OcTree(RES)
    for s in scans:
        t.insertPointCloud(s.points.astype(np.float64), s.origin, max_range, True, False)
    t.updateInnerOccupancy()
    return t


def leaves_of_tree(tree):
    rows = [(*it.getCoordinate(), it.current_node.getLogOdds()) for it in tree.begin_leafs()]
    a = np.array(rows, np.float64)
    k = coord_to_key(a[:, :3], RES)
    o = np.lexsort(k.T[::-1])
    return k[o], a[o, 3].astype(np.float32)


def read_back_with_octomap(path):
    t = pyoctomap.OcTree(RES).read(str(path))
    assert t is not None
    return leaves_of_tree(t)


def test_build_map_ot_equals_octomap(tmp_path, scanlog, capsys):
    path, scans = scanlog
    out = tmp_path / "map.ot"
    code, _, err = run(["build-map", path, "-o", out, "--max-range", 4.0, "--threads", 2], capsys)
    assert code == 0, err
    k1, v1 = read_back_with_octomap(out)  # our file, read by OctoMap
    k2, v2 = leaves_of_tree(octomap_of(scans, 4.0))  # OctoMap on the same scans
    assert np.array_equal(k1, k2) and np.array_equal(v1.view(np.uint32), v2.view(np.uint32))
    prov = octomap_io.describe_octree(out)["provenance"]
    assert prov["parameters"]["max_range"] == 4.0 and prov["parameters"]["engine"] == "native"
    assert "build-map" in prov["command"]


def test_points_beyond_octomaps_key_range_are_counted_and_refused_when_most(tmp_path, rng, capsys):
    """At 0.1 m OctoMap's keys span ±3276.8 m: one scan of four 3300 m away (a UTM-like
    frame) loses its rays exactly as in OctoMap - a warning, and the map equals OctoMap's;
    when most points are beyond, nothing is written."""
    from mapqual.formats.recordings.scanlog import write_scanlog

    scans = make_scans(rng)
    far = Scan(
        scans[3].stamp_ns,
        scans[3].origin + [3300.0, 0, 0],
        scans[3].orientation,
        (scans[3].points + np.float32([3300.0, 0, 0])).astype(np.float32),
    )
    part = [*scans[:3], far]
    out = tmp_path / "map.ot"
    code, _, err = run(
        ["build-map", write_scanlog(tmp_path / "part.mcap", part), "-o", out, "--max-range", 4.0], capsys
    )
    assert code == 0, err
    assert (
        f"{len(far.points):,} of {sum(len(s.points) for s in part):,} points lie beyond OctoMap's key range"
        in err
    )
    k1, v1 = read_back_with_octomap(out)
    k2, v2 = leaves_of_tree(octomap_of(part, 4.0))  # OctoMap skips the far scan's rays too
    assert np.array_equal(k1, k2) and np.array_equal(v1.view(np.uint32), v2.view(np.uint32))
    utm = [
        Scan(s.stamp_ns, s.origin + [3300.0, 0, 0], s.orientation, (s.points + np.float32([3300.0, 0, 0])))
        for s in scans
    ]
    bad = tmp_path / "utm.ot"
    code, _, err = run(
        ["build-map", write_scanlog(tmp_path / "utm.mcap", utm), "-o", bad, "--recentre", "none"], capsys
    )  # --recentre auto (the default) would move them near the origin
    assert code == 1 and not bad.exists()
    assert (
        "beyond OctoMap's key range at --res 0.1 m (coordinates within ±3276.8 m" in err
        and "--recentre auto" in err
        and "nothing written" in err
    )


def test_far_points_cut_at_max_range_inside_the_key_range_are_not_skipped(tmp_path, rng, capsys):
    """A return 4 km away (outside ±3276.8 m) from an origin near 0 still leaves a free-space
    ray when --max-range cuts it: OctoMap keeps it, and build-map neither counts nor warns."""
    from mapqual.formats.recordings.scanlog import write_scanlog

    scans = make_scans(rng)
    s = scans[0]
    far = s.points.copy()
    far[:5] = s.origin.astype(np.float32) + np.float32([4000.0, 0.0, 0.0])
    part = [Scan(s.stamp_ns, s.origin, s.orientation, far), *scans[1:]]
    out = tmp_path / "map.ot"
    code, _, err = run(
        ["build-map", write_scanlog(tmp_path / "far.mcap", part), "-o", out, "--max-range", 4.0], capsys
    )
    assert code == 0, err
    assert "lie beyond OctoMap's key range" not in err  # no warning: nothing was skipped
    k1, v1 = read_back_with_octomap(out)
    k2, v2 = leaves_of_tree(octomap_of(part, 4.0))
    assert np.array_equal(k1, k2) and np.array_equal(v1.view(np.uint32), v2.view(np.uint32))


def test_a_bad_preview_is_refused_before_the_map_is_written(tmp_path, scanlog, capsys):
    path, _ = scanlog
    out = tmp_path / "map.npz"
    code, _, err = run(["build-map", path, "-o", out, "--preview", tmp_path / "p.txt"], capsys)
    assert code == 1 and "unsupported picture suffix '.txt'" in err and not out.exists()
    (tmp_path / "plain").write_text("x")
    code, _, err = run(["build-map", path, "-o", out, "--preview", tmp_path / "plain" / "p.png"], capsys)
    assert code == 1 and "cannot make its folder" in err and not out.exists()
    assert len(err.strip().splitlines()) == 1
    code, _, err = run(["build-map", path, "-o", tmp_path / "plain" / "map.npz"], capsys)  # before mapping
    assert code == 1 and "-o" in err and "cannot make its folder" in err and "mapping" not in err


def test_engines_write_the_same_files(tmp_path, scanlog, capsys):
    path, _ = scanlog
    for suffix in (".ot", ".bt"):
        a, b = tmp_path / f"native{suffix}", tmp_path / f"octomap{suffix}"
        assert run(["build-map", path, "-o", a, "--max-range", 5], capsys)[0] == 0
        assert run(["build-map", path, "-o", b, "--max-range", 5, "--engine", "octomap"], capsys)[0] == 0
        head_a, data_a = a.read_bytes().split(b"\ndata\n", 1)
        head_b, data_b = b.read_bytes().split(b"\ndata\n", 1)
        assert data_a == data_b  # the tree bytes of OctoMap's own writer
        keep = lambda h: [ln for ln in h.splitlines() if not ln.startswith(b"# mapqual-provenance")]
        assert keep(head_a) == keep(head_b)
    na, nb = tmp_path / "native.npz", tmp_path / "octomap.npz"
    assert (
        run(["build-map", path, "-o", na, "--max-range", 5, "--preview", tmp_path / "top.png"], capsys)[0]
        == 0
    )
    assert run(["build-map", path, "-o", nb, "--max-range", 5, "--engine", "octomap"], capsys)[0] == 0
    ga, gb = load_grid_npz(na), load_grid_npz(nb)
    assert ga.kind == "logodds" and np.array_equal(ga.origin_key, gb.origin_key)
    assert np.array_equal(ga.values, gb.values, equal_nan=True)
    assert ga.metadata["provenance"]["parameters"]["res"] == RES
    assert (tmp_path / "top.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cut = [g.metadata["provenance"]["mapping"]["rays_truncated"] for g in (ga, gb)]
    assert cut[0] == cut[1] > 0  # both engines count the rays cut at --max-range


def test_points_in_millimetres_are_named_in_a_warning(tmp_path, rng, capsys):
    from mapqual.formats.recordings.scanlog import write_scanlog

    scans = [
        Scan(s.stamp_ns, s.origin * 1000.0, s.orientation, s.points * np.float32(1000.0))
        for s in make_scans(rng)
    ]
    path = write_scanlog(tmp_path / "mm.mcap", scans)
    code, _, err = run(["build-map", path, "-o", tmp_path / "mm.ot", "--max-range", 20], capsys)
    assert code == 0 and "of the rays are longer than --max-range 20 m" in err and "millimetres" in err
    code, _, err = run(
        ["build-map", path, "-o", tmp_path / "m.ot", "--max-range", 20000, "--res", 100], capsys
    )
    assert code == 0 and "rays are longer than" not in err


def test_z_range_and_summary(tmp_path, scanlog, capsys):
    path, scans = scanlog
    out = tmp_path / "z.ot"
    code, _, err = run(["build-map", path, "-o", out, "--z-range", 0.2, 1.5, "--max-range", 20], capsys)
    assert code == 0
    assert "points inserted" in err and "voxels occupied" in err
    kept = [
        Scan(s.stamp_ns, s.origin, s.orientation, s.points[(s.points[:, 2] >= 0.2) & (s.points[:, 2] <= 1.5)])
        for s in scans
    ]
    k1, v1 = read_back_with_octomap(out)
    k2, v2 = leaves_of_tree(octomap_of(kept, 20.0))
    assert np.array_equal(k1, k2) and np.array_equal(v1, v2)


def test_graph_source(tmp_path, rng, capsys):
    from mapqual.formats.octomap.graph import write_graph

    g = write_graph(tmp_path / "run.graph", make_scans(rng, n=3, pts=500))
    a, b = tmp_path / "a.ot", tmp_path / "b.ot"
    assert run(["build-map", g, "-o", a, "--max-range", 5], capsys)[0] == 0
    assert run(["build-map", g, "-o", b, "--max-range", 5, "--engine", "octomap"], capsys)[0] == 0
    la, lb = octomap_io.read_octree_leaves(a), octomap_io.read_octree_leaves(b)
    assert len(la) > 1000 and np.array_equal(la.keys, lb.keys) and np.array_equal(la.values, lb.values)
    (tmp_path / "nan.log").write_text("NODE 0 0 nan 0 0 0\n1 1 1\n2 2 2\n")  # the only node's pose is NaN
    code, _, err = run(["build-map", tmp_path / "nan.log", "-o", tmp_path / "n.npz"], capsys)
    assert (
        code == 1 and "(of 1 read; dropped: pose not finite: 1)" in err and not (tmp_path / "n.npz").exists()
    )


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--res", 0], "--res must be a positive"),
        (["--res", -0.1], "--res must be a positive"),
        (["--max-range", 0], "--max-range must be a positive"),
        (["--prob-hit", 0.2], "--prob-hit"),
        (["--z-range", 3, 1], "--z-range"),
    ],
)
def test_bad_parameters_exit_1_nothing_written(tmp_path, scanlog, capsys, extra, message):
    path, _ = scanlog
    out = tmp_path / "out" / "map.ot"
    code, _, err = run(["build-map", path, "-o", out, *extra], capsys)
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("mapqual: error:")
    assert not out.exists() and (not out.parent.exists() or not any(out.parent.iterdir()))


def test_empty_source_and_bad_suffix(tmp_path, capsys):
    from mapqual.formats.recordings.scanlog import write_scanlog

    empty = write_scanlog(tmp_path / "empty.mcap", [])
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "m.ot"
    code, _, err = run(["build-map", empty, "-o", out], capsys)
    assert code == 1 and "no scan to map" in err and not out.exists()
    code, _, err = run(["build-map", empty, "-o", tmp_path / "m.txt"], capsys)
    assert code == 1 and "unknown map format '.txt'" in err
    code, _, err = run(["build-map", tmp_path / "missing.mcap", "-o", out], capsys)
    assert code == 1 and "missing.mcap" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no temporaries left


def test_convert_round_trips(tmp_path, rng, capsys):
    t = pyoctomap.OcTree(RES)
    for s in make_scans(rng, n=3, pts=600):  # lazy_eval=False prunes, as octomap_server
        t.insertPointCloud(s.points.astype(np.float64), s.origin, 5.0, False, False)
    src = tmp_path / "server.ot"
    t.write(str(src))
    assert octomap_io.describe_octree(src)["pruned_leaves"] > 0
    npz, ot2, bt = tmp_path / "m.npz", tmp_path / "m2.ot", tmp_path / "m.bt"
    assert run(["convert", src, npz], capsys)[0] == 0
    g = load_grid_npz(npz)
    ref = octomap_io.read_octree(src)
    assert np.array_equal(g.values, ref.values, equal_nan=True) and np.array_equal(
        g.origin_key, ref.origin_key
    )
    assert json.dumps(g.metadata["provenance"]).count("server.ot") >= 1
    assert run(["convert", npz, ot2], capsys)[0] == 0  # dense -> tree (unpruned)
    back = pyoctomap.OcTree(RES).read(str(ot2))
    k1, v1 = leaves_of_tree(back)
    idx = k1 - g.origin_key
    assert len(k1) == int(g.known.sum()) and np.array_equal(g.values[tuple(idx.T)], v1)
    assert run(["convert", src, bt], capsys)[0] == 0
    tb = pyoctomap.OcTree(RES)
    assert tb.readBinary(str(bt)) and tb.getNumLeafNodes() == len(octomap_io.read_octree_leaves(bt))
    gb = octomap_io.read_octree(bt)  # max-likelihood: occupied iff OctoMap's log-odds >= 0
    assert np.array_equal(gb.origin_key, g.origin_key) and np.array_equal(gb.known, g.known)
    assert np.array_equal(gb.occupied(), g.known & (np.nan_to_num(g.values, nan=-1.0) >= 0))
    # crop
    crop = tmp_path / "crop.npz"
    assert run(["convert", src, crop, "--bbox", -1, -1, 0, 1, 1, 1], capsys)[0] == 0
    gc = load_grid_npz(crop)
    assert np.all(gc.bbox_min >= -1.0 - 1e-9) and np.all(gc.bbox_max <= 1.1 + 1e-9)
    code, _, err = run(["convert", src, tmp_path / "far.npz", "--bbox", 500, 500, 0, 501, 501, 1], capsys)
    assert code == 1 and "holds no known voxel" in err and not (tmp_path / "far.npz").exists()
    code, _, err = run(["convert", src, tmp_path / "x.txt"], capsys)  # .ply: a cloud of the occupied voxels
    assert code == 1 and "unknown output type '.txt'; expected a map (.ot, .bt, .npz) or a cloud" in err


def test_a_scan_log_keeps_its_frame(tmp_path, rng, capsys):
    from mapqual.formats.products.grid_npz import load_grid_npz
    from mapqual.formats.products.stats_file import load_stats_npz
    from mapqual.formats.recordings.scanlog import write_scanlog

    path = write_scanlog(tmp_path / "odom.mcap", make_scans(rng), fixed_frame="odom")
    code, _, err = run(["build-map", path, "-o", tmp_path / "m.npz"], capsys)
    assert code == 0, err
    assert load_grid_npz(tmp_path / "m.npz").frame_id == "odom"
    code, _, err = run(["build-map", path, "-o", tmp_path / "m2.npz", "--fixed-frame", "world"], capsys)
    assert (
        code == 0 and "--fixed-frame ignored" in err and load_grid_npz(tmp_path / "m2.npz").frame_id == "odom"
    )
    code, _, err = run(["stats", path, "-o", tmp_path / "s.npz", "--no-plots"], capsys)
    assert code == 0 and load_stats_npz(tmp_path / "s.npz").frame_id == "odom"


def test_sparse_npz_reads_back_as_the_dense_npz(tmp_path, scanlog, capsys):
    from mapqual.formats.products.grid_npz import is_sparse_grid
    from mapqual.formats.products.maps import read_map

    path, scans = scanlog
    dense, sparse = tmp_path / "dense.npz", tmp_path / "sparse.npz"
    for out, extra in ((dense, []), (sparse, ["--sparse"])):
        code, _, err = run(["build-map", path, "-o", out, "--max-range", 4.0, *extra], capsys)
        assert code == 0, err
    assert is_sparse_grid(sparse) and not is_sparse_grid(dense)
    with np.load(sparse) as z:  # the stored voxels are OctoMap's leaves on the same scans
        assert z["keys"].dtype == np.int32 and z["values"].dtype == np.float32
        o = np.lexsort(z["keys"].T[::-1])
        k2, v2 = leaves_of_tree(octomap_of(scans, 4.0))
        assert np.array_equal(z["keys"][o], k2) and np.array_equal(z["values"][o], v2)
        assert json.loads(str(z["meta"]))["layout"] == "sparse"
    a, b = read_map(dense), read_map(sparse)
    assert a.shape == b.shape and np.array_equal(a.origin_key, b.origin_key)
    assert np.array_equal(a.values.view(np.uint32), b.values.view(np.uint32))  # NaN = unknown alike
    assert (a.kind, a.res, a.frame_id) == (b.kind, b.res, b.frame_id)
    assert b.metadata["provenance"]["parameters"]["max_range"] == 4.0 and "layout" not in b.metadata
    code, _, err = run(["convert", sparse, tmp_path / "back.ot"], capsys)  # other commands read it too
    assert code == 0, err
    k1, v1 = read_back_with_octomap(tmp_path / "back.ot")
    assert np.array_equal(k1, k2) and np.array_equal(v1, v2)


def test_max_dense_gb_refuses_a_dense_npz_and_writes_nothing(tmp_path, scanlog, capsys):
    path, _ = scanlog
    code, _, err = run(["build-map", path, "-o", tmp_path / "m.npz", "--max-dense-gb", 0.000001], capsys)
    assert code == 1
    (line,) = [ln for ln in err.splitlines() if "error:" in ln]  # one line, after the progress
    assert "--max-dense-gb" in line and ".ot" in line and "--sparse" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]
    code, _, err = run(["build-map", path, "-o", tmp_path / "m.ot", "--sparse"], capsys)
    assert code == 1 and "--sparse applies to .npz" in err
    code, _, err = run(["build-map", path, "-o", tmp_path / "m.npz", "--max-dense-gb", 1], capsys)
    assert code == 0, err


def test_default_dense_limit_is_a_quarter_of_the_available_memory(monkeypatch, tmp_path):
    from mapqual.core.base.errors import MappingError
    from mapqual.core.mapping import block_store
    from mapqual_cli.commands.maps import _check_dense_size

    class Box:  # 1000 x 1000 x 1000 voxels: 4.0 GB of float32
        def key_bbox(self):
            return np.zeros(3, np.int64), np.full(3, 1000, np.int64)

    monkeypatch.setattr(block_store, "_available_bytes", lambda: 16 * 10**9 + 4)  # quarter: 4 GB + 1 B
    _check_dense_size(Box(), tmp_path / "m.npz", None)
    monkeypatch.setattr(block_store, "_available_bytes", lambda: 16 * 10**9 - 4)  # quarter: 1 B short
    with pytest.raises(MappingError, match="quarter of the available memory"):
        _check_dense_size(Box(), tmp_path / "m.npz", None)
    _check_dense_size(Box(), tmp_path / "m.npz", 4.0)  # the option wins: exactly 4 GB fits
    monkeypatch.setattr(block_store, "_available_bytes", lambda: None)  # unknown memory: no check
    _check_dense_size(Box(), tmp_path / "m.npz", None)
