"""plan-nbv --ground-z auto (alias --ground auto): a ground height per cell from the map's lowest
occupied voxels, for the default box's bottom, the traversable band and each candidate's lidar
height (docs/nbv.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import run_cli

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.ground_height import estimate_ground
from mapqual.core.stats.grid import StatsGrid, add_observation
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual.formats.products.stats_file import load_stats_npz, save_stats_npz
from mapqual.formats.products.study_table import read_table_csv

RES = 0.1
SLOPE = 0.2  # the ground rises 0.2 m per metre of x (11 degrees)


def ground(x):
    return SLOPE * np.asarray(x, dtype=np.float64) + 0.05


def sloped_map(hole=None, canopy=None) -> VoxelGrid:
    """x [0, 12) y [0, 8) z [-0.5, 4.5) m: per column the voxel holding ground(x) occupied, free
    above, unknown below. ``hole``: a 1 m cell (i, j) whose ground was not seen (unknown
    there); ``canopy``: a cell where only a crown 1.5..2 m above the ground was hit (its ground
    unknown)."""
    nx, ny, nz = round(12 / RES), round(8 / RES), round(5 / RES)
    z0 = round(-0.5 / RES)
    v = np.full((nx, ny, nz), np.nan, np.float32)
    xc = (np.arange(nx) + 0.5) * RES
    k = np.floor(ground(xc) / RES).astype(int) - z0
    for i in range(nx):
        v[i, :, k[i]] = 2.0
        v[i, :, k[i] + 1 :] = -2.0
    n = round(1 / RES)
    if hole is not None:
        v[hole[0] * n : (hole[0] + 1) * n, hole[1] * n : (hole[1] + 1) * n] = np.nan
    if canopy is not None:
        a, b = canopy[0] * n, canopy[1] * n
        for i in range(a, a + n):
            col = v[i, b : b + n]
            col[:, : k[i] + 1] = np.nan  # the ground under the crown was never seen
            col[:, k[i] + 15 : k[i] + 20] = 2.0
    return VoxelGrid(v, RES, np.array([KEY_OFFSET, KEY_OFFSET, KEY_OFFSET + z0]), kind="logodds")


def test_estimate_ground_follows_the_slope_and_fills_holes_and_canopies():
    g = estimate_ground(sloped_map(hole=(5, 3), canopy=(8, 6)), (0, 0, 12, 8), 1.0)
    assert g.z.shape == (12, 8) and g.origin.tolist() == [0, 0]
    centre = ground(np.arange(12) + 0.5)[:, None] * np.ones((1, 8))
    # each cell: the ground at its middle within one voxel (the top of its lowest occupied voxel)
    assert np.abs(g.z - centre).max() <= RES + 1e-9
    assert not g.measured[5, 3] and not g.measured[8, 6] and g.measured.sum() == 96 - 2
    # a point's height is its cell's
    assert g.at_xy([5.2, 3.7]) == g.z[5, 3]


def test_estimate_ground_without_an_occupied_voxel_is_refused():
    from mapqual.core.base.errors import ConfigError

    v = np.full((20, 20, 10), -2.0, np.float32)
    free = VoxelGrid(v, RES, np.full(3, KEY_OFFSET), kind="logodds")
    with pytest.raises(ConfigError, match="ground_z auto: the map has no occupied voxel under the box"):
        estimate_ground(free, (0, 0, 2, 2), 1.0)


@pytest.fixture
def files(tmp_path):
    save_grid_npz(sloped_map(canopy=(8, 6)), tmp_path / "map.npz")
    st = StatsGrid.empty(1.0, (0, 0, -1), (12, 8, 6))
    cells = np.argwhere(np.ones((4, 8, 6), bool)) + np.array([0, 0, -1])  # x < 4 m seen from (2, 4, 1)
    add_observation(st, cells, np.array([2.0, 4.0, 1.0]))
    save_stats_npz(st, tmp_path / "stats.npz")
    return tmp_path


def _plan(files, capsys, *args):
    out = files / "plan"
    argv = [
        "plan-nbv",
        "--map",
        files / "map.npz",
        "--stats",
        files / "stats.npz",
        "--pose",
        "2.5",
        "4.5",
        "0",
    ]
    code, _, err = run_cli([*argv, "-o", out, "--sensor-range", "6", *args], capsys)
    assert code == 0, err
    cols, _ = read_table_csv(out / "candidates_step0.csv")
    goals = json.loads((out / "goals.json").read_text())
    return {k: np.array(v, dtype=float) for k, v in cols.items() if k != "chosen"}, goals, err


def test_candidates_sit_at_their_ground_plus_the_mount_height(files, capsys):
    cand, goals, err = _plan(files, capsys, "--ground", "auto", "--mount-height", "0.6")
    assert "warning" not in err
    # every candidate's ground is the slope's height at its cell centre, within one voxel
    assert len(cand["x"]) > 20
    np.testing.assert_allclose(cand["ground_z"], ground(cand["x"]), atol=RES + 1e-9)
    assert cand["x"].max() > 5  # up the slope: the band follows the ground, the slope is no obstacle
    assert (cand["n_visible"] > 0).all()
    (goal,) = goals["goals"]
    assert goal["ground_z"] == pytest.approx(ground(goal["x"]), abs=RES + 1e-9)
    par = goals["provenance"]["parameters"]
    assert par["ground"]["mode"] == "auto" and par["ground"]["filled"] == 1  # the canopy cell
    assert par["bbox"][2] == pytest.approx(ground(0.5), abs=RES + 1e-9)  # the box from the lowest ground
    # one plane at the robot's ground instead: the slope 0.2 m above it is an obstacle
    flat, _, _ = _plan(files, capsys, "--ground-z", "0.5", "--mount-height", "0.6")
    assert flat["x"].max() < 4 < cand["x"].max()


def test_the_lidar_height_decides_what_a_candidate_sees(files, capsys):
    """Independent check of one candidate: the planner's visible set equals visible_cuboids with
    the plane at that candidate's estimated ground."""
    from mapqual.core.nbv.config import SensorGeometry
    from mapqual.core.nbv.visibility import blocking_mask, visible_cuboids
    from mapqual.formats.products.grid_npz import load_grid_npz

    cand, goals, _ = _plan(files, capsys, "--ground", "auto", "--mount-height", "0.6")
    grid, stats = load_grid_npz(files / "map.npz"), load_stats_npz(files / "stats.npz")
    k = int(np.argmax(cand["x"]))
    gz = float(cand["ground_z"][k])
    geom = SensorGeometry(6.0, (-22.5, 22.5), 0.6, gz)
    box = goals["provenance"]["parameters"]["bbox"]
    iz_lo = int(np.floor((box[2] - stats.z_offset) / 1.0 + 1e-9))
    iz_hi = int(np.ceil((box[5] - stats.z_offset) / 1.0 - 1e-9)) - 1
    cell_box = (0, 11, 0, 7, iz_lo, iz_hi)
    cells = np.array([[int(cand["ix"][k]), int(cand["iy"][k])]])
    _, vis = visible_cuboids(blocking_mask(grid), RES, cells, geom, 1.0, stats.z_offset, cell_box)
    assert int(vis.sum()) == int(cand["n_visible"][k]) > 0
