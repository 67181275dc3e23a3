"""`--pose static`, `--fixed-frame` = the clouds' frame, `--stamp header|log`, the clock-mismatch
error and `mapqual info`'s per-topic frames and times, on small bags the tests write."""

import json

import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.errors import ConfigError
from mapqual.formats.octomap.tree_files import read_octree
from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2
from mapqual.formats.recordings.scanlog import ScanLog
from mapqual.formats.sources.registry import IngestOptions, open_scan_source

S = 1_000_000_000
EPOCH = 1_700_000_000 * S  # the recorder's clock (log times, TF stamps)
RES = 0.25  # a power of two: every coordinate below and its shift by (1, 2, 3) m are exact floats


def lidar_points(k: int) -> np.ndarray:
    """A few hundred points on a 1/16 m lattice around the sensor (walls, floor), scan k."""
    g = np.arange(-3.0, 3.01, 0.5)
    a, b = np.meshgrid(g, g, indexing="ij")
    a, b = a.ravel(), b.ravel()
    walls = [np.c_[np.full_like(a, 4.0 + k / 16), a, b / 2], np.c_[a, np.full_like(a, -3.5), b / 2]]
    floor = np.c_[a, b, np.full_like(a, -1.25)]
    return np.concatenate([*walls, floor]).astype(np.float32)


