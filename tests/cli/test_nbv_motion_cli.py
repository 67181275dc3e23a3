"""`explore --motion drive`, `--gain path` on explore / plan-nbv / compare-policies, end to end on
a tiny world: the sweeps along the path reach every output, the options pass through, bad values
are one error line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import error_line as _error_line
from cli_helpers import run_quiet as _run


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    return save_world(
        generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("motw") / "rects"
    )


def test_explore_drive_with_path_gain_records_every_sweep(world_dir, tmp_path, capsys):
    from rosbags.highlevel import AnyReader

    from mapqual.formats.products.stats_file import load_stats_npz, read_table
    from mapqual.formats.products.trajectory import read_tum

    out = tmp_path / "run"
    args = ["explore", "--world", world_dir, "--policy", "nobs", "--max-goals", "1", "--discovered", "0.99"]
    args += ["--seed", "1", "--motion", "drive", "--gain", "path", "--sweep-every", "5", "--bag", "-o", out]
    code, err = _run(args, capsys)
    assert code == 0, err
    t, _ = read_table(out / "steps.csv")
    n_path = int(t["path_sweeps"][1])
    assert t["path_sweeps"][0] == 0 and n_path > 1 and t["travelled"][1] > 0
    # sweeps 0.5 m apart (5 periods of the OS1's 10 Hz at 1 m/s), none at the goal itself
    assert n_path == int(np.ceil(t["travelled"][1] / 0.5 - 1e-9)) - 1
    total = 3 + n_path + 3  # the stops' 3 sweeps each and the drive's
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sweeps"] == total == t["sweeps"][-1]
    assert summary["provenance"]["parameters"]["explore"]["motion"] == "drive"
    assert summary["provenance"]["parameters"]["planner"]["gain"] == "path"
    assert summary["provenance"]["parameters"]["planner"]["sweep_period"] == pytest.approx(0.5)
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == total and np.all(np.diff(traj.stamps_ns) > 0)
    np.testing.assert_allclose(traj.positions[-1, :2], [t["x"][1], t["y"][1]], atol=1e-6)
    assert load_stats_npz(out / "stats.npz").scans == total
    with AnyReader([out / "run.mcap"]) as reader:
        clouds = [c for c in reader.connections if c.topic == "/ouster/points"]
        assert sum(c.msgcount for c in clouds) == total
    assert "motion: drive" in (out / "config.yaml").read_text()


def test_plan_nbv_path_gain_and_bad_values(world_dir, tmp_path, capsys):
    run = tmp_path / "run"
    code, err = _run(
        ["explore", "--world", world_dir, "--policy", "nobs", "--max-goals", "1", "--seed", "2", "-o", run],
        capsys,
    )
    assert code == 0, err
    base = ["plan-nbv", "--map", run / "map.npz", "--stats", run / "stats.npz", "--pose", "0", "0", "0"]
    base += ["--bbox", "-8", "-8", "0", "8", "8", "3"]
    goals = {}
    for gain in ("point", "path"):
        code, err = _run([*base, "--gain", gain, "--speed", "0.5", "-o", tmp_path / gain], capsys)
        assert code == 0, err
        goals[gain] = json.loads((tmp_path / gain / "goals.json").read_text())
        assert goals[gain]["provenance"]["parameters"]["planner"]["gain"] == gain
    assert goals["path"]["provenance"]["parameters"]["planner"]["speed"] == 0.5
    code, err = _run([*base, "--gain", "line", "-o", tmp_path / "x"], capsys)
    assert code == 2 and "'line' is not one of 'point', 'path'" in err
    code, err = _run([*base, "--gain", "path", "--speed", "0", "-o", tmp_path / "x"], capsys)
    assert code == 1 and "--speed must be a positive speed in m/s; got 0.0" in _error_line(err)
    code, err = _run([*base, "--gain", "path", "--sweep-period", "-1", "-o", tmp_path / "x"], capsys)
    assert code == 1 and "--sweep-period must be a positive time" in _error_line(err)
    assert not (tmp_path / "x").exists()
    code, err = _run(["explore", "--world", world_dir, "--sweep-every", "0", "-o", tmp_path / "x"], capsys)
    assert code == 1 and "--sweep-every must be a positive integer; got 0" in _error_line(err)


def test_compare_policies_passes_motion_and_gain_to_its_runs(world_dir, tmp_path, capsys):
    from mapqual.formats.products.stats_file import read_table

    out = tmp_path / "study"
    args = ["compare-policies", "--world", world_dir, "--policies", "nobs", "--noise-levels", "0"]
    args += ["--runs", "1", "--alpha-sweep", "", "--max-goals", "1", "--discovered", "0.99", "--serial"]
    code, err = _run([*args, "--motion", "drive", "--gain", "path", "--sweep-every", "10", "-o", out], capsys)
    assert code == 0, err
    explore = json.loads((out / "study.json").read_text())["parameters"]["explore"]
    assert (explore["motion"], explore["sweep_every"]) == ("drive", 10)
    assert "speed" not in explore  # at its default: left out, so older studies keep their digests
    runs, _ = read_table(out / "runs.csv")
    assert list(runs["gain"]) == ["path"] and runs["path_length"][0] > 0
    (task,) = sorted((out / "tasks").glob("*.npz"))
    with np.load(task) as z:
        assert z["col:path_sweeps"][0] == 0 and z["col:path_sweeps"][1] > 0  # the run drove
    out2 = tmp_path / "study2"
    code, err = _run([*args, "-o", out2], capsys)
    assert code == 0, err
    explore = json.loads((out2 / "study.json").read_text())["parameters"]["explore"]
    assert not {"motion", "speed", "sweep_every"} & set(explore)
