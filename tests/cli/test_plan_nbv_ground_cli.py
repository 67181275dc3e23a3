"""plan-nbv on a sensor-origin frame (ground at z = -1.73 m, as KITTI's): the default box starts at
--ground-z, a step whose candidates see nothing is warned about, --stats is optional for the
policies without statistics, and no message names an option plan-nbv does not have."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.config import PlannerConfig, SensorGeometry
from mapqual.core.nbv.planner import NBVPlanner
from mapqual.core.stats.grid import StatsGrid, add_observation
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual.formats.products.stats_file import save_stats_npz

GROUND = -1.73


def kitti_like_map(res: float = 0.1, unknown_from_x: float | None = None) -> VoxelGrid:
    """x [0, 12) y [0, 8) z [-1.8, -0.2) m: the voxel layer holding z = -1.73 occupied, free above
    (the top of the map is below z = 0); optionally unknown from ``unknown_from_x`` on."""
    nx, ny = round(12 / res), round(8 / res)
    z0, z1 = round(-1.8 / res), round(-0.2 / res)
    v = np.full((nx, ny, z1 - z0), -2.0, np.float32)
    v[:, :, int(np.floor(GROUND / res)) - z0] = 2.0
    if unknown_from_x is not None:
        v[round(unknown_from_x / res) :] = np.nan
    return VoxelGrid(v, res, np.array([KEY_OFFSET, KEY_OFFSET, KEY_OFFSET + z0]), kind="logodds")


def observed_stats() -> StatsGrid:
    """Cuboids x [0, 12) y [0, 8) z [-2, 0) m, the x < 6 half seen once from (3, 4, 0)."""
    st = StatsGrid.empty(1.0, (0, 0, -2), (12, 8, 2))
    cells = np.argwhere(np.ones((6, 8, 2), bool)) + np.array([0, 0, -2])
    add_observation(st, cells, np.array([3.0, 4.0, 0.0]))
    return st


@pytest.fixture
def files(tmp_path):
    save_grid_npz(kitti_like_map(), tmp_path / "map.npz")
    save_stats_npz(observed_stats(), tmp_path / "stats.npz")
    return tmp_path


def test_default_box_starts_at_ground_z():
    grid, stats = kitti_like_map(), observed_stats()
    sensor = SensorGeometry(sensor_range=6.0, mount_height=1.73, ground_z=GROUND)
    planner = NBVPlanner(PlannerConfig(policy="nobs", search_range=4.0, sensor=sensor))
    plan = planner.plan(grid, stats, (3.5, 4.5, 0.0))
    np.testing.assert_allclose(plan.parameters["bbox"], [0, 0, GROUND, 12, 8, -0.2], atol=1e-9)
    st = plan.steps[0]
    assert st.candidates["n_visible"].min() > 0  # the layers z [-2, -1) and [-1, 0) are in view
    # the unobserved x >= 6 half is worth more than the observed one: the goal looks at it
    assert st.goal[0] > 3.5 and not st.random_choice
    # four numbers: z from the ground to the map's top as well
    planner.config.bbox = (0, 0, 12, 8)
    box = planner.plan(grid, stats, (3.5, 4.5, 0.0)).parameters["bbox"]
    np.testing.assert_allclose(box, [0, 0, GROUND, 12, 8, -0.2], atol=1e-9)


def _plan(files, capsys, *args, stats=True):
    out = files / "plan"
    argv = ["plan-nbv", "--map", files / "map.npz", "--pose", "3.5", "4.5", "0", "-o", out]
    if stats:
        argv += ["--stats", files / "stats.npz"]
    code, _, err = run_cli([*argv, *args], capsys)
    return code, err, out


def test_plan_nbv_on_a_kitti_like_frame(files, capsys):
    code, err, out = _plan(files, capsys, "--ground-z", GROUND, "--mount-height", 1.73, "--sensor-range", 6)
    assert code == 0, err
    assert "warning" not in err
    (goal,) = json.loads((out / "goals.json").read_text())["goals"]
    assert goal["n_visible"] > 0 and not goal["random_choice"] and goal["x"] > 3.5


def test_plan_nbv_default_ground_above_the_map_is_one_line(files, capsys):
    code, err, out = _plan(files, capsys)  # --ground-z 0: above this map's top at -0.2 m
    line = error_line(err)
    assert "--ground-z 0 m is at or above the map's top (z -1.8..-0.2 m)" in line
    assert code == 1 and not out.exists()


def test_plan_nbv_warns_when_no_candidate_sees_a_cuboid(files, capsys):
    # a lidar looking up only (vfov 80..90 degrees) sees no cuboid of the box
    code, err, out = _plan(files, capsys, "--ground-z", GROUND, "--mount-height", 1.73, "--vfov", 80, 90)
    assert code == 0, err
    warnings = [ln for ln in err.splitlines() if ln.startswith("mapqual: warning:")]
    assert len(warnings) == 1
    assert "plan-nbv step 0: none of the" in warnings[0] and "candidates sees a cuboid" in warnings[0]
    assert "box z -1.73..-0.2 m, lidar at z 0 m = --ground-z -1.73 + --mount-height 1.73" in warnings[0]
    assert json.loads((out / "goals.json").read_text())["goals"][0]["random_choice"]


def test_plan_nbv_frontier_policies_need_no_stats(tmp_path, capsys):
    save_grid_npz(kitti_like_map(unknown_from_x=8.0), tmp_path / "map.npz")
    code, err, out = _plan(
        tmp_path, capsys, "--policy", "closest-frontier", "--ground-z", GROUND, stats=False
    )
    assert code == 0, err
    (goal,) = json.loads((out / "goals.json").read_text())["goals"]
    # the frontier: the last free 1 m cell before the unknown x >= 8 m, 1 m inside the box
    assert goal["x"] == pytest.approx(7.5) and goal["reason"] == "closest by path cost"
    code, err, out = _plan(tmp_path, capsys, "--policy", "nobs", "--ground-z", GROUND, stats=False)
    line = error_line(err)
    assert code == 1 and "--policy nobs needs --stats" in line and "random-frontier" in line


def test_plan_nbv_stats_cell_not_a_multiple_of_the_map_res_names_stats(tmp_path, capsys):
    save_grid_npz(kitti_like_map(res=0.3), tmp_path / "map.npz")
    save_stats_npz(observed_stats(), tmp_path / "stats.npz")
    code, err, _ = _plan(tmp_path, capsys, "--ground-z", GROUND)
    line = error_line(err)
    assert code == 1 and "error: --cuboid" not in line  # plan-nbv has no --cuboid: the grid's message
    assert line.endswith("rebuild the statistics with mapqual stats --cuboid")
    assert f"--stats {tmp_path / 'stats.npz'}: its cuboid edge 1 m is not an integer multiple" in line
    assert "resolution 0.3 m of --map" in line


def test_a_model_with_several_groups_names_model_group():
    """plan-nbv's option is --model-group (the model file's own message names predict-quality's --group)."""
    import mapqual
    from mapqual.core.base.errors import ConfigError

    class TwoGroups:  # the part of a loaded model file plan_nbv looks at
        groups = {"forest": {}, "urban": {}}

    with pytest.raises(
        ConfigError, match=r"the model has groups \['forest', 'urban'\]; choose one with --model-group$"
    ):
        mapqual.plan_nbv(
            kitti_like_map(),
            observed_stats(),
            (3.5, 4.5, 0.0),
            policy="quality",
            model=TwoGroups(),
            ground_z=GROUND,
        )
