"""`mapqual ingest` end to end: bag -> scan log, options, summary, one-line errors."""

import click
import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.scanlog import ScanLog, read_scanlog_meta
from mapqual_cli.commands.ingest import ingest_options, options_from_kwargs
from mapqual_cli.main import cli, main

S = 1_000_000_000
PTS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [np.nan, 0, 0], [0, 0, 0]], np.float32)


def make_bag(path, n=8, fmt="ros2", tf=True):
    with BagWriter(path, format=fmt) as w:
        w.write_tf(S, [("base_link", "lidar", [0, 0, 1], [0, 0, 0, 1])], static=True)
        for k in range(n + 1):
            t = S + k * S // 10
            if tf:
                w.write_tf(
                    t, [("map", "base_link", [k * 0.5, 0, 0], Rotation.from_euler("z", 0.05 * k).as_quat())]
                )
            if k < n:
                w.write_cloud("/points", t, PTS, "lidar")
                w.write_cloud("/other", t, PTS, "lidar")
    return path


def run(args):
    return CliRunner().invoke(cli, args, catch_exceptions=False)


def run_main(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    return exc.value.code, capsys.readouterr().err


def test_ingest_bag_to_scanlog(tmp_path):
    bag = make_bag(tmp_path / "run.bag", fmt="ros1")
    out = tmp_path / "log.mcap"
    r = run(["ingest", str(bag), "-o", str(out), "--cloud-topic", "/points", "--every", "2"])
    assert r.exit_code == 0, r.output
    log = ScanLog(out)
    scans = list(log)
    assert [s.stamp_ns for s in scans] == [S + k * S // 10 for k in range(0, 8, 2)]
    # scan k=2: base at x=1.0, yaw 0.1; lidar 1 m above base
    R = Rotation.from_euler("z", 0.1).as_matrix()
    ref = PTS[:3].astype(float) @ R.T + [1.0, 0, 1.0]
    np.testing.assert_allclose(scans[1].points, ref, atol=1e-6)
    meta = read_scanlog_meta(out)
    assert meta["ingest_summary"]["scans_read"] == 8 and meta["ingest_summary"]["scans_kept"] == 4
    assert meta["ingest_summary"]["scans_dropped"] == {"--every": 4}
    assert meta["ingest_summary"]["points_dropped"] == {"--every": 20, "no return": 8}
    assert meta["provenance"]["parameters"]["every"] == 2
    assert "ingest" in meta["provenance"]["command"] or meta["provenance"]["command"]


def test_window_summary_accounts_for_every_scan(tmp_path):
    """--start/--end: the scans read are those in the window (hand-counted: clouds at
    1.0 + k/10 s, window [1.25, 1.55] s -> k = 3, 4, 5), the rest are named in a note."""
    bag = make_bag(tmp_path / "run.mcap")
    out = tmp_path / "win.mcap"
    r = run(
        ["ingest", str(bag), "-o", str(out), "--cloud-topic", "/points", "--start", "0.25", "--end", "0.55"]
    )
    assert r.exit_code == 0, r.output
    assert [s.stamp_ns for s in ScanLog(out)] == [S + k * S // 10 for k in (3, 4, 5)]
    text = " ".join(r.output.replace("│", " ").split())  # the table wraps long cells
    assert (
        "note (outside --start/--end)" in text
        and "5 of 8 scans lie outside --start/--end and were not read" in text
    )
    meta = read_scanlog_meta(out)
    assert meta["ingest_summary"]["scans_read"] == 3
    assert meta["notes"] == {
        "outside --start/--end": "5 of 8 scans lie outside --start/--end and were not read"
    }


def test_summary_table_and_noise_options(tmp_path):
    bag = make_bag(tmp_path / "run.mcap")
    out = tmp_path / "noisy.mcap"
    r = CliRunner().invoke(
        cli,
        [
            "ingest",
            str(bag),
            "-o",
            str(out),
            "--cloud-topic",
            "/points",
            "--pose-noise-level",
            "2",
            "--noise-axes",
            "rpy",
            "--seed",
            "3",
            "--motion-filter",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "scans read" in r.output and "points dropped: no return" in r.output
    meta = read_scanlog_meta(out)
    p = meta["provenance"]["parameters"]
    assert (
        p["pose_noise_level"] == 2
        and p["noise_all_axes"] is True
        and p["seed"] == 3
        and p["motion_filter"] is True
    )


def test_bad_inputs_one_red_line(tmp_path, capsys):
    bag = make_bag(tmp_path / "run.mcap")
    code, err = run_main(["ingest", str(bag), "-o", str(tmp_path / "x.mcap")], capsys)
    assert code == 1 and "several PointCloud2 topics (/other, /points); choose one with --cloud-topic" in err
    code, err = run_main(["ingest", str(bag), "-o", str(tmp_path / "x.mcap"), "--cloud-topic", "/tf"], capsys)
    assert code == 1 and "cloud topic '/tf' has type tf2_msgs/msg/TFMessage" in err
    code, err = run_main(["ingest", str(tmp_path / "missing.bag"), "-o", str(tmp_path / "x.mcap")], capsys)
    assert code == 1 and "missing.bag: no such file" in err
    nolink = make_bag(tmp_path / "nolink.mcap", tf=False)
    code, err = run_main(
        ["ingest", str(nolink), "-o", str(tmp_path / "x.mcap"), "--cloud-topic", "/points"], capsys
    )
    assert (
        code == 1
        and "frame 'map' does not appear in /tf or /tf_static (known frames: base_link, lidar)" in err
    )
    assert [line for line in err.splitlines() if "error" in line] == [err.splitlines()[-1]]  # one error line
    code, err = run_main(
        ["ingest", str(bag), "-o", str(tmp_path / "x.mcap"), "--cloud-topic", "/points", "--every", "0"],
        capsys,
    )
    assert code == 1 and "--every must be >= 1" in err
    code, err = run_main(
        ["ingest", str(bag), "-o", str(tmp_path / "x.txt"), "--cloud-topic", "/points"], capsys
    )
    assert code == 1 and "name it *.mcap" in err
    code, err = run_main(
        [
            "ingest",
            str(bag),
            "-o",
            str(tmp_path / "x.mcap"),
            "--cloud-topic",
            "/points",
            "--extrinsics",
            "0 0 0 0 0 0 0",
        ],
        capsys,
    )
    assert code == 1 and "--extrinsics '0 0 0 0 0 0 0': the quaternion qx qy qz qw is zero" in err
    code, err = run_main(
        ["ingest", str(bag), "-o", str(tmp_path / "x.mcap"), "--cloud-topic", "/points", "--start", "1000"],
        capsys,
    )
    assert code == 1 and "none read: the --start/--end window" in err
    assert not (tmp_path / "x.mcap").exists()  # nothing half-written
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(bag.read_bytes()[:5000])
    code, err = run_main(["ingest", str(trunc), "-o", str(tmp_path / "x.mcap")], capsys)
    assert code == 1 and "trunc.mcap" in err


def test_ingest_options_are_reusable():
    """Another command gets the same flags and an IngestOptions from its kwargs."""
    seen = {}

    @click.command()
    @click.option("--res", type=float, default=0.1)
    @ingest_options
    def build(res, **kwargs):
        seen["opts"] = options_from_kwargs(kwargs)
        seen["rest"] = dict(kwargs, res=res)

    r = CliRunner().invoke(
        build,
        [
            "--res",
            "0.2",
            "--pose",
            "odom:/odom",
            "--max-yaw-rate",
            "0.5",
            "--noise-axes",
            "rpy",
            "--start",
            "2",
            "--fixed-frame",
            "odom",
        ],
    )
    assert r.exit_code == 0, r.output
    o = seen["opts"]
    assert (o.pose, o.max_yaw_rate, o.noise_all_axes, o.start, o.fixed_frame, o.every) == (
        "odom:/odom",
        0.5,
        True,
        2.0,
        "odom",
        1,
    )
    assert seen["rest"] == {"res": 0.2}
