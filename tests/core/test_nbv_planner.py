"""NBV planner: visibility, candidates, surprisal gains, policies — hand-built cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from mapqual.core.base.errors import ConfigError, PlanningError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.grids import FREE, OBSTACLE, UNKNOWN, GroundGrid
from mapqual.core.nbv.planner import NBVPlanner, PlannerConfig, surprisal_gain
from mapqual.core.nbv.visibility import SensorGeometry, blocking_mask, visible_cuboids
from mapqual.core.stats.grid import StatsGrid, add_observation

LOG1000 = math.log(1.0 / 1e-3)


def _map(nx=60, ny=30, nz=32, z0=-2) -> VoxelGrid:
    """Unknown log-odds grid over x [0, nx/10), y [0, ny/10), z [z0/10, ...)."""
    return VoxelGrid(
        np.full((nx, ny, nz), np.nan, np.float32),
        0.1,
        np.array([KEY_OFFSET, KEY_OFFSET, KEY_OFFSET + z0]),
        kind="logodds",
    )


def _visible(grid, cand, target, geom, box=(0, 5, 0, 2, 0, 2)):
    stencil, vis = visible_cuboids(blocking_mask(grid), 0.1, np.array([cand]), geom, 1.0, 0.0, box)
    off = np.array(target) - np.r_[cand, 0]
    off[2] = target[2]
    hit = np.where(np.all(stencil == off, axis=1))[0]
    return bool(vis[0, hit[0]]) if len(hit) else None  # None: not even in the range/FoV stencil


def test_visibility_wall_range_and_vertical_fov():
    geom = SensorGeometry(sensor_range=4.2, vfov=(-22.5, 22.5), mount_height=0.6)
    g = _map()
    # sensor at (0.5, 1.5, 0.6); cuboid (4, 1, 0) has its centre (4.5, 1.5, 0.5) 4.0 m away
    assert _visible(g, (0, 1), (4, 1, 0), geom) is True
    # a wall of occupied voxels (p = 0.88) across x in [2.0, 2.1) hides it
    g.values[20, :, :] = 2.0
    assert _visible(g, (0, 1), (4, 1, 0), geom) is False
    # p = 0.75 does not block the line of sight (the threshold is p > 0.8)
    g.values[20, :, :] = 1.1
    assert _visible(g, (0, 1), (4, 1, 0), geom) is True
    # occupied voxels inside the target cuboid itself do not hide it
    g.values[20, :, :] = np.nan
    g.values[40:43, :, :] = 2.0
    assert _visible(g, (0, 1), (4, 1, 0), geom) is True
    # out of range: cuboid (5, 1, 0) is 5.0 m away
    assert _visible(g, (0, 1), (5, 1, 0), geom) is None
    # outside the vertical field of view: (1, 1, 2) centre (1.5, 1.5, 2.5) is 62 deg up
    assert _visible(g, (0, 1), (1, 1, 2), geom) is None
    wide = SensorGeometry(sensor_range=4.2, vfov=(-22.5, 70.0), mount_height=0.6)
    assert _visible(g, (0, 1), (1, 1, 2), wide) is True


def test_visibility_rejects_misaligned_cuboids():
    g = _map()
    with pytest.raises(ConfigError, match="multiples of the map resolution"):
        visible_cuboids(
            blocking_mask(g), 0.1, np.array([[0, 1]]), SensorGeometry(), 1.05, 0.0, (0, 5, 0, 2, 0, 2)
        )


@pytest.mark.parametrize(
    "stat,s0,s_hat,observed,expected",
    [
        ("n_obs", 3, 4, True, math.log(4 / 3)),
        ("n_obs", 0, 1, False, LOG1000),
        ("n_omega", 2, 2, True, 0.0),
        ("n_omega", 2, 5, True, math.log(5 / 2)),
        ("n_omega", 0, 1, False, LOG1000),
        ("sigma_theta", 0.0, 0.2, True, math.log(0.2 / 1e-3)),  # a zero value is floored at 1e-3
        ("sigma_theta", 0.3, 0.25, True, 0.0),
        ("sigma_theta", 0.0, 0.0, False, 0.0),  # first observation: sigma stays 0, no gain
        ("r_min", 5.0, 2.0, True, abs(math.log(2.0) - math.log(5.0))),
        ("r_min", 5.0, 6.0, True, 0.0),
        ("r_min", np.inf, 4.0, False, math.log(10.0 / 4.0)),  # unobserved: s0 = the sensor range (10 m)
    ],
)
def test_surprisal_gain_hand_computed(stat, s0, s_hat, observed, expected):
    g = surprisal_gain(stat, np.array([s0]), np.array([s_hat]), np.array([observed]), 10.0)
    assert g[0] == pytest.approx(expected, rel=1e-12, abs=1e-15)


def _ground_from(rows: list[str]) -> GroundGrid:
    code = {".": FREE, "#": OBSTACLE, "U": UNKNOWN}
    s = np.array([[code[c] for c in r] for r in rows], np.uint8)
    return GroundGrid(1.0, np.zeros(2, np.int64), s, (s != UNKNOWN).astype(np.float32))


def _hops(state, start):
    nx, ny = state.shape
    free = state == FREE
    r, c = [], []
    for i in range(nx):
        for j in range(ny):
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if (di or dj) and 0 <= a < nx and 0 <= b < ny and free[i, j] and free[a, b]:
                        r.append(i * ny + j)
                        c.append(a * ny + b)
    m = csr_matrix((np.ones(len(r)), (r, c)), shape=(nx * ny,) * 2)
    return shortest_path(m, unweighted=True, indices=start[0] * ny + start[1]).reshape(nx, ny)


def _empty_inputs(shape):
    grid = _map(2, 2, 2)
    stats = StatsGrid.empty(1.0, (0, 0, 0), (shape[0], shape[1], 3))
    return grid, stats


def test_closest_frontier_is_nearest_by_path_not_euclid():
    rows = [
        "............UU",
        "............UU",
        "............UU",
        "##########..UU",
        "..#UUUUUU#..UU",
        "..#UUUUUU#..UU",
        "............UU",
        "............UU",
    ]
    ground = _ground_from(rows)
    robot = (1, 5)
    hops = _hops(ground.state, robot)
    from mapqual.core.nbv.grids import frontier_cells

    fr = np.argwhere(frontier_cells(ground.state))
    eu = np.hypot(fr[:, 0] - robot[0], fr[:, 1] - robot[1])
    by_euclid = tuple(fr[np.argmin(eu)])
    by_path = fr[hops[fr[:, 0], fr[:, 1]] == hops[fr[:, 0], fr[:, 1]].min()]
    assert by_euclid[0] == 6  # the pocket behind the wall is the Euclidean nearest ...
    assert all(tuple(c) != by_euclid for c in by_path)  # ... but not the nearest by path
    grid, stats = _empty_inputs(ground.shape)
    cfg = PlannerConfig(policy="closest-frontier", bbox=(-1, -1, 0, 9, 15, 3), search_range=3.0)
    plan = NBVPlanner(cfg).plan(grid, stats, (robot[0] + 0.5, robot[1] + 0.5, 0.0), ground=ground)
    st = plan.steps[0]
    assert st.goal_cell in {tuple(c) for c in by_path}
    assert st.path_cost == hops[st.goal_cell]
    assert st.reason == "closest by path cost"


def test_candidates_filtering_hand_computed():
    rows = [
        "...............",
        "...............",
        "....#..........",
        "...............",
        ".......U.......",
        "...............",
        "..........###..",
        "..........#.#..",
        "..........###..",
        "...............",
        "...............",
    ]
    ground = _ground_from(rows)
    robot = (5, 4)  # all its neighbours are free: only the "not the robot's cell" rule excludes it
    grid, stats = _empty_inputs(ground.shape)
    cfg = PlannerConfig(policy="random-free", bbox=(0, 0, 0, 11, 15, 3), search_range=5.0, margin=1.0)
    st = (
        NBVPlanner(cfg)
        .plan(grid, stats, (robot[0] + 0.5, robot[1] + 0.5, 0.0), rng=np.random.default_rng(3), ground=ground)
        .steps[0]
    )
    got = set(zip(st.candidates["ix"].tolist(), st.candidates["iy"].tolist()))
    hops = _hops(ground.state, robot)
    s = ground.state
    exp = set()
    for i in range(s.shape[0]):
        for j in range(s.shape[1]):
            c = (i + 0.5, j + 0.5)
            if (i, j) == robot or not np.isfinite(hops[i, j]):
                continue
            if math.hypot(c[0] - robot[0] - 0.5, c[1] - robot[1] - 0.5) > 5.0:
                continue
            if not (1.0 <= c[0] <= 10.0 and 1.0 <= c[1] <= 14.0):
                continue
            if i == 0 or j == 0 or i == s.shape[0] - 1 or j == s.shape[1] - 1:
                continue
            if np.all(s[i - 1 : i + 2, j - 1 : j + 2] == FREE):
                exp.add((i, j))
    assert got == exp and len(exp) > 20
    assert (7, 11) not in got  # free, but enclosed: unreachable
    np.testing.assert_allclose(st.candidates["cost"], st.candidates["path_cost"] / 5.0)
    assert st.random_choice and st.goal_cell in got
    # the same seed gives the same random choice
    again = (
        NBVPlanner(cfg)
        .plan(grid, stats, (robot[0] + 0.5, robot[1] + 0.5, 0.0), rng=np.random.default_rng(3), ground=ground)
        .steps[0]
    )
    assert again.goal_cell == st.goal_cell


def _open_scene():
    """A 12 x 8 m open field: every ground cell free, the map otherwise unknown."""
    ground = _ground_from(["." * 8] * 12)
    grid = _map(120, 80, 40)
    stats = StatsGrid.empty(1.0, (0, 0, 0), (12, 8, 3))
    cfg = PlannerConfig(
        policy="nobs",
        bbox=(0, 0, 0, 12, 8, 3),
        search_range=4.0,
        alpha=0.3,
        sensor=SensorGeometry(sensor_range=4.0, vfov=(-30.0, 30.0), mount_height=0.6),
    )
    return ground, grid, stats, cfg


def test_uniform_gains_give_a_seeded_random_choice():
    ground, grid, stats, cfg = _open_scene()
    cfg.bbox = (-20, -20, 0, 32, 28, 3)  # every candidate sees the same number of unobserved cuboids
    stats = StatsGrid.empty(1.0, (-20, -20, 0), (52, 48, 3))
    st = (
        NBVPlanner(cfg)
        .plan(grid, stats, (6.5, 4.5, 0.0), ground=ground, rng=np.random.default_rng(7))
        .steps[0]
    )
    np.testing.assert_allclose(st.candidates["gain"], LOG1000)  # all unobserved: log(1 / 1e-3) each
    assert st.random_choice and st.reason.startswith("gains within 5 %")


def test_nobs_gain_is_the_mean_surprisal_over_visible_cuboids():
    ground, grid, stats, cfg = _open_scene()
    n0 = np.zeros(stats.shape, int)
    rng = np.random.default_rng(0)
    for _ in range(40):  # random prior observations of random cells
        c = rng.integers(0, stats.shape, size=(5, 3))
        c = np.unique(c, axis=0)
        add_observation(stats, c, np.array([6.0, 4.0, 0.6]))
        n0[tuple(c.T)] += 1
    plan = NBVPlanner(cfg).plan(
        grid, stats, (6.5, 4.5, 0.0), ground=ground, steps=2, rng=np.random.default_rng(1)
    )
    geom = cfg.sensor
    for k, st in enumerate(plan.steps):
        n_now = n0.copy()
        if k == 1:  # the predicted state: the first goal's visible cuboids got one more observation
            g1 = np.array(plan.steps[0].goal_cell)
            sten, vis = visible_cuboids(
                blocking_mask(grid), 0.1, g1[None], geom, 1.0, 0.0, (0, 11, 0, 7, 0, 2)
            )
            for o in sten[vis[0]]:
                n_now[g1[0] + o[0], g1[1] + o[1], o[2]] += 1
        cells = np.column_stack([st.candidates["ix"], st.candidates["iy"]])
        sten, vis = visible_cuboids(blocking_mask(grid), 0.1, cells, geom, 1.0, 0.0, (0, 11, 0, 7, 0, 2))
        for i, c in enumerate(cells):
            t = [(c[0] + o[0], c[1] + o[1], o[2]) for o in sten[vis[i]]]
            g = [math.log((n_now[x] + 1) / n_now[x]) if n_now[x] else LOG1000 for x in t]
            assert st.candidates["gain"][i] == pytest.approx(np.mean(g), rel=1e-12)
            assert st.candidates["n_visible"][i] == len(t)
        u = st.candidates["gain"] - cfg.alpha * st.candidates["cost"]
        np.testing.assert_allclose(st.candidates["utility"], u)
        if not st.random_choice:
            assert st.utility == pytest.approx(u.max())
    assert plan.steps[1].start[:2] == plan.steps[0].goal[:2]


def test_rmin_gain_uses_distances():
    ground, grid, stats, cfg = _open_scene()
    cfg.policy = "rmin"
    o_prev = np.array([2.0, 2.0, 0.6])
    add_observation(stats, np.argwhere(np.ones(stats.shape, bool)), o_prev)
    st = NBVPlanner(cfg).plan(grid, stats, (6.5, 4.5, 0.0), ground=ground).steps[0]
    cells = np.column_stack([st.candidates["ix"], st.candidates["iy"]])
    sten, vis = visible_cuboids(blocking_mask(grid), 0.1, cells, cfg.sensor, 1.0, 0.0, (0, 11, 0, 7, 0, 2))
    for i, c in enumerate(cells):
        o = np.array([c[0] + 0.5, c[1] + 0.5, 0.6])
        g = []
        for d in sten[vis[i]]:
            centre = np.array([c[0] + d[0] + 0.5, c[1] + d[1] + 0.5, d[2] + 0.5])
            r0, r1 = np.linalg.norm(centre - o_prev), np.linalg.norm(centre - o)
            g.append(abs(math.log(r1) - math.log(r0)) if r1 < r0 else 0.0)
        assert st.candidates["gain"][i] == pytest.approx(np.mean(g), rel=1e-9)


def test_planner_errors():
    ground, grid, stats, cfg = _open_scene()
    with pytest.raises(ConfigError, match=r"^policy 'bogus'; expected one of nobs") as exc:  # CLI: --policy
        NBVPlanner(PlannerConfig(policy="bogus"))
    assert exc.value.parameter == "policy"
    with pytest.raises(ConfigError, match="needs --model"):
        NBVPlanner(PlannerConfig(policy="quality"))
    blocked = _ground_from(["#" * 8] * 12)
    with pytest.raises(PlanningError, match="no NBV candidate"):
        NBVPlanner(cfg).plan(grid, stats, (6.5, 4.5, 0.0), ground=blocked)


class _Bundle:
    """The part of a `PredictorBundle` the planner uses."""

    def __init__(self, models):
        self.models = models

    def predictor(self, group, set_name):
        return self.models[set_name]


def test_quality_gain_is_the_mean_predicted_improvement(rng):
    from mapqual.core.stats.grid import predicted_statistics, swept_sector_mask
    from mapqual.core.stats.predictor import QualityPredictor

    ground, grid, stats, cfg = _open_scene()
    X = np.column_stack(
        [
            rng.integers(1, 30, 400),
            rng.uniform(0.5, 10, 400),
            rng.integers(1, 32, 400),
            rng.uniform(0, 0.8, 400),
        ]
    )
    models = {
        s: QualityPredictor(n_estimators=4, random_state=1).fit(
            X, w * X[:, 1] - X[:, 0] + rng.normal(0, 0.1, 400)
        )
        for s, w in (("occ", 0.3), ("empty", 1.0))
    }
    for _ in range(30):
        add_observation(
            stats, np.unique(rng.integers(0, stats.shape, size=(6, 3)), axis=0), np.array([3.0, 3.0, 0.6])
        )
    grid.values[50:52, 30:32, 5] = (
        0.5  # p = 0.62: occupied (cuboid (5, 3, 0) uses the occ model) but not blocking
    )
    cfg.policy = "quality"
    robot = (6.5, 4.5)
    st = NBVPlanner(cfg, _Bundle(models)).plan(grid, stats, (*robot, 0.0), ground=ground).steps[0]
    cells = np.column_stack([st.candidates["ix"], st.candidates["iy"]])
    sten, vis = visible_cuboids(blocking_mask(grid), 0.1, cells, cfg.sensor, 1.0, 0.0, (0, 11, 0, 7, 0, 2))
    checked_occ = False
    for i in range(0, len(cells), 15):
        c = cells[i]
        t = np.array([(c[0] + o[0], c[1] + o[1], o[2]) for o in sten[vis[i]]])
        origin = np.array([c[0] + 0.5, c[1] + 0.5, 0.6])
        pred = predicted_statistics(
            stats, t, origin, swept_sector_mask(stats.centre(t), robot, origin[:2], 32)
        )
        is_occ = np.all(t == (5, 3, 0), axis=1)
        checked_occ |= bool(is_occ.any())
        x1 = np.column_stack([pred["n_obs"], pred["r_min"], pred["n_omega"], pred["sigma_theta"]])
        idx = tuple(t.T)
        n0 = stats.n_obs[idx]
        x0 = np.column_stack([n0, stats.r_min[idx], stats.n_omega[idx], stats.sigma_theta[idx]])
        gains = np.empty(len(t))
        for name, sel in (("occ", is_occ), ("empty", ~is_occ)):
            if not sel.any():
                continue
            m = models[name]
            q0 = np.ones(sel.sum())  # unobserved: the worst normalised quality
            obs = n0[sel] > 0
            if obs.any():
                q0[obs] = m.predict_normalized(x0[sel][obs])
            gains[sel] = q0 - m.predict_normalized(x1[sel])
        assert st.candidates["gain"][i] == pytest.approx(np.mean(gains), rel=1e-9, abs=1e-12)
    assert checked_occ


def test_excluded_cuboids_leave_the_visible_sets():
    ground, grid, stats, cfg = _open_scene()
    add_observation(stats, np.argwhere(np.ones(stats.shape, bool))[::3], np.array([6.0, 4.0, 0.6]))
    excl = np.argwhere(np.ones(stats.shape, bool))
    excl = excl[excl[:, 2] == 0]  # every ground-layer cuboid
    st = NBVPlanner(cfg).plan(grid, stats, (6.5, 4.5, 0.0), ground=ground, exclude=excl).steps[0]
    cells = np.column_stack([st.candidates["ix"], st.candidates["iy"]])
    sten, vis = visible_cuboids(blocking_mask(grid), 0.1, cells, cfg.sensor, 1.0, 0.0, (0, 11, 0, 7, 0, 2))
    n0 = stats.n_obs
    for i, c in enumerate(cells):
        t = [(c[0] + o[0], c[1] + o[1], o[2]) for o in sten[vis[i]] if o[2] != 0]
        assert st.candidates["n_visible"][i] == len(t)
        g = [math.log((n0[x] + 1) / n0[x]) if n0[x] else LOG1000 for x in t]
        assert st.candidates["gain"][i] == pytest.approx(np.mean(g), rel=1e-12)
    assert len(st.visible_cells) == st.n_visible and np.all(st.visible_cells[:, 2] != 0)
