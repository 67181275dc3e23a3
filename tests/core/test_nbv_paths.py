"""Path-aware NBV and navigation runs: the path gain on hand-built scenes (against the point gain
and hand-counted unions), the sampling of a path, and `explore --motion drive` on a tiny world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.grids import FREE, GroundGrid
from mapqual.core.nbv.paths import path_length, sample_along
from mapqual.core.nbv.planner import NBVPlanner, PlannerConfig
from mapqual.core.nbv.visibility import SensorGeometry
from mapqual.core.stats.grid import StatsGrid, add_observation

LOG1000 = math.log(1.0 / 1e-3)


def _unknown_map(nx, ny, nz, z0=0) -> VoxelGrid:
    return VoxelGrid(
        np.full((nx, ny, nz), np.nan, np.float32),
        0.1,
        np.array([KEY_OFFSET, KEY_OFFSET, KEY_OFFSET + z0]),
        kind="logodds",
    )


def _free_ground(nx, ny) -> GroundGrid:
    s = np.full((nx, ny), FREE, np.uint8)
    return GroundGrid(1.0, np.zeros(2, np.int64), s, np.ones((nx, ny), np.float32))


# ------------------------------------------------------------------------------ sampling
def test_sample_along_spacing_and_end_excluded():
    wp = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])  # 3 m
    assert path_length(wp) == pytest.approx(3.0)
    pos, head = sample_along(wp, 1.0)  # s = 1, 2 (3 is the goal)
    np.testing.assert_allclose(pos, [[1.0, 0.0], [2.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(head, [0.0, math.pi / 2])  # at a corner: the heading of the next segment
    pos, head = sample_along(wp, 0.4)  # s = 0.4 ... 2.8
    assert len(pos) == 7
    np.testing.assert_allclose(pos[-1], [2.0, 0.8], atol=1e-12)
    assert head[-1] == pytest.approx(math.pi / 2)
    assert len(sample_along(wp, 3.0)[0]) == 0 and len(sample_along(wp, 5.0)[0]) == 0
    with pytest.raises(ConfigError, match="spacing"):
        sample_along(wp, 0.0)


def _reference_entries(ground, cm, ij, start_xy, spacing):
    """A candidate's viewpoints from `sample_along` in numpy: [(cell, sweeps, is the goal)] with runs
    of samples in one cell merged, the goal cell last with one sweep more."""
    from mapqual.core.nbv.paths import path_waypoints

    pos, _ = sample_along(path_waypoints(ground, cm, ij, start_xy), spacing)
    out: list = []
    for c in (ground.cell_of(pos) + ground.origin).tolist():
        if out and out[-1][0] == tuple(c):
            out[-1][1] += 1
        else:
            out.append([tuple(c), 1, False])
    goal = tuple((np.asarray(ij) + ground.origin).tolist())
    if out and out[-1][0] == goal:
        out[-1][1] += 1
        out[-1][2] = True
    else:
        out.append([goal, 1, True])
    return out


@pytest.mark.parametrize("spacing", [0.1, 0.37, 1.0, 50.0])
def test_path_viewpoints_match_sample_along(rng, spacing):
    """The planner's numba walk of every candidate's path samples the polyline as `sample_along`
    (the drive of explore) does, on a ground grid with obstacles and an off-centre robot."""
    from mapqual.core.nbv.grids import OBSTACLE, costmap_bfs
    from mapqual.core.nbv.paths import path_viewpoints

    ground = _free_ground(15, 12)
    ground.origin = np.array([-4, 3], np.int64)
    ground.state[rng.random(ground.shape) < 0.2] = OBSTACLE
    start = np.array([3, 4])
    ground.state[start[0], start[1]] = FREE
    cm = costmap_bfs(ground, start)
    cand = np.argwhere(cm.reachable)
    cand = cand[np.any(cand != start, axis=1)]
    assert len(cand) > 30
    start_xy = ground.centre(start) + np.array([0.31, -0.22])
    cells, ptr, vp, mult, goal = path_viewpoints(ground, cm, cand, start_xy, spacing)
    for k, ij in enumerate(cand):
        got = [[tuple(cells[vp[e]].tolist()), int(mult[e]), bool(goal[e])] for e in range(ptr[k], ptr[k + 1])]
        assert got == _reference_entries(ground, cm, ij, start_xy, spacing), k


# ------------------------------------------------------------------------------ path gain
def _open_scene(policy="nobs"):
    """A 12 x 8 m open field, the map unknown, random prior observations (as the planner tests)."""
    ground = _free_ground(12, 8)
    grid = _unknown_map(120, 80, 40, -2)
    stats = StatsGrid.empty(1.0, (0, 0, 0), (12, 8, 3))
    rng = np.random.default_rng(0)
    for _ in range(40):
        c = np.unique(rng.integers(0, stats.shape, size=(5, 3)), axis=0)
        add_observation(stats, c, np.array([rng.uniform(0, 12), rng.uniform(0, 8), 0.6]))
    cfg = PlannerConfig(
        policy=policy,
        bbox=(0, 0, 0, 12, 8, 3),
        search_range=4.0,
        sensor=SensorGeometry(sensor_range=4.0, vfov=(-30.0, 30.0), mount_height=0.6),
    )
    return ground, grid, stats, cfg


@pytest.mark.parametrize("policy", ["nobs", "rmin", "nomega", "sigma"])
def test_path_gain_equals_point_gain_without_sweeps_before_the_goal(policy):
    """A sweep spacing longer than every path: no sample before any goal, so the path gain is the
    point gain (same visible sets, same predicted statistics), also at the second greedy step."""
    ground, grid, stats, cfg = _open_scene(policy)
    plans = {}
    for gain in ("point", "path"):
        cfg.gain, cfg.speed, cfg.sweep_period = gain, 100.0, 1.0  # 100 m between sweeps
        plans[gain] = NBVPlanner(cfg).plan(
            grid, stats, (6.3, 4.4, 0.0), ground=ground, steps=2, rng=np.random.default_rng(1)
        )
    for a, b in zip(plans["point"].steps, plans["path"].steps):
        assert a.candidates["gain"].max() > 0
        np.testing.assert_allclose(b.candidates["gain"], a.candidates["gain"], rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(b.candidates["n_visible"], a.candidates["n_visible"])
        assert b.goal_cell == a.goal_cell
        got = {tuple(c) for c in b.visible_cells.tolist()}
        assert got == {tuple(c) for c in a.visible_cells.tolist()}
        assert got == {tuple(c) for c in b.goal_visible_cells.tolist()}


class _Bundle:
    """The part of a `PredictorBundle` the planner uses."""

    def __init__(self, models):
        self.models = models

    def predictor(self, group, set_name):
        return self.models[set_name]


def test_quality_path_gain_equals_its_point_gain_without_sweeps_before_the_goal(rng):
    from mapqual.core.stats.predictor import QualityPredictor

    ground, grid, stats, cfg = _open_scene("quality")
    X = np.column_stack(
        [
            rng.integers(1, 30, 300),
            rng.uniform(0.5, 10, 300),
            rng.integers(1, 32, 300),
            rng.uniform(0, 0.8, 300),
        ]
    )
    models = {
        s: QualityPredictor(n_estimators=4, random_state=1).fit(
            X, w * X[:, 1] - X[:, 0] + rng.normal(0, 0.1, 300)
        )
        for s, w in (("occ", 0.3), ("empty", 1.0))
    }
    grid.values[50:52, 30:32, 5] = 0.5  # an occupied voxel (p 0.62, not blocking): one cuboid uses "occ"
    gains = {}
    for gain in ("point", "path"):
        cfg.gain, cfg.speed, cfg.sweep_period = gain, 100.0, 1.0
        st = NBVPlanner(cfg, _Bundle(models)).plan(grid, stats, (6.5, 4.5, 0.0), ground=ground).steps[0]
        gains[gain] = st.candidates["gain"]
    assert np.ptp(gains["point"]) > 0
    np.testing.assert_allclose(gains["path"], gains["point"], rtol=1e-12, atol=1e-15)


def _corridor():
    """7 x 3 open cells, one cuboid layer at the lidar's height, a 1.2 m sensor: each viewpoint
    sees its own cuboid and its four edge neighbours (the diagonals are 1.41 m away)."""
    ground = _free_ground(7, 3)
    grid = _unknown_map(70, 30, 10)
    stats = StatsGrid.empty(1.0, (0, 0, 0), (7, 3, 1))
    cfg = PlannerConfig(
        policy="nobs",
        bbox=(0, 0, 0, 7, 3, 1),
        search_range=5.0,
        gain="path",
        speed=1.0,
        sweep_period=0.4,  # a sweep every 0.4 m
        sensor=SensorGeometry(sensor_range=1.2, vfov=(-30.0, 30.0), mount_height=0.5),
    )
    return ground, grid, stats, cfg


def _hand_union(views):
    """{cuboid (i, j): sweeps that see it} from {viewpoint cell: sweeps taken there}."""
    seen: dict = {}
    for (i, j), w in views.items():
        for c in ((i, j), (i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
            if 0 <= c[0] < 7 and 0 <= c[1] < 3:
                seen[c] = seen.get(c, 0) + w
    return seen


def test_path_gain_counts_a_cuboid_seen_from_several_sweeps_once():
    ground, grid, stats, cfg = _corridor()
    st = NBVPlanner(cfg).plan(grid, stats, (1.5, 1.5, 0.0), ground=ground).steps[0]
    cand = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(st.candidates["ix"], st.candidates["iy"]))}
    assert set(cand) == {(2, 1), (3, 1), (4, 1), (5, 1)}
    # goal (3, 1): the path (1.5, 1.5) -> (2.5, 1.5) -> (3.5, 1.5), 2 m; sweeps at s = 0.4 (x 1.9, the
    # robot's cell), 0.8 and 1.2 (x 2.3, 2.7: cell (2, 1)), 1.6 (x 3.1: the goal's cell), then the goal
    views = {(1, 1): 1, (2, 1): 2, (3, 1): 2}
    seen = _hand_union(views)
    assert len(seen) == 11 and seen[(2, 1)] == 5  # seen by all 5 sweeps, counted once
    k = cand[(3, 1)]
    assert st.candidates["n_visible"][k] == 11  # the union, not 5 + 5 + 5 visible sets
    expected = np.mean([math.log(n) + LOG1000 for n in seen.values()])  # unobserved: log(n / 1e-3)
    assert st.candidates["gain"][k] == pytest.approx(expected, rel=1e-12)
    # goal (2, 1): a 1 m path, sweeps at x 1.9 (the robot's cell) and 2.3 (the goal's), then the goal
    seen2 = _hand_union({(1, 1): 1, (2, 1): 2})
    assert st.candidates["n_visible"][cand[(2, 1)]] == len(seen2) == 8
    assert st.candidates["gain"][cand[(2, 1)]] == pytest.approx(
        np.mean([math.log(n) + LOG1000 for n in seen2.values()]), rel=1e-12
    )
    # the point gain of (3, 1): its 5 cuboids, one observation each
    cfg.gain = "point"
    pt = NBVPlanner(cfg).plan(grid, stats, (1.5, 1.5, 0.0), ground=ground).steps[0]
    assert pt.candidates["n_visible"][k] == 5
    assert pt.candidates["gain"][k] == pytest.approx(LOG1000, rel=1e-12)


def test_path_gain_predicted_sigma_adds_every_view_direction():
    """σ_θ of the cuboid (2, 1) after the path to (3, 1): seen from (1, 1) once (unit vector −x),
    from its own cell twice (distance 0: no direction) and from (3, 1) twice (+x): Σu = +x,
    n = 5, σ = 1 − 1/5; the mean over the union of the surprisals against s0 = 1e−3."""
    ground, grid, stats, cfg = _corridor()
    cfg.policy = "sigma"
    st = NBVPlanner(cfg).plan(grid, stats, (1.5, 1.5, 0.0), ground=ground).steps[0]
    k = [
        i
        for i in range(len(st.candidates["x"]))
        if (st.candidates["ix"][i], st.candidates["iy"][i]) == (3, 1)
    ]
    views = {(1, 1): 1, (2, 1): 2, (3, 1): 2}
    sig = []
    for c in _hand_union(views):
        u, n = np.zeros(3), 0
        for v, w in views.items():
            if abs(v[0] - c[0]) + abs(v[1] - c[1]) <= 1:
                d = np.array([v[0] - c[0], v[1] - c[1], 0.0])
                n += w
                if np.linalg.norm(d) > 0:
                    u += w * d / np.linalg.norm(d)
        s = 1.0 - np.linalg.norm(u) / n if n > 1 else 0.0
        sig.append(math.log(s) + LOG1000 if s > 1e-3 else 0.0)
    assert st.candidates["gain"][k[0]] == pytest.approx(np.mean(sig), rel=1e-12)


@pytest.mark.parametrize("policy", ["nobs", "sigma"])
def test_path_gain_second_step_starts_from_the_first_paths_observations(policy):
    """``steps=2``: the second decision sees the statistics after every sweep of the first path —
    the same gains as a fresh plan from the first goal on statistics that observed those sweeps."""
    ground, grid, stats, cfg = _corridor()
    cfg.policy = policy
    plan = NBVPlanner(cfg).plan(grid, stats, (1.5, 1.5, 0.0), ground=ground, steps=2)
    s1 = plan.steps[0]
    observed = stats.copy()
    goal_ij = np.array(s1.goal_cell) - ground.origin
    for (i, j), w, _ in _reference_entries(ground, s1.costmap, goal_ij, (1.5, 1.5), 0.4):
        cells = [(a, b, 0) for a, b in ((i, j), (i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))]
        cells = np.array([c for c in cells if 0 <= c[0] < 7 and 0 <= c[1] < 3])
        for _ in range(w):
            add_observation(observed, cells, np.array([i + 0.5, j + 0.5, 0.5]))
    again = NBVPlanner(cfg).plan(grid, observed, s1.goal, ground=ground).steps[0]
    assert plan.steps[1].start[:2] == s1.goal[:2]
    np.testing.assert_allclose(plan.steps[1].candidates["gain"], again.candidates["gain"], rtol=1e-12)
    assert plan.steps[1].candidates["gain"].max() > 0


def test_path_gain_with_ground_heights_puts_each_sweep_at_its_cells_ground():
    """``--ground-z auto``: a viewpoint's lidar stands at its own cell's ground. Flat heights give
    the plane's gains; cell (2, 1) raised by 0.5 m puts its lidar 0.5 m above the cuboid layer's
    centre, so its own cuboid (straight below, −90°) leaves its view: the cuboid (2, 1) on the
    path to (3, 1) is seen by 3 sweeps instead of 5 (the union keeps its 11 cuboids)."""
    from mapqual.core.nbv.ground_height import GroundHeights

    ground, grid, stats, cfg = _corridor()
    pose = (1.5, 1.5, 0.0)
    flat = GroundHeights(1.0, np.zeros(2, np.int64), np.zeros((7, 3)), np.ones((7, 3), bool))
    plane = NBVPlanner(cfg).plan(grid, stats, pose, ground=ground).steps[0]
    st = NBVPlanner(cfg).plan(grid, stats, pose, ground=ground, heights=flat).steps[0]
    np.testing.assert_allclose(st.candidates["gain"], plane.candidates["gain"], rtol=1e-12)
    raised = GroundHeights(1.0, np.zeros(2, np.int64), np.zeros((7, 3)), np.ones((7, 3), bool))
    raised.z[2, 1] = 0.5
    st = NBVPlanner(cfg).plan(grid, stats, pose, ground=ground, heights=raised).steps[0]
    k = next(
        i
        for i in range(len(st.candidates["x"]))
        if (st.candidates["ix"][i], st.candidates["iy"][i]) == (3, 1)
    )
    seen = _hand_union({(1, 1): 1, (2, 1): 2, (3, 1): 2})
    seen[(2, 1)] -= 2
    assert st.candidates["n_visible"][k] == 11
    expected = np.mean([math.log(n) + LOG1000 for n in seen.values()])
    assert st.candidates["gain"][k] == pytest.approx(expected, rel=1e-12)


def test_gain_and_speed_errors_name_their_option():
    with pytest.raises(ConfigError, match="^gain 'line'; expected one of point, path") as exc:
        NBVPlanner(PlannerConfig(gain="line"))
    assert exc.value.parameter == "gain"
    with pytest.raises(ConfigError, match="positive speed") as exc:
        NBVPlanner(PlannerConfig(speed=0.0))
    assert exc.value.parameter == "speed"


# ------------------------------------------------------------------------------ drive
@pytest.fixture(scope="module")
def tiny_world():
    from mapqual.core.sim.world import generate_world

    return generate_world("rect", 3, 16.0, "uniform", 5)


def test_drive_sweeps_along_the_path_deterministically(tiny_world):
    from mapqual.core.nbv.exploration import ExploreConfig, run_exploration

    cfg = dict(
        policy="nobs", max_goals=2, discovered=0.99, seed=2, motion="drive", sweep_every=8, pose_noise_level=1
    )
    a = run_exploration(tiny_world, ExploreConfig(**cfg))
    b = run_exploration(tiny_world, ExploreConfig(**cfg))
    t = a.table
    assert a.stop_reason == "max goals 2 reached"
    np.testing.assert_array_equal(a.map_grid.values, b.map_grid.values)
    for k in ("x", "y", "Q", "path_sweeps", "sweeps", "time", "travelled"):
        np.testing.assert_array_equal(t[k], b.table[k])
    assert np.all(np.isfinite(t["Q"]))
    assert t["path_sweeps"][0] == 0 and np.all(t["path_sweeps"][1:] > 0)
    assert t["path_sweeps"].sum() > len(t["stop"]) - 1  # more sweeps on the way than goals
    assert t["sweeps"][-1] == t["path_sweeps"].sum() + 3 * len(t["stop"]) == len(a.true_poses)
    # every sweep, on the way too, is mapped from a noisy pose (level 1), the same noise in both runs
    err = np.array([np.linalg.norm(m[:3, :3] - p[:3, :3]) for m, p in zip(a.mapping_poses, a.true_poses)])
    assert np.all(err > 0)
    np.testing.assert_array_equal(np.stack(a.mapping_poses), np.stack(b.mapping_poses))
    # sweeps every 8 periods (0.8 s) at 1 m/s: 0.8 m apart along the path; none at the goal itself
    spacing = 0.8
    driven = np.diff(t["travelled"])
    assert np.all(driven > 0)
    np.testing.assert_array_equal(t["path_sweeps"][1:], np.ceil(driven / spacing - 1e-9) - 1)
    xy = np.array([T[:2, 3] for T in a.true_poses])
    leg = xy[2 : 3 + int(t["path_sweeps"][1]) + 1]  # the start's last sweep, the path, goal 1
    assert np.all(np.linalg.norm(np.diff(leg, axis=0), axis=1) <= spacing + 1e-9)
    np.testing.assert_allclose(leg[-1], [t["x"][1], t["y"][1]])
    # the sensor clock (0.1 s): stamps increase; a stop's first sweep is the first tick after the drive,
    # which leaves after the previous stop's last sweep (2 ticks after its first)
    assert np.all(np.diff(np.array(a.stamps_ns)) > 0)
    np.testing.assert_allclose(t["time"][1:], t["time"][:-1] + 0.2 + np.ceil(driven / 0.1 - 1e-9) * 0.1)
    # teleport: the same start, no sweep on the way
    tp = run_exploration(tiny_world, ExploreConfig(**{**cfg, "motion": "teleport", "max_goals": 1})).table
    assert tp["x"][0] == t["x"][0] and not tp["path_sweeps"].any()
    np.testing.assert_allclose(tp["time"], 0.3 * np.arange(len(tp["stop"])))


def test_explore_config_rejects_bad_motion_and_sweep_every():
    from mapqual.core.nbv.config import ExploreConfig

    with pytest.raises(ConfigError, match="^motion 'fly'") as exc:
        ExploreConfig(motion="fly").check()
    assert exc.value.parameter == "motion"
    with pytest.raises(ConfigError, match="positive integer") as exc:
        ExploreConfig(sweep_every=0).check()
    assert exc.value.parameter == "sweep_every"
