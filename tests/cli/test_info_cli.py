"""`mapqual info`: bags, scan logs, grids, dispatch to the other readers, clear errors."""

import json
import sys
import types

import numpy as np
import pytest
from click.testing import CliRunner

from mapqual.core.base.grid import VoxelGrid
from mapqual.core.base.scan import Scan
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.pointcloud2 import OUSTER_DTYPE, make_structured
from mapqual.formats.recordings.scanlog import write_scanlog
from mapqual_cli.main import cli, main

S = 1_000_000_000


def info_json(path):
    r = CliRunner().invoke(cli, ["info", str(path), "--json"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)


@pytest.fixture
def ros1_bag(tmp_path):
    p = tmp_path / "site.bag"
    with BagWriter(p, format="ros1") as w:
        w.write_tf(S, [("base_link", "os_sensor", [0, 0, 1], [0, 0, 0, 1])], static=True)
        for k in range(11):
            t = S + k * S // 10
            w.write_tf(t, [("odom", "base_link", [k, 0, 0], [0, 0, 0, 1])])
            if k % 2 == 0:
                w.write_tf(t, [("map", "odom", [0, 0, 0], [0, 0, 0, 1])])
            w.write_cloud(
                "/os_cloud_node/points",
                t,
                make_structured(np.ones((2, 4, 3), np.float32), OUSTER_DTYPE),
                "os_sensor",
            )
    return p


def test_info_bag_json(ros1_bag):
    d = info_json(ros1_bag)
    assert d["kind"] == "bag" and d["storage"] == "rosbag1"
    assert d["duration_s"] == pytest.approx(1.0)
    topics = {t["name"]: t for t in d["topics"]}
    assert topics["/os_cloud_node/points"]["count"] == 11
    assert topics["/os_cloud_node/points"]["rate_hz"] == pytest.approx(10.0)
    assert topics["/tf"]["count"] == 17 and topics["/tf_static"]["count"] == 1
    cloud = d["clouds"]["/os_cloud_node/points"]
    assert (cloud["height"], cloud["width"], cloud["point_step"]) == (2, 4, 48)
    assert [f["name"] for f in cloud["fields"]][:4] == ["x", "y", "z", "intensity"]
    tree = {f["frame"]: f for f in d["tf_tree"]}
    assert tree["odom"]["parent"] == "map" and tree["odom"]["rate_hz"] == pytest.approx(5.0)
    assert tree["base_link"]["parent"] == "odom" and tree["base_link"]["rate_hz"] == pytest.approx(10.0)
    assert tree["os_sensor"]["static"] is True and tree["map"]["parent"] is None


def test_info_bag_human_tables(ros1_bag):
    r = CliRunner().invoke(cli, ["info", str(ros1_bag)], catch_exceptions=False)
    assert r.exit_code == 0
    for text in ("rosbag1", "/os_cloud_node/points", "tf tree", "base_link", "x:f32@0", "ring:u16@26"):
        assert text in r.stdout


def test_info_human_output_is_compact(tmp_path):
    """PTX station transforms as roll/pitch/yaw in degrees (hand-computed: yaw 0.3 rad =
    17.19°), not 4x4 walls of digits; epoch stamps without exponents; a scan log's ingest
    summary as rows."""
    from mapqual.core.base.transforms import euler_to_quat, make_pose
    from mapqual.formats.clouds.reader import Station, write_stations
    from mapqual.formats.sources.registry import IngestSummary

    rng = np.random.default_rng(3)
    poses = [
        make_pose([1, 2, 0.5], euler_to_quat(0, 0, 0.3)),
        make_pose([-3, 1, 1], euler_to_quat(0.01, 0.02, -1.2)),
    ]
    write_stations(
        tmp_path / "site.ptx",
        [Station(rng.uniform(-5, 5, (20, 3)), {}, T, f"s{i}") for i, T in enumerate(poses)],
    )
    r = CliRunner().invoke(cli, ["info", str(tmp_path / "site.ptx")], catch_exceptions=False)
    assert r.exit_code == 0
    assert "rpy [0, 0, 17.19]°" in r.stdout and "rpy [0.573, 1.146, -68.75]°" in r.stdout
    assert "[[" not in r.stdout and "0.9553" not in r.stdout  # no nested matrix, no cos(0.3) digits
    t0 = 1_700_000_000 * S + S // 2
    with BagWriter(tmp_path / "epoch.mcap") as w:
        for k in range(3):
            w.write_tf(t0 + k * S // 10, [("map", "base_link", [k, 0, 0], [0, 0, 0, 1])])
    r = CliRunner().invoke(cli, ["info", str(tmp_path / "epoch.mcap")], catch_exceptions=False)
    assert "1700000000.5" in r.stdout and "1700000000.7" in r.stdout and "e+09" not in r.stdout
    summary = IngestSummary(scans_read=5, scans_kept=3, points_read=50, points_kept=20)
    summary.drop_scan("motion filter", 2)
    scans = [Scan(S + i, [0, 0, 0], [0, 0, 0, 1], np.ones((3, 3)), "map") for i in range(3)]
    r = CliRunner().invoke(
        cli,
        ["info", str(write_scanlog(tmp_path / "log.mcap", scans, summary=summary))],
        catch_exceptions=False,
    )
    assert (
        "ingest summary" in r.stdout
        and "scans dropped: motion filter" in r.stdout
        and '"scans_read"' not in r.stdout
    )


def test_info_scanlog_and_grid(tmp_path):
    scans = [Scan(S + i, [0, 0, 0], [0, 0, 0, 1], np.ones((3, 3)), "map") for i in range(4)]
    log = write_scanlog(tmp_path / "log.mcap", scans)
    d = info_json(log)
    assert d["kind"] == "scanlog" and d["scans"] == 4 and d["points"] == 12 and d["fixed_frame"] == "map"
    values = np.full((4, 3, 2), np.nan, np.float32)
    values[0, 0, 0] = 0.9
    values[1, 1, 1] = 0.2
    g = save_grid_npz(
        VoxelGrid(values, 0.1, [32768, 32768, 32768], "probability", "map", {"source": "test"}),
        tmp_path / "g.npz",
    )
    d = info_json(g)
    assert (
        d["kind"] == "grid"
        and d["grid_kind"] == "probability"
        and d["shape"] == [4, 3, 2]
        and d["known"] == 2
        and d["occupied"] == 1
    )
    assert d["bbox_max"] == pytest.approx([0.4, 0.3, 0.2])
    # mapqual's other .npz files: a stats grid and a cuboids file
    from mapqual.core.quality.cuboids import extract_cuboids
    from mapqual.core.stats.viewpoint_stats import ViewpointStats
    from mapqual.formats.products.cuboid_file import save_cuboids
    from mapqual.formats.products.stats_file import save_stats_npz

    vs = ViewpointStats(cuboid=1.0, sectors=8, max_range=10.0)
    vs.update_points([0.5, 0.5, 0.5], np.array([[2.5, 0.5, 0.5]]))  # one ray along x through three cells
    st = vs.result()
    d = info_json(save_stats_npz(st, tmp_path / "stats.npz"))
    assert d["kind"] == "stats grid" and d["cuboid"] == 1.0 and d["shape"] == list(st.shape)
    assert d["observed_cells"] == int((st.statistic("n_obs") > 0).sum()) >= 2
    ref = VoxelGrid(np.zeros((10, 10, 10), np.float32), 0.1, [32768] * 3, "binary")
    ref.values[2:4, 2:4, 2:4] = 1
    cs = extract_cuboids(
        VoxelGrid(np.full((10, 10, 10), 0.3, np.float32), 0.1, [32768] * 3, "probability"), ref, 0.5
    )
    d = info_json(save_cuboids(cs, tmp_path / "c.npz"))
    assert (
        d["kind"] == "cuboids"
        and d["cuboids"] == 8
        and d["n"] == 5
        and d["u_occ"] == 1
        and d["with_reconstruction"]
    )


def test_info_dispatches_to_other_readers(tmp_path, monkeypatch):
    calls = []
    fake = {
        "mapqual.formats.clouds.reader": "describe_cloud",
        "mapqual.formats.clouds.meshes": "describe_mesh",
        "mapqual.formats.octomap.tree_files": "describe_octree",
        "mapqual.formats.octomap.graph": "describe_graph",
    }
    for mod, fn in fake.items():
        monkeypatch.setitem(
            sys.modules, mod, types.SimpleNamespace(**{fn: lambda p, fn=fn: calls.append(fn) or {"via": fn}})
        )
    files = {
        "a.pcd": "describe_cloud",
        "b.laz": "describe_cloud",
        "c.stl": "describe_mesh",
        "d.bt": "describe_octree",
        "e.ot": "describe_octree",
        "f.graph": "describe_graph",
    }
    for name, fn in files.items():
        (tmp_path / name).write_bytes(b"x")
        assert info_json(tmp_path / name)["via"] == fn
    (tmp_path / "mesh.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nelement face 1\nend_header\n"
    )
    (tmp_path / "cloud.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n"
    )
    assert info_json(tmp_path / "mesh.ply")["kind"] == "mesh"
    assert info_json(tmp_path / "cloud.ply")["kind"] == "cloud"


def test_info_errors(tmp_path, monkeypatch, capsys):
    (tmp_path / "x.weird").write_text("?")
    with pytest.raises(SystemExit) as e:
        main(["info", str(tmp_path / "x.weird")])
    assert e.value.code == 1 and "x.weird: unknown file type '.weird'" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "mapqual.formats.octomap.tree_files", None)  # reader not installed
    (tmp_path / "m.bt").write_bytes(b"# Octomap OcTree binary file\n")
    with pytest.raises(SystemExit) as e:
        main(["info", str(tmp_path / "m.bt")])
    assert (
        e.value.code == 1
        and "m.bt: describing OctoMap files needs mapqual.formats.octomap.tree_files"
        in capsys.readouterr().err
    )
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 10)
    with pytest.raises(SystemExit) as e:
        main(["info", str(tmp_path / "broken.bag")])
    assert e.value.code == 1 and "broken.bag: cannot read bag" in capsys.readouterr().err