def static_bag(path, n=3, frame="lidar", header=None, log=None):
    """Clouds only (no TF): cloud k has header stamp ``header(k)`` and log time ``log(k)``."""
    header = header or (lambda k: EPOCH + k * S // 10)
    log = log or header
    with BagWriter(path) as w:
        for k in range(n):
            msg = encode_pointcloud2(lidar_points(k), frame, header(k))
            w.write("/points", header(k), msg, log_time_ns=log(k))
    return path


def moving_bag(path, header, n=4, child="lidar"):
    """map -> lidar on /tf at 10 Hz (epoch stamps), cloud k logged 50 ms after TF sample k."""
    with BagWriter(path) as w:
        for k in range(n + 1):
            t = EPOCH + k * S // 10
            w.write_tf(t, [("map", child, [0.5 * k, 0.25 * k, 0.0], [0, 0, 0, 1])])
            if k < n:
                log_t = t + S // 20
                w.write(
                    "/points",
                    log_t,
                    encode_pointcloud2(lidar_points(k), "lidar", header(k)),
                    log_time_ns=log_t,
                )
    return path


def build(bag, out, capsys, *extra):
    code, _, err = run_cli(["build-map", bag, "-o", out, "--res", RES, "--max-range", 10, *extra], capsys)
    assert code == 0, err
    return read_octree(out)


def same_grid(a, b, shift=(0, 0, 0)) -> bool:
    return (
        a.values.shape == b.values.shape
        and np.array_equal(a.origin_key + np.asarray(shift), b.origin_key)
        and np.array_equal(a.values, b.values, equal_nan=True)
    )


def identity_tum(path, stamps):
    path.write_text("".join(f"{t // S}.{t % S:09d} 0 0 0 0 0 0 1\n" for t in stamps))
    return path


def test_static_pose_equals_an_identity_trajectory_and_shifts_exactly(tmp_path, capsys):
    bag = static_bag(tmp_path / "still.mcap")
    # without TF the default --pose tf says what to do instead
    code, _, err = run_cli(["build-map", bag, "-o", tmp_path / "x.ot"], capsys)
    line = error_line(err)
    assert code == 1 and "no /tf or /tf_static topic" in line and "frame 'lidar'" in line
    assert "--pose static" in line and "--fixed-frame lidar" in line and not (tmp_path / "x.ot").exists()

    static = build(bag, tmp_path / "static.ot", capsys, "--pose", "static")
    tum = identity_tum(tmp_path / "id.tum", [EPOCH + k * S // 10 for k in range(3)])
    ref = build(bag, tmp_path / "tum.ot", capsys, "--pose", f"tum:{tum}")
    assert np.count_nonzero(np.nan_to_num(static.values) > 0) > 100  # occupied voxels exist
    assert same_grid(static, ref)
    # the clouds' own frame as fixed frame: identity without any TF
    assert same_grid(static, build(bag, tmp_path / "ff.ot", capsys, "--fixed-frame", "lidar"))
    # a static pose (1, 2, 3): the same map, (1, 2, 3) m = (4, 8, 12) voxels further
    moved = build(bag, tmp_path / "moved.ot", capsys, "--pose", "static:1 2 3 0 0 0 1")
    assert same_grid(static, moved, shift=(4, 8, 12))
    assert not same_grid(static, moved)


def test_static_pose_is_shared_by_ingest(tmp_path, capsys):
    bag = static_bag(tmp_path / "still.mcap")
    out = tmp_path / "log.mcap"
    code, _, err = run_cli(["ingest", bag, "-o", out, "--pose", "static:1 2 3 0 0 0 1"], capsys)
    assert code == 0, err
    scans = list(ScanLog(out))
    assert len(scans) == 3 and all(np.array_equal(s.origin, [1.0, 2.0, 3.0]) for s in scans)
    np.testing.assert_array_equal(scans[1].points, lidar_points(1) + np.float32([1, 2, 3]))
    code, _, err = run_cli(["ingest", bag, "-o", tmp_path / "bad.mcap", "--pose", "static:1 2"], capsys)
    assert code == 1 and "--pose static" in error_line(err) and "2 numbers" in err


def test_stamp_log_uses_the_log_time(tmp_path, capsys):
    good = moving_bag(tmp_path / "good.mcap", header=lambda k: EPOCH + k * S // 10 + S // 20)
    # the driver stamps with its own clock: seconds since boot, far from the TF (epoch) stamps
    boot = moving_bag(tmp_path / "boot.mcap", header=lambda k: 5 * S + k * S // 10)
    ref = build(good, tmp_path / "good.ot", capsys)
    assert not same_grid(ref, build(good, tmp_path / "still.ot", capsys, "--pose", "static"))  # it moves
    assert same_grid(ref, build(boot, tmp_path / "log.ot", capsys, "--stamp", "log"))
    # header stamps 0: the log time is taken with either choice
    zero = moving_bag(tmp_path / "zero.mcap", header=lambda k: 0)
    assert same_grid(ref, build(zero, tmp_path / "zero.ot", capsys))
    assert same_grid(ref, build(zero, tmp_path / "zero_log.ot", capsys, "--stamp", "log"))
    # the scans' stamps are the log times
    scans = list(open_scan_source(boot, IngestOptions(stamp="log")))
    assert [s.stamp_ns for s in scans] == [EPOCH + k * S // 10 + S // 20 for k in range(4)]


def test_clock_mismatch_names_both_ranges_and_the_option(tmp_path, capsys):
    boot = moving_bag(tmp_path / "boot.mcap", header=lambda k: 5 * S + k * S // 10)
    code, _, err = run_cli(["build-map", boot, "-o", tmp_path / "m.ot"], capsys)
    line = error_line(err)
    assert code == 1 and not (tmp_path / "m.ot").exists()
    assert "header stamps of /points) 5.000 .. 5.300 s" in line
    assert "pose times (/tf) 1700000000.000 .. 1700000000.400 s" in line
    assert "log times (1700000000.050 .. 1700000000.350 s) match: use --stamp log" in line
    # the other way round: header stamps right, a log time days away
    days = moving_bag(tmp_path / "days.mcap", header=lambda k: EPOCH + k * S // 10 + S // 20)
    scans = list(open_scan_source(days, IngestOptions()))
    assert len(scans) == 4
    with pytest.raises(Exception, match=r"log times of /points\) .* match: use --stamp header"):
        list(
            open_scan_source(
                _shift_log(days, tmp_path / "late.mcap", 3 * 86400 * S), IngestOptions(stamp="log")
            )
        )
    # a trajectory on another clock than both: both ranges, and what else to do
    tum = identity_tum(tmp_path / "sim.tum", [100 * S + k * S // 10 for k in range(5)])
    code, _, err = run_cli(["build-map", boot, "-o", tmp_path / "t.ot", "--pose", f"tum:{tum}"], capsys)
    line = error_line(err)
    assert code == 1 and f"pose times (trajectory {tum}) 100.000 .. 100.400 s" in line
    assert "do not match either (--stamp log)" in line and "5.000 .. 5.300 s" in line


def _shift_log(src, dst, dt):
    """A copy of bag ``src`` whose log times are ``dt`` later (header stamps unchanged)."""
    from mapqual.formats.recordings.bags import open_bag

    with open_bag(src) as bag, BagWriter(dst) as w:
        for topic, t, msg in bag.read():
            w.write(topic, t, msg, log_time_ns=t + dt)
    return dst


def test_empty_child_frame_id_is_named_as_such(tmp_path, capsys):
    p = tmp_path / "odom.mcap"
    with BagWriter(p) as w:
        for k in range(3):
            t = EPOCH + k * S
            w.write_odometry("/odom", t, "odom", "", [k, 0, 0], [0, 0, 0, 1])  # 1 s apart
            w.write_cloud("/points", t + S // 2, lidar_points(0), "lidar")
    code, _, err = run_cli(
        ["build-map", p, "-o", tmp_path / "m.ot", "--pose", "odom:/odom", "--fixed-frame", "odom"], capsys
    )
    line = error_line(err)
    assert code == 1 and "'odom'->'(empty child_frame_id)'" in line and "</odom>" not in line
    code, out, _ = run_cli(["info", p], capsys)
    assert code == 0 and "odom -> (empty child_frame_id)" in out


def test_info_shows_frames_and_both_clocks_per_topic(tmp_path, capsys):
    boot = moving_bag(tmp_path / "boot.mcap", header=lambda k: 5 * S + k * S // 10)
    code, out, _ = run_cli(["info", boot, "--json"], capsys)
    d = json.loads(out)
    topics = {t["name"]: t for t in d["topics"]}
    pts = topics["/points"]
    assert (
        pts["frame_ids"] == ["lidar"] and pts["count"] == 4 and pts["type"] == "sensor_msgs/msg/PointCloud2"
    )
    assert pts["header_stamps_s"] == pytest.approx([5.0, 5.3])
    assert pts["log_times_s"] == pytest.approx([1_700_000_000.05, 1_700_000_000.35])
    tf = topics["/tf"]
    assert tf["frame_ids"] == ["map"] and tf["child_frame_ids"] == ["lidar"]
    assert tf["header_stamps_s"] == pytest.approx([1_700_000_000.0, 1_700_000_000.4])
    assert d["tf_tree"] and d["clouds"]["/points"]["frame_id"] == "lidar"  # today's keys are kept
    notes = " ".join(d["clock_notes"])
    assert "/points: header stamps 5.000 .. 5.300 s" in notes and "--stamp log" in notes
    code, text, _ = run_cli(["info", boot], capsys)
    assert code == 0 and "topic times" in text and "5 .. 5.3" in text and "note: /points" in text
    # a bag on one clock has no note
    good = moving_bag(tmp_path / "good.mcap", header=lambda k: EPOCH + k * S // 10 + S // 20)
    code, out, _ = run_cli(["info", good, "--json"], capsys)
    assert "clock_notes" not in json.loads(out)
    # ROS 1: the same header read from the ROS 1 layout
    ros1 = tmp_path / "s.bag"
    with BagWriter(ros1, format="ros1") as w:
        w.write("/points", 7 * S, encode_pointcloud2(lidar_points(0), "", 7 * S), log_time_ns=EPOCH)
    code, out, _ = run_cli(["info", ros1, "--json"], capsys)
    t = json.loads(out)["topics"][0]
    assert (
        t["frame_ids"] == [""] and t["header_stamps_s"] == [7.0, 7.0] and t["log_times_s"] == [1.7e9, 1.7e9]
    )
    code, text, _ = run_cli(["info", ros1], capsys)
    assert "(empty frame_id)" in text


def test_stamp_is_checked(tmp_path, capsys):
    from mapqual.formats.sources.scan_filters import validate_options

    with pytest.raises(ConfigError, match="^stamp must be one of header, log; got 'sensor'$"):
        validate_options(IngestOptions(stamp="sensor"))
    code, _, err = run_cli(
        ["build-map", static_bag(tmp_path / "b.mcap"), "-o", tmp_path / "m.ot", "--stamp", "x"], capsys
    )
    assert code == 2 and "'x' is not one of 'header', 'log'" in err


def test_static_pose_is_the_body_pose_when_tf_mounts_the_sensor(tmp_path):
    """As tum/kitti poses: a static TF link base_link -> lidar mounts the sensor on the body."""
    p = tmp_path / "mounted.mcap"
    with BagWriter(p) as w:
        w.write_tf(EPOCH, [("base_link", "lidar", [0.0, 0.0, 1.5], [0, 0, 0, 1])], static=True)
        for k in range(2):
            w.write_cloud("/points", EPOCH + k * S // 10, lidar_points(k), "lidar")
    src = open_scan_source(p, IngestOptions(pose="static:10 0 0 0 0 0 1"))
    scans = list(src)
    assert [list(s.origin) for s in scans] == [[10.0, 0.0, 1.5]] * 2
    np.testing.assert_array_equal(scans[0].points, lidar_points(0) + np.float32([10, 0, 1.5]))
    assert "static TF parent of 'lidar'" in src.notes["pose frame"]
