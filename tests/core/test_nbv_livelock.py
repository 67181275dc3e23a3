"""The point-gain statistics policies must not oscillate between two goals next to cuboids
the lidar can never observe (sky: no echo, so no ray crosses them and n_obs stays 0).

Each such cuboid weighs log(1) − log(1e−3) ≈ 6.9 in eq. 6.1–6.2 however often the robot
looks at it, and the candidates one cell apart see the same ring of sky cuboids: before the
default ``skip_missed`` the nobs robot in the world below alternated between two cells at 78 %
discovered until the goal cap (measured: 20 goals, 2 distinct goals in the last 10)."""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.nbv.exploration import ExploreConfig, run_exploration


@pytest.fixture(scope="module")
def forest():
    from mapqual.core.sim.world import generate_world

    return generate_world("trees", 12, 30.0, "uniform", 0)


def _alternations(table) -> int:
    """Goals equal to the goal two decisions before (A, B, A, B, ...)."""
    gx, gy = table["goal_x"][:-1], table["goal_y"][:-1]
    return int(np.sum((gx[2:] == gx[:-2]) & (gy[2:] == gy[:-2])))


def test_default_nbv_run_does_not_livelock_next_to_sky(forest):
    cfg = dict(policy="nobs", max_goals=12, discovered=0.95, seed=0, q_stride=100)
    assert ExploreConfig().skip_missed  # the default
    t = run_exploration(forest, ExploreConfig(**cfg)).table
    assert t["discovered"][-1] >= 0.95 and len(t["stop"]) <= 12  # stopped by the discovered rule
    assert _alternations(t) == 0
    # the excluded cuboids are the ones the lidar never observed: sky, above the ground layers
    assert t["missed_cuboids"][-1] > 0


def test_thesis_gain_livelocks_in_the_same_world(forest):
    """The thesis' literal gain (``skip_missed=False``) in the same run: stuck, oscillating."""
    cfg = dict(policy="nobs", max_goals=12, discovered=0.95, seed=0, q_stride=100, skip_missed=False)
    t = run_exploration(forest, ExploreConfig(**cfg)).table
    assert t["discovered"][-1] < 0.9 and len(t["stop"]) == 13  # the goal cap, not the ratio, ended it
    assert _alternations(t) >= 4
    assert float(np.ptp(t["discovered"][-5:])) < 1e-3  # no progress over the last goals


def test_hidden_after_scan_tells_occluded_from_sky():
    """A cuboid the goal's scans did not observe is dropped only when the line of sight to it is
    still clear in the map after them (sky); one hidden by an occluder they revealed stays."""
    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
    from mapqual.core.nbv.config import SensorGeometry
    from mapqual.core.nbv.exploration import hidden_after_scan

    geom = SensorGeometry(10.0, (-22.5, 22.5), 0.6, 0.0)  # lidar at (0.5, 0.5, 0.6) over cell (0, 0)
    values = np.full((60, 10, 20), np.nan, np.float32)  # 6 x 1 x 2 m, all unknown
    grid = lambda v: VoxelGrid(v, 0.1, np.array([KEY_OFFSET] * 3), kind="logodds")
    cells = np.array([[4, 0, 0], [1, 0, 0]])  # centres (4.5, 0.5, 0.5) and (1.5, 0.5, 0.5)
    assert not hidden_after_scan(grid(values), cells, (0, 0), geom, 1.0, 0.0).any()  # unknown: clear
    wall = values.copy()
    wall[25, :, :] = 2.0  # occupied (p 0.88 > 0.8) at x = 2.5-2.6 m: between the goal and (4, 0, 0)
    assert hidden_after_scan(grid(wall), cells, (0, 0), geom, 1.0, 0.0).tolist() == [True, False]
    inside = values.copy()
    inside[45, :, :] = 2.0  # inside the target cuboid itself: its own surface, not an occluder
    assert not hidden_after_scan(grid(inside), cells, (0, 0), geom, 1.0, 0.0).any()