def test_info_and_read_map_of_a_sparse_grid(tmp_path, monkeypatch):
    from mapqual.core.base.errors import FormatError
    from mapqual.core.mapping import block_store
    from mapqual.formats.products.grid_npz import save_sparse_grid_npz
    from mapqual.formats.products.maps import read_map

    keys = np.array([[32770, 32768, 32769], [32768, 32771, 32768], [32769, 32768, 32768]])
    path = save_sparse_grid_npz(keys, [2.0, -1.0, 0.5], 0.1, tmp_path / "s.npz", "logodds", "odom", {"a": 1})
    d = info_json(path)
    assert d["kind"] == "grid" and d["layout"] == "sparse" and d["grid_kind"] == "logodds"
    assert d["shape"] == [3, 4, 2] and d["origin_key"] == [32768, 32768, 32768]
    assert (d["known"], d["occupied"], d["free"]) == (3, 2, 1) and d["metadata"] == {"a": 1}
    g = read_map(path)
    assert g.frame_id == "odom" and g.res == 0.1
    assert g.values[2, 0, 1] == 2.0 and g.values[0, 3, 0] == -1.0 and g.values[1, 0, 0] == 0.5
    assert int(np.isnan(g.values).sum()) == 3 * 4 * 2 - 3
    monkeypatch.setattr(block_store, "_available_bytes", lambda: 3 * 4 * 2 * 4 - 1)  # 1 B short
    with pytest.raises(FormatError, match=r"s\.npz: the sparse map's dense grid .* crop it first"):
        read_map(path)
