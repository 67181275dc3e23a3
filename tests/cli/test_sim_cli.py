"""`mapqual gen-world` and `mapqual simulate` end to end: world folders, real bags read back
by rosbags' AnyReader and by `mapqual ingest`'s scan source, determinism, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import error_line as _error_line
from cli_helpers import run_quiet as _run

from mapqual_cli import main as cli_main


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("w") / "rects"
    try:
        cli_main.main(
            [
                "-q",
                "gen-world",
                "--asset",
                "rect",
                "--count",
                "4",
                "--size",
                "30",
                "--distribution",
                "uniform",
                "--seed",
                "2",
                "-o",
                str(out),
            ]
        )
    except SystemExit as exc:
        assert exc.code == 0
    return out


def test_gen_world_writes_a_world_folder(tmp_path, capsys):
    out = tmp_path / "w"
    code, err = _run(
        [
            "gen-world",
            "--asset",
            "cross",
            "--count",
            "5",
            "--size",
            "30",
            "--seed",
            "1",
            "-o",
            str(out),
            "--preview",
            str(tmp_path / "w.png"),
        ],
        capsys,
    )
    assert code == 0, err
    names = {p.name for p in out.iterdir()}
    assert names == {"world.ply", "placements.csv", "placements.csv.json", "world.json"}
    meta = json.loads((out / "world.json").read_text())
    assert meta["mesh"] == "world.ply" and meta["seed"] == 1 and meta["parameters"]["count"] == 5
    assert "gen-world" in meta["provenance"]["command"]
    rows = (out / "placements.csv").read_text().splitlines()
    assert rows[0] == "asset,model,x,y,z,yaw,sx,sy,sz,footprint" and len(rows) == 6
    assert (tmp_path / "w.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a rerun replaces the world (and a preview it wrote inside), never a file the user added
    again = ["gen-world", "--asset", "cross", "--count", "5", "--size", "30", "--seed", "2", "-o", str(out)]
    code, err = _run([*again, "--preview", str(out / "preview.png")], capsys)
    assert code == 0, err
    assert json.loads((out / "world.json").read_text())["files"] == [
        "placements.csv",
        "placements.csv.json",
        "preview.png",
        "world.json",
        "world.ply",
    ]
    code, err = _run(again, capsys)
    assert code == 0, err
    (out / "mynotes.txt").write_text("precious")
    code, err = _run(again, capsys)
    assert code == 1 and "holds 1 entry the previous world did not write (mynotes.txt)" in err
    assert (out / "mynotes.txt").read_text() == "precious"


def test_gen_world_thesis_suite(tmp_path, capsys, monkeypatch):
    from mapqual.core.sim import world as sim_world

    monkeypatch.setattr(sim_world, "THESIS_COUNTS", (2, 3))  # the layout, not the 50/100 sizes
    code, err = _run(["gen-world", "--suite", "thesis", "-o", str(tmp_path / "suite")], capsys)
    assert code == 0, err
    folders = sorted(p.name for p in (tmp_path / "suite").iterdir() if p.is_dir())
    assert len(folders) == 24
    assert "trees_poisson-cluster_3" in folders and "helicoid_grid_2" in folders
    suite = json.loads((tmp_path / "suite" / "suite.json").read_text())
    assert sorted(suite["worlds"]) == folders


@pytest.mark.parametrize(
    "args, message",
    [
        (["--asset", "pyramid"], "unknown asset 'pyramid'"),
        (["--count", "-2"], "non-negative integer"),
        (["--asset", "rect", "--count", "60", "--size", "25"], "world too small"),
        (["--wall-height", "0"], "--wall-height must be a positive height in metres; got 0.0"),
        (
            ["--suite", "thesis", "--count", "-1"],
            "--suite thesis sets the assets, counts and distributions itself; --count",
        ),
    ],
)
def test_gen_world_bad_input_is_one_line(tmp_path, capsys, args, message):
    out = tmp_path / "bad"
    code, err = _run(["gen-world", *args, "-o", str(out)], capsys)
    assert code == 1
    assert message in _error_line(err)
    assert not out.exists()  # nothing half-written


def _read_bag(path: Path):
    from rosbags.highlevel import AnyReader

    msgs: dict[str, list] = {}
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
    return types, msgs


def test_simulate_bag_is_a_real_ouster_like_bag(world_dir, tmp_path, capsys):
    bag = tmp_path / "run.mcap"
    code, err = _run(
        [
            "simulate",
            "--world",
            str(world_dir),
            "--stops",
            "3",
            "--scans-per-stop",
            "2",
            "--no-range-noise",
            "--seed",
            "5",
            "-o",
            str(bag),
        ],
        capsys,
    )
    assert code == 0, err
    types, msgs = _read_bag(bag)
    assert types["/ouster/points"] == "sensor_msgs/msg/PointCloud2"
    assert types["/tf"] == types["/tf_static"] == "tf2_msgs/msg/TFMessage"
    assert types["/ground_truth/pose"] == "geometry_msgs/msg/PoseStamped"
    clouds = msgs["/ouster/points"]
    assert len(clouds) == 6 and len(msgs["/tf"]) == 6 and len(msgs["/ground_truth/pose"]) == 6
    cloud = clouds[0][1]
    assert (cloud.height, cloud.width, cloud.point_step, cloud.header.frame_id) == (16, 512, 48, "os_sensor")
    assert [f.name for f in cloud.fields] == [
        "x",
        "y",
        "z",
        "intensity",
        "t",
        "reflectivity",
        "ring",
        "ambient",
        "range",
    ]
    assert [f.offset for f in cloud.fields] == [0, 4, 8, 16, 20, 24, 26, 28, 32]
    rec = np.frombuffer(
        bytes(cloud.data),
        dtype=np.dtype(
            {
                "names": ["x", "ring", "range"],
                "formats": ["<f4", "<u2", "<u4"],
                "offsets": [0, 26, 32],
                "itemsize": 48,
            }
        ),
    ).reshape(16, 512)
    assert (rec["ring"] == np.arange(16)[:, None]).all()
    noret = np.isnan(rec["x"])
    assert (
        noret.any()
        and (~noret).any()
        and (rec["range"][noret] == 0).all()
        and (rec["range"][~noret] > 300).all()
    )
    (static,) = msgs["/tf_static"]
    tr = static[1].transforms[0]
    assert (tr.header.frame_id, tr.child_frame_id) == (
        "base_link",
        "os_sensor",
    ) and tr.transform.translation.z == 0.6
    tf = msgs["/tf"][0][1].transforms[0]
    gt = msgs["/ground_truth/pose"][0][1]
    assert (tf.header.frame_id, tf.child_frame_id, gt.header.frame_id) == ("map", "base_link", "map")
    assert tf.transform.translation.x == gt.pose.position.x  # noise level 0: the mapping pose is the truth
    assert clouds[0][0] == 1_000_000_000 and clouds[2][0] - clouds[1][0] == 100_000_000
    side = json.loads(Path(str(bag) + ".json").read_text())
    assert side["scans"] == 6 and side["world"] == "run_world" and "provenance" in side
    assert (tmp_path / "run_world" / "world.json").exists()


@pytest.mark.parametrize("fmt, name", [("ros2", "rt.mcap"), ("ros1", "rt.bag"), ("ros2", "rtdir")])
def test_round_trip_simulate_then_ingest(world_dir, tmp_path, capsys, fmt, name):
    """No noise: ingest gives back the simulated poses and points (the bag chain is exact to
    float32), and every point lies on the world mesh (open3d distance, independent)."""
    import open3d as o3d

    from mapqual.core.sim.experiments import Experiment, ExperimentConfig
    from mapqual.core.sim.lidar import LidarSimulator
    from mapqual.formats.products.world_folder import load_world
    from mapqual.formats.sources.registry import open_scan_source

    bag = tmp_path / name
    code, err = _run(
        [
            "simulate",
            "--world",
            str(world_dir),
            "--stops",
            "4",
            "--no-range-noise",
            "--seed",
            "3",
            "--format",
            fmt,
            "-o",
            str(bag),
        ],
        capsys,
    )
    assert code == 0, err
    scans = list(open_scan_source(bag))
    world = load_world(world_dir)
    sim = LidarSimulator(world.mesh, "os1-16", 0.6)
    frames = list(Experiment(world, sim, ExperimentConfig("random", stops=4, range_noise=False, seed=3)))
    assert len(scans) == len(frames) == 4
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(world_dir / "world.ply")))
    )
    for scan, frame in zip(scans, frames):
        assert scan.stamp_ns == frame.stamp_ns
        T = sim.lidar_pose(frame.true_pose)
        np.testing.assert_allclose(scan.origin, T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(scan.pose_matrix[:3, :3], T[:3, :3], atol=1e-9)
        ref = sim.simulate_scan(frame.true_pose).points
        np.testing.assert_allclose(scan.points, ref, atol=2e-5)
        d = scene.compute_distance(o3d.core.Tensor(scan.points)).numpy()
        assert d.max() < 1e-4


def test_same_seed_byte_identical_bags(world_dir, tmp_path, capsys):
    """Same command (same bag name, other folder) -> the same bytes. ROS 2 bags record their
    own file name in their metadata, so the name is kept equal."""
    args = [
        "simulate",
        "--world",
        str(world_dir),
        "--stops",
        "2",
        "--scans-per-stop",
        "2",
        "--pose-noise-level",
        "2",
        "--seed",
        "9",
    ]
    for run in ("a", "b"):
        for name, fmt in (("run.mcap", "ros2"), ("run.bag", "ros1"), ("run", "ros2")):
            assert _run([*args, "--format", fmt, "-o", str(tmp_path / run / name)], capsys)[0] == 0
    for name in ("run.mcap", "run.bag", "run/run.mcap", "run/metadata.yaml"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert _run([*args[:-1], "10", "-o", str(tmp_path / "c" / "run.mcap")], capsys)[0] == 0
    assert (tmp_path / "a" / "run.mcap").read_bytes() != (tmp_path / "c" / "run.mcap").read_bytes()


def test_pose_noise_level_2_perturbs_tf_not_ground_truth(world_dir, tmp_path, capsys):
    bag = tmp_path / "noisy.mcap"
    assert (
        _run(
            [
                "simulate",
                "--world",
                str(world_dir),
                "--stops",
                "30",
                "--pose-noise-level",
                "2",
                "--sensor",
                str(_tiny_sensor(tmp_path)),
                "-o",
                str(bag),
            ],
            capsys,
        )[0]
        == 0
    )
    _, msgs = _read_bag(bag)
    tf = np.array(
        [
            [m.transforms[0].transform.translation.x, m.transforms[0].transform.translation.y]
            for _, m in msgs["/tf"]
        ]
    )
    gt = np.array([[m.pose.position.x, m.pose.position.y] for _, m in msgs["/ground_truth/pose"]])
    err = tf - gt
    assert 0.02 < err.std() < 0.09  # sigma 0.05 m per axis (level 2)


def _tiny_sensor(tmp_path: Path) -> Path:
    f = tmp_path / "tiny.yaml"
    f.write_text(
        "name: tiny\nchannels: 2\nvertical_fov_deg: [-10, 0]\ncolumns: 16\nrate_hz: 10\nmin_range: "
        "0.3\nmax_range: 50\n"
    )
    return f


def test_simulate_bad_input_is_one_line(world_dir, tmp_path, capsys):
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text(
        "channels: 16\nvertical_fov_deg: [-15, 15]\ncolumns: 512\nmin_range: 0.3\nmax_range: 100\n"
    )
    wp = tmp_path / "wp.txt"
    wp.write_text("0 0\n100 0\n")
    not_yaml = tmp_path / "broken.yaml"
    not_yaml.write_text(": bad [\n")
    binary, binary_yaml = tmp_path / "bin.txt", tmp_path / "bin.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    binary_yaml.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    cases = [
        (["--sensor", str(not_yaml)], "broken.yaml: not valid YAML at line 1, column 1:"),
        (["--format", "ros1"], "--format ros1 writes a ROS 1 bag, which must be named *.bag"),
        (["--sensor", str(bad_yaml)], "lacks the field 'rate_hz'"),
        (["--experiment", "waypoints", str(wp)], "is outside the world"),
        (["--experiment", "waypoints"], "needs a FILE"),
        (["--experiment", "random", str(wp)], "takes no FILE"),
        (["--pose-noise-level", "5"], "--pose-noise-level must be one of"),
        (["--sensor", "hdl-64"], "unknown sensor 'hdl-64'"),
        (["--experiment", "stops", str(binary)], "bin.txt: not a UTF-8 text file"),
        (["--sensor", str(binary_yaml)], "bin.yaml: not a UTF-8 text file"),
    ]
    keep = tmp_path / "data"
    keep.mkdir()
    (keep / "precious.txt").write_text("keep me")
    code, err = _run(["simulate", "--world", str(world_dir), "--stops", "1", "-o", str(keep)], capsys)
    assert code == 1 and "is not a ROS 2 bag folder" in _error_line(err)
    assert (keep / "precious.txt").exists()
    for extra, message in cases:
        out = tmp_path / "x.mcap"
        code, err = _run(["simulate", "--world", str(world_dir), *extra, "-o", str(out)], capsys)
        assert code == 1, (extra, err)
        assert message in _error_line(err), extra
        assert not out.exists()
    code, err = _run(["simulate", "--world", str(world_dir), "-o", str(tmp_path / "x.bag")], capsys)
    assert code == 1 and "*.bag means a ROS 1 bag; add --format ros1" in _error_line(err)
