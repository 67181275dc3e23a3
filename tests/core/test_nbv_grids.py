"""Ground grids, BFS costmap and frontiers of the NBV planner on hand-built grids."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from mapqual.core.base.errors import ConfigError, PlanningError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.grids import (
    COST_LETHAL,
    COST_UNKNOWN,
    FREE,
    OBSTACLE,
    UNKNOWN,
    GroundGrid,
    all_neighbours_free,
    costmap_bfs,
    discovered_ratio,
    frontier_cells,
    ground_grid,
    ground_masks,
)

F, X, U = FREE, OBSTACLE, UNKNOWN


def _ground(state) -> GroundGrid:
    s = np.asarray(state, dtype=np.uint8)
    return GroundGrid(1.0, np.zeros(2, np.int64), s, (s != U).astype(np.float32))


def _scipy_hops(state, start):
    """Unweighted 8-connected shortest paths over free cells (independent reference)."""
    nx, ny = state.shape
    free = state == F
    free[start] = True
    rows, cols = [], []
    for i in range(nx):
        for j in range(ny):
            if not free[i, j]:
                continue
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if (di or dj) and 0 <= a < nx and 0 <= b < ny and free[a, b]:
                        rows.append(i * ny + j)
                        cols.append(a * ny + b)
    g = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nx * ny, nx * ny))
    return shortest_path(g, unweighted=True, indices=start[0] * ny + start[1]).reshape(nx, ny)


def test_bfs_costs_match_scipy_and_codes(rng):
    state = np.full((12, 9), F, np.uint8)
    state[rng.random(state.shape) < 0.25] = X
    state[rng.random(state.shape) < 0.1] = U
    start = (3, 4)
    state[start] = F
    cm = costmap_bfs(_ground(state), start, step_cost=2.5)
    ref = _scipy_hops(state, start)
    reach = np.isfinite(ref)
    np.testing.assert_allclose(cm.cost[reach], 2.5 * ref[reach])
    assert (state == X).any() and np.all(cm.cost[state == X] == COST_LETHAL)
    assert (state == U).any() and np.all(cm.cost[state == U] == COST_UNKNOWN)
    unreached_free = (state == F) & ~reach
    assert np.all(np.isnan(cm.cost[unreached_free]))
    assert cm.cost[start] == 0.0


def test_bfs_detour_around_wall_hand_computed():
    #   y ->
    # x 0: F F F F F
    #   1: F X X X F
    #   2: F F R F F      R = robot at (2, 2)
    state = np.array([[F] * 5, [F, X, X, X, F], [F] * 5], np.uint8)
    cm = costmap_bfs(_ground(state), (2, 2))
    # (0, 2) is 2 rows away but the wall forces (2,2)->(2,3)->(1,4)->(0,3)->(0,2): 4 moves
    assert cm.cost[0, 2] == 4.0
    assert cm.cost[0, 0] == 3.0 and cm.cost[0, 4] == 3.0
    p = cm.path((0, 2))
    assert tuple(p[0]) == (2, 2) and tuple(p[-1]) == (0, 2) and len(p) == 5
    # the path avoids the wall and each move goes to one of the 8 neighbours
    assert all(state[tuple(c)] == F for c in p)
    assert np.all(np.abs(np.diff(p, axis=0)).max(axis=1) == 1)
    assert cm.path_length((0, 2), 1.0) == pytest.approx(2 * np.sqrt(2) + 2.0)


def test_bfs_start_outside_grid_is_a_planning_error():
    with pytest.raises(PlanningError, match="outside the ground grid"):
        costmap_bfs(_ground(np.zeros((3, 3), np.uint8)), (5, 1))
    with pytest.raises(ConfigError, match="--step-cost"):
        costmap_bfs(_ground(np.zeros((3, 3), np.uint8)), (1, 1), step_cost=0.0)


def test_frontier_cells_known_grid():
    state = np.array(
        [
            [F, F, F, U],
            [F, X, F, U],
            [F, F, F, F],
            [U, F, X, F],
        ],
        np.uint8,
    )
    expected = np.array(
        [
            [0, 0, 1, 0],
            [0, 0, 1, 0],
            [1, 1, 1, 1],
            [0, 1, 0, 0],
        ],
        bool,
    )
    np.testing.assert_array_equal(frontier_cells(state), expected)


def test_all_neighbours_free():
    state = np.full((5, 6), F, np.uint8)
    state[1, 4] = X
    state[3, 1] = U
    got = all_neighbours_free(state)
    exp = np.zeros_like(got)
    for i in range(1, 4):
        for j in range(1, 5):
            exp[i, j] = np.all(state[i - 1 : i + 2, j - 1 : j + 2] == F)
    np.testing.assert_array_equal(got, exp)
    assert not got[0].any() and not got[:, 0].any()


def _voxel_map(res=0.1, size=(40, 30, 20), z0=-2):
    """A log-odds grid over x in [0, 4), y in [0, 3), z in [-0.2, 1.8): all unknown."""
    v = np.full(size, np.nan, np.float32)
    return VoxelGrid(v, res, np.array([KEY_OFFSET, KEY_OFFSET, KEY_OFFSET + z0]), kind="logodds")


def test_ground_grid_states_from_voxels():
    g = _voxel_map()
    v = g.values
    v[:20, :, :] = -0.4  # x < 2 m observed free over the whole height
    v[:20, :, 2] = 0.85  # the ground layer z in [0, 0.1) occupied: not an obstacle
    v[5, 25, 7] = 0.85  # one occupied voxel at x 0.55, y 2.55, z 0.55 (in the band)
    v[30:, 5:10, 12] = 0.85  # occupied at z 1.05: above the 1 m band, but its column is unknown below
    gg = ground_grid(g, (0, 0, 4, 3), cell=1.0, robot_radius=0.5)
    assert gg.shape == (4, 3)
    # the obstacle at (0.55, 2.55) inflated by 0.5 m covers the centre (0.5, 2.5) of cell (0, 2)
    # and not the centre (1.5, 2.5) of cell (1, 2) (1 m away)
    exp = np.array([[F, F, X], [F, F, F], [U, U, U], [U, U, U]], np.uint8)
    np.testing.assert_array_equal(gg.state, exp)
    np.testing.assert_allclose(gg.known_fraction[:2], 1.0)
    np.testing.assert_allclose(gg.known_fraction[2:], 0.0)
    m = ground_masks(g, (0, 0, 4, 3))
    assert m.obstacle.sum() == 1 and m.obstacle[5, 25]
    assert discovered_ratio(m, (0, 0, 4, 3)) == pytest.approx(0.5)
    assert discovered_ratio(m, (0, 0, 2, 3)) == pytest.approx(1.0)


def test_ground_grid_known_fraction_threshold():
    g = _voxel_map()
    g.values[:4, :10, 5] = -0.4  # 40 of the 100 pixels of cell (0, 0) known
    gg = ground_grid(g, (0, 0, 4, 3))
    assert gg.known_fraction[0, 0] == pytest.approx(0.4)
    assert gg.state[0, 0] == U
    g.values[:6, :10, 5] = -0.4
    assert ground_grid(g, (0, 0, 4, 3)).state[0, 0] == F


def test_ground_grid_rejects_bad_parameters():
    g = _voxel_map()
    with pytest.raises(ConfigError, match="multiple of the map resolution"):
        ground_grid(g, (0, 0, 4, 3), cell=0.25)
    with pytest.raises(ConfigError, match="--bbox"):
        ground_grid(g, (0, 0, -1, 3))
    with pytest.raises(ConfigError, match="--height-band"):
        ground_grid(g, (0, 0, 4, 3), height_band=(1.0, 0.2))


def test_frontier_ignores_small_unknown_pockets():
    state = np.full((6, 9), F, np.uint8)
    state[2, 2] = U  # a one-cell pocket (the inside of a solid asset)
    state[1:3, 5:8] = U  # a 6-cell unknown region
    all_fr = frontier_cells(state)
    big_only = frontier_cells(state, min_unknown_cells=3)
    assert all_fr[1, 1] and all_fr[3, 3]  # around the pocket
    assert not big_only[1:4, 1:4].any()
    np.testing.assert_array_equal(big_only[:, 4:], all_fr[:, 4:])
    assert big_only[0, 5] and big_only[3, 8]
