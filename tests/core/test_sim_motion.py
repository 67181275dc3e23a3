"""The simulator's column times and its sweeps taken while moving (``motion_during_sweep``)."""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.transforms import euler_to_quat, make_pose
from mapqual.core.sim.experiments import SWEEP_POSE_SAMPLES, Experiment, ExperimentConfig
from mapqual.core.sim.lidar import PRESETS, LidarSimulator
from mapqual.core.sim.world import generate_world


@pytest.fixture(scope="module")
def sim():
    world = generate_world("rect", 2, size=20.0, distribution="uniform", seed=3)
    return world, LidarSimulator(world.mesh, "os1-16", mount_height=0.6)


def test_column_times_follow_the_ouster_driver():
    t = PRESETS["os1-16"].column_times_ns()  # 512 columns in 0.1 s: 195 312.5 ns apart
    assert t.dtype == np.uint32 and t[0] == 0 and t[1] == 195_312 and t[2] == 390_625 and t[-1] == 99_804_688


def test_a_sweep_cast_column_by_column(sim):
    _, lidar = sim
    T = make_pose([1.0, -2.0, 0.0], euler_to_quat(0, 0, 0.3))
    still = lidar.scan(T)
    same = lidar.scan(T, column_poses=np.broadcast_to(T, (512, 4, 4)))  # every column from T
    np.testing.assert_array_equal(same.ranges, still.ranges)
    # column j cast from a pose moved 1 m up: a ray hitting the ground is longer by 1 / sin(-elevation)
    up = np.broadcast_to(T, (512, 4, 4)).copy()
    up[7, 2, 3] += 1.0
    moved = lidar.scan(T, column_poses=up)
    other = np.delete(np.arange(512), 7)
    np.testing.assert_array_equal(moved.ranges[:, other], still.ranges[:, other])
    low = -np.asarray(lidar.sensor.elevations)[-1]  # the lowest beam, 22.5 deg down
    assert moved.ranges[-1, 7] - still.ranges[-1, 7] == pytest.approx(1.0 / np.sin(low), rel=1e-4)


def test_motion_during_sweep_poses(sim, tmp_path):
    world, lidar = sim
    wps = tmp_path / "wps.txt"
    wps.write_text("-5 -3\n5 -3\n")
    cfg = dict(kind="waypoints", file=wps, speed=1.5, range_noise=False)
    still = list(Experiment(world, lidar, ExperimentConfig(**cfg)))
    moving = list(Experiment(world, lidar, ExperimentConfig(**cfg, motion_during_sweep=True)))
    assert len(still) == len(moving) and all(f.sweep_poses is None for f in still)
    f = moving[3]
    offs = [o for o, _ in f.sweep_poses]
    assert len(offs) == SWEEP_POSE_SAMPLES and offs[0] == 0 and offs[-1] == 99_804_688
    np.testing.assert_allclose(f.sweep_poses[0][1], f.true_pose, atol=1e-12)
    # 1.5 m/s along +x: the pose at the last column is 0.1497 m further
    np.testing.assert_allclose(f.sweep_poses[-1][1][:3, 3] - f.true_pose[:3, 3], [0.1497070, 0, 0], atol=1e-6)
    # column 0 fires at the stamp, from the same pose as the still sweep; later columns differ
    np.testing.assert_array_equal(f.sweep.ranges[:, 0], still[3].sweep.ranges[:, 0])
    assert not np.allclose(
        np.nan_to_num(f.sweep.ranges[:, 256]), np.nan_to_num(still[3].sweep.ranges[:, 256])
    )
