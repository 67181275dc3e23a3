"""Simulated experiments: trajectories (hand-checked geometry), input files, seeds and noise streams."""

import numpy as np
import pytest

from mapqual.core.base.errors import SimulationError
from mapqual.core.sim.experiments import Experiment, ExperimentConfig, plan_trajectory, pose_xyyaw
from mapqual.core.sim.lidar import LidarSimulator, sensor_from_dict
from mapqual.core.sim.world import generate_world

RATE = 10.0


@pytest.fixture(scope="module")
def world():
    return generate_world("rect", 6, size=40, distribution="uniform", seed=11)


@pytest.fixture(scope="module")
def small_sim(world):
    sensor = sensor_from_dict(
        {
            "name": "tiny",
            "channels": 4,
            "vertical_fov_deg": [-20, 10],
            "columns": 64,
            "rate_hz": RATE,
            "min_range": 0.3,
            "max_range": 60,
        }
    )
    return LidarSimulator(world.mesh, sensor, mount_height=0.6)


def test_random_stops_are_free_and_repeat(world):
    cfg = ExperimentConfig("random", stops=12, scans_per_stop=3, seed=4)
    plan = plan_trajectory(world, cfg, RATE)
    assert [k for k, _, _ in plan] == list(range(36))
    assert [s for _, _, s in plan] == [i // 3 for i in range(36)]
    xy = np.array([T[:2, 3] for _, T, _ in plan])
    assert world.is_free(xy, 0.5).all()
    for i in range(12):
        np.testing.assert_array_equal(plan[3 * i][1], plan[3 * i + 2][1])
    assert np.all(np.array([T[2, 3] for _, T, _ in plan]) == 0.0)  # base on the ground


def test_waypoints_drive_at_speed_and_turn_in_place(world, tmp_path):
    # a free L-shaped path: 4 m along +x, then 3 m along +y
    f = tmp_path / "wp.csv"
    pts = world.random_free_positions(400, np.random.default_rng(0))
    a = next(
        p
        for p in pts
        if world.is_free(np.linspace(p, p + [4, 0], 50)).all()
        and world.is_free(np.linspace(p + [4, 0], p + [4, 3], 40)).all()
    )
    f.write_text(f"x,y\n{a[0]},{a[1]}\n{a[0] + 4},{a[1]}\n{a[0] + 4},{a[1] + 3}\n")
    plan = plan_trajectory(world, ExperimentConfig("waypoints", file=f, speed=0.5, yaw_rate=1.0), RATE)
    poses = np.array([pose_xyyaw(T) for _, T, _ in plan])
    # 4 m at 0.5 m/s, a quarter turn at 1 rad/s, 3 m at 0.5 m/s
    expected_duration = 4 / 0.5 + (np.pi / 2) / 1.0 + 3 / 0.5
    assert len(plan) == int(np.floor(expected_duration * RATE)) + 1
    step = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    assert step.max() == pytest.approx(0.5 / RATE)
    np.testing.assert_allclose(poses[:80, 2], 0.0, atol=1e-12)  # heading along +x first
    t_last = (len(plan) - 1) / RATE
    short = 0.5 * (expected_duration - t_last)  # the last sweep comes just before the end
    np.testing.assert_allclose(poses[-1], [a[0] + 4, a[1] + 3 - short, np.pi / 2], atol=1e-9)
    # during the turn the robot stands at the corner
    turning = np.abs(step) < 1e-12
    assert turning.sum() == pytest.approx(np.pi / 2 * RATE, abs=1.5)


def test_waypoints_outside_world_or_through_assets(world, tmp_path):
    p = world.random_free_positions(1, np.random.default_rng(1))[0]
    f = tmp_path / "out.txt"
    f.write_text(f"{p[0]} {p[1]}\n25 0\n")
    with pytest.raises(SimulationError, match=r"out.txt:2: waypoint: \(25.000, 0.000\) is outside the world"):
        plan_trajectory(world, ExperimentConfig("waypoints", file=f), RATE)
    one = generate_world("rect", 1, size=20, distribution="grid", seed=0)  # a single cuboid at the origin
    assert one.asset_centres().tolist() == [[0.0, 0.0]]
    g = tmp_path / "through.txt"
    g.write_text("-5 0\n5 0\n")
    with pytest.raises(SimulationError, match="from waypoint 1 to 2 hits an asset"):
        plan_trajectory(one, ExperimentConfig("waypoints", file=g), RATE)
    g.write_text("-5 0\n0 0.5\n")
    with pytest.raises(
        SimulationError, match=r"through.txt:2: waypoint: \(0.000, 0.500\) collides with an asset"
    ):
        plan_trajectory(one, ExperimentConfig("waypoints", file=g), RATE)
    h = tmp_path / "one.txt"
    h.write_text(f"{p[0]} {p[1]}\n")
    with pytest.raises(SimulationError, match="at least 2 waypoints"):
        plan_trajectory(world, ExperimentConfig("waypoints", file=h), RATE)


def test_front_and_lat_same_duration_and_minimum_distance(world):
    cfg = dict(line_length=8.0, clearance=1.5, speed=0.5, seed=3)
    front = plan_trajectory(world, ExperimentConfig("front", **cfg), RATE)
    lat = plan_trajectory(world, ExperimentConfig("lat", **cfg), RATE)
    assert len(front) == len(lat) == 8.0 / 0.5 * RATE + 1
    c = world.asset_centres()
    i = int(np.argmin(np.linalg.norm(c, axis=1)))
    d_f = np.array([np.linalg.norm(T[:2, 3] - c[i]) for _, T, _ in front])
    d_l = np.array([np.linalg.norm(T[:2, 3] - c[i]) for _, T, _ in lat])
    d_min = world.placements[i].footprint + 1.5
    assert np.all(np.diff(d_f) < 0)  # driving toward the asset
    assert d_f.min() == pytest.approx(d_min) and d_l.min() == pytest.approx(d_min, abs=1e-9)
    assert np.argmin(d_l) == len(lat) // 2  # closest at mid-line
    # FRONT heads at the asset, LAT keeps it on the side
    x, y, yaw = pose_xyyaw(front[0][1])
    to_asset = np.arctan2(c[i, 1] - y, c[i, 0] - x)
    assert np.cos(yaw - to_asset) == pytest.approx(1.0)
    x, y, yaw = pose_xyyaw(lat[len(lat) // 2][1])
    assert abs(np.cos(yaw - np.arctan2(c[i, 1] - y, c[i, 0] - x))) < 1e-9


def test_stops_file_xy_yaw_and_tum(world, tmp_path):
    p = world.random_free_positions(2, np.random.default_rng(5))
    f = tmp_path / "stops.txt"
    f.write_text(f"# x y yaw\n{p[0, 0]} {p[0, 1]} 0.5\n{p[1, 0]} {p[1, 1]} -1.0\n")
    plan = plan_trajectory(world, ExperimentConfig("stops", file=f, scans_per_stop=2), RATE)
    assert len(plan) == 4
    np.testing.assert_allclose(pose_xyyaw(plan[2][1]), [p[1, 0], p[1, 1], -1.0])
    tum = tmp_path / "stops.tum"
    q = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]
    tum.write_text(f"1.0 {p[0, 0]} {p[0, 1]} 0 {q[0]} {q[1]} {q[2]} {q[3]}\n")
    plan = plan_trajectory(world, ExperimentConfig("stops", file=tum), RATE)
    np.testing.assert_allclose(pose_xyyaw(plan[0][1]), [p[0, 0], p[0, 1], 0.5])
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3 4\n")
    with pytest.raises(SimulationError, match="bad.txt:1: expected 'x y yaw' or TUM"):
        plan_trajectory(world, ExperimentConfig("stops", file=bad), RATE)


def test_frames_are_seeded_and_noise_streams_independent(world, small_sim):
    base = dict(stops=4, scans_per_stop=2, seed=8)
    a = list(Experiment(world, small_sim, ExperimentConfig("random", pose_noise_level=2, **base)))
    b = list(Experiment(world, small_sim, ExperimentConfig("random", pose_noise_level=2, **base)))
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.sweep.ranges, fb.sweep.ranges)
        np.testing.assert_array_equal(fa.mapping_pose, fb.mapping_pose)
    assert [f.stamp_ns for f in a] == [1_000_000_000 + k * 100_000_000 for k in range(8)]
    # two scans at one stop: same true pose, different range noise, different pose noise
    assert not np.array_equal(np.nan_to_num(a[0].sweep.ranges), np.nan_to_num(a[1].sweep.ranges))
    assert not np.array_equal(a[0].mapping_pose, a[1].mapping_pose)
    # noise off: exact ray-cast ranges and the true pose; trajectory unchanged
    c = list(Experiment(world, small_sim, ExperimentConfig("random", range_noise=False, **base)))
    for fa, fc in zip(a, c):
        np.testing.assert_array_equal(fa.true_pose, fc.true_pose)
        np.testing.assert_array_equal(fc.mapping_pose, fc.true_pose)
        np.testing.assert_array_equal(fc.sweep.ranges, small_sim.scan(fc.true_pose).ranges)
    # pose noise does not change the range noise draws
    d = list(Experiment(world, small_sim, ExperimentConfig("random", pose_noise_level=0, **base)))
    np.testing.assert_array_equal(d[3].sweep.ranges, a[3].sweep.ranges)


def test_bad_experiment_parameters(world):
    with pytest.raises(SimulationError, match="unknown experiment 'spiral'"):
        plan_trajectory(world, ExperimentConfig("spiral"), RATE)
    with pytest.raises(SimulationError, match="--stops must be >= 1"):
        plan_trajectory(world, ExperimentConfig("random", stops=0), RATE)
    with pytest.raises(SimulationError, match="--speed must be > 0"):
        plan_trajectory(world, ExperimentConfig("front", speed=0), RATE)
    with pytest.raises(SimulationError, match="needs a waypoints FILE"):
        plan_trajectory(world, ExperimentConfig("waypoints"), RATE)
