"""Deskewing in the bag source, on hand-built bags with hand-computed points.

The lidar frame moves along x at 1 m/s (``/tf`` map -> lidar every 50 ms); each cloud holds
the same sensor-frame point (5, 0, 0) measured at three times of the sweep. Deskewed, the
point measured dt after the stamp lies dt m further along x in the map; uncorrected, all
three coincide where the pose at the stamp puts them.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.errors import IngestError
from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.pointcloud2 import OUSTER_DTYPE, make_structured
from mapqual.formats.sources.base import IngestOptions
from mapqual.formats.sources.registry import open_scan_source

S = 1_000_000_000
MS = 1_000_000
SPEED = 1.0  # m/s along x


def _bag(path, times_field: str = "t", offsets=(0, 50 * MS, 100 * MS), tf_until_ms: int = 400):
    pts = np.array([[5.0, 0.0, 0.0]] * 3, np.float32)
    with BagWriter(path) as w:
        for k in range(0, tf_until_ms + 1, 50):
            t = S + k * MS
            w.write_tf(t, [("map", "lidar", (SPEED * k * 1e-3, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))])
        for stamp in (S + 100 * MS, S + 200 * MS):
            if times_field == "t":
                cloud = make_structured(pts, OUSTER_DTYPE, t=np.array(offsets, np.uint32))
            else:  # Velodyne: float32 seconds relative to a stamp at the sweep's end
                dt = np.dtype(
                    {"names": ["x", "y", "z", "time"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12]}
                )
                cloud = np.zeros(3, dt)
                cloud["x"] = 5.0
                cloud["time"] = np.array(offsets, np.float64) * 1e-9
            w.write_cloud("/points", stamp, cloud, "lidar")
    return path


def _scans(path, **kw):
    src = open_scan_source(path, IngestOptions(**kw))
    return list(src), src


def test_each_point_moves_with_the_pose_at_its_time(tmp_path):
    bag = _bag(tmp_path / "ouster.mcap")
    scans, src = _scans(bag)  # auto: per-point times and a moving pose
    assert [s.stamp_ns for s in scans] == [S + 100 * MS, S + 200 * MS]
    for s in scans:
        x0 = (s.stamp_ns - S) * 1e-9 * SPEED  # the sensor at the stamp
        np.testing.assert_allclose(s.origin, [x0, 0, 0], atol=1e-12)  # the rays start there
        np.testing.assert_allclose(s.points[:, 0], x0 + 5 + np.array([0.0, 0.05, 0.1]), atol=1e-5)
    s = src.summary
    assert (s.sweeps_deskewed, s.point_time) == (2, "t (Ouster)")
    assert s.deskew_max_correction == pytest.approx(0.1, abs=1e-6)
    scans, src = _scans(bag, deskew="off")
    for s in scans:
        np.testing.assert_allclose(s.points[:, 0], (s.stamp_ns - S) * 1e-9 + 5, atol=1e-5)
    assert src.summary.sweeps_deskewed == 0 and src.summary.as_dict().get("sweeps_deskewed") is None


def test_velodyne_times_before_the_stamp(tmp_path):
    # -3/32 s and -3/64 s: exact in float32
    bag = _bag(tmp_path / "velodyne.mcap", "time", offsets=(-93_750_000, -46_875_000, 0))
    scans, src = _scans(bag)
    for s in scans:
        x0 = (s.stamp_ns - S) * 1e-9 * SPEED
        np.testing.assert_allclose(s.points[:, 0], x0 + 5 + np.array([-0.09375, -0.046875, 0.0]), atol=1e-5)
    assert (src.summary.point_time, src.summary.sweeps_deskewed) == ("time (Velodyne)", 2)


def test_a_pose_at_rest_or_unknown_over_the_sweep(tmp_path):
    bag = _bag(tmp_path / "ouster.mcap")
    scans, src = _scans(bag, pose="static")  # the pose does not move: mapped with one pose
    assert src.summary.sweeps_deskewed == 0
    np.testing.assert_allclose(scans[0].points[:, 0], 5.0, atol=1e-6)
    # TF ends 250 ms after the start: the second sweep (200 .. 300 ms) is not covered to its end
    short = _bag(tmp_path / "short.mcap", tf_until_ms=250)
    scans, src = _scans(short)  # auto: mapped with one pose, noted
    assert len(scans) == 2 and src.summary.sweeps_deskewed == 1
    assert "no pose over the whole sweep" in src.notes["not deskewed"]
    scans, src = _scans(short, deskew="on")  # on: dropped as having no transform
    assert len(scans) == 1 and src.summary.dropped == {"no transform": 1}
    assert "--deskew on needs the pose over the whole sweep" in src.notes["no transform"]


def test_deskew_on_needs_poses_with_times(tmp_path):
    bag = _bag(tmp_path / "ouster.mcap")
    kitti = tmp_path / "poses.txt"  # KITTI without times: poses matched to scans by index
    kitti.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(IngestError, match="--deskew on needs poses with times; --pose kitti:"):
        _scans(bag, pose=f"kitti:{kitti}", deskew="on")
    scans, src = _scans(bag, pose=f"kitti:{kitti}")  # auto: no times to interpolate, one pose each
    assert len(scans) == 2 and src.summary.sweeps_deskewed == 0
