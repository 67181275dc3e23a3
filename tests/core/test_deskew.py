"""Deskewing arithmetic against hand-computed poses and points (mapqual.core.base.deskew)."""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.deskew import (
    MIN_ROTATION,
    deskew_points,
    interpolate_poses,
    knot_times,
    moves,
    sweep_motion,
)
from mapqual.core.base.transforms import euler_to_quat, make_pose


def _yaw_pose(x, y, z, yaw):
    return make_pose([x, y, z], euler_to_quat(0.0, 0.0, yaw))


def test_interpolation_is_linear_and_slerp_between_knots():
    knots = np.array([0, 100], np.int64)
    poses = np.stack([_yaw_pose(0, 0, 0, 0.0), _yaw_pose(1, 2, 0, np.pi / 2)])
    trans, quats = interpolate_poses(knots, poses, np.array([0, 25, 50, 100, 150, -5]))
    np.testing.assert_allclose(trans[1], [0.25, 0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(trans[2], [0.5, 1.0, 0.0], atol=1e-12)
    # a quarter of the way through a 90 deg turn: 22.5 deg about z
    np.testing.assert_allclose(quats[1], [0, 0, np.sin(np.pi / 16), np.cos(np.pi / 16)], atol=1e-12)
    np.testing.assert_allclose(quats[2], [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-12)
    np.testing.assert_allclose(quats[3], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-12)
    # no extrapolation: before / after the knots, the nearest knot
    np.testing.assert_allclose(trans[4], [1, 2, 0], atol=1e-12)
    np.testing.assert_allclose(trans[5], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(quats[5], [0, 0, 0, 1], atol=1e-12)


def test_interpolation_takes_the_shortest_arc_and_the_right_segment():
    # three knots: 0 -> +170 deg -> -170 deg (= +190): the second segment turns +20 deg, not -340
    knots = np.array([0, 10, 20], np.int64)
    poses = np.stack(
        [_yaw_pose(0, 0, 0, 0.0), _yaw_pose(0, 0, 0, np.radians(170)), _yaw_pose(0, 0, 0, np.radians(-170))]
    )
    _, q = interpolate_poses(knots, poses, np.array([15]))
    yaw = 2 * np.arctan2(q[0, 2], q[0, 3])
    assert np.degrees(yaw) % 360 == pytest.approx(180.0)


def test_deskew_a_sensor_driving_and_turning():
    # 1 m/s along x, no turn: a point 5 m ahead measured 0.1 s after the stamp is 5.1 m ahead of
    # where the sensor was at the stamp
    knots = np.array([0, 100_000_000], np.int64)
    drive = np.stack([_yaw_pose(0, 0, 0, 0.0), _yaw_pose(0.1, 0, 0, 0.0)])
    pts = np.array([[5, 0, 0], [0, 3, 0]], np.float32)
    out, corr = deskew_points(pts, np.array([100_000_000, 0]), knots, drive, drive[0])
    np.testing.assert_allclose(out, [[5.1, 0, 0], [0, 3, 0]], atol=1e-6)
    assert corr == pytest.approx(0.1)
    # turning 90 deg about z over the sweep, sensor at (2, 0, 0): a point on the sensor's x axis at
    # the sweep's end lies on the y axis of the sensor frame at its start
    turn = np.stack([_yaw_pose(2, 0, 1, 0.0), _yaw_pose(2, 0, 1, np.pi / 2)])
    out, corr = deskew_points(
        np.array([[1, 0, 0]], np.float32), np.array([100_000_000]), knots, turn, turn[0]
    )
    np.testing.assert_allclose(out, [[0, 1, 0]], atol=1e-6)
    assert corr == pytest.approx(np.sqrt(2))
    # expressed at another reference (the end pose): the point is back on its own x axis
    out, _ = deskew_points(np.array([[1, 0, 0]], np.float32), np.array([100_000_000]), knots, turn, turn[1])
    np.testing.assert_allclose(out, [[1, 0, 0]], atol=1e-6)


def test_knots_and_the_motion_threshold():
    k = knot_times(1_000, 100_001_000)
    assert k[0] == 1_000 and k[-1] == 100_001_000 and len(k) == 51 and np.all(np.diff(k) <= 2_000_000)
    assert list(knot_times(5, 5)) == [5]
    still = np.stack([_yaw_pose(0, 0, 0, 0.0)] * 3)
    assert sweep_motion(still) == (0.0, 0.0) and not moves(still)
    assert not moves(np.stack([_yaw_pose(0, 0, 0, 0.0), _yaw_pose(0.005, 0, 0, 0.0)]))  # 5 mm
    assert moves(np.stack([_yaw_pose(0, 0, 0, 0.0), _yaw_pose(0.02, 0, 0, 0.0)]))  # 2 cm
    assert moves(np.stack([_yaw_pose(0, 0, 0, 0.0), _yaw_pose(0, 0, 0, 2 * MIN_ROTATION)]))
    # back where it started at the end, but 3 cm away in the middle: it moved
    there_and_back = np.stack([_yaw_pose(0, 0, 0, 0.0), _yaw_pose(0.03, 0, 0, 0.0), _yaw_pose(0, 0, 0, 0.0)])
    assert sweep_motion(there_and_back)[0] == pytest.approx(0.03)
