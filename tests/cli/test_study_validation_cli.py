"""Studies check every parameter before their folder exists: one error line, no study.json, no tasks/,
and a corrected rerun into the same -o folder works (degrade-study, compare-policies)."""

from __future__ import annotations

import json

import cli_helpers
import pytest
from cli_helpers import run_quiet as run

DEGRADE = [
    "--samples",
    "2",
    "--iterations",
    "5",
    "--cuboid",
    "0.4",
    "--models",
    "occ",
    "--metrics",
    "cov",
    "--serial",
    "--no-plots",
]
POLICIES = [
    "--policies",
    "nobs",
    "--noise-levels",
    "0",
    "--runs",
    "1",
    "--alpha-sweep",
    "0",
    "--max-goals",
    "1",
    "--discovered",
    "0.99",
    "--serial",
]


def error_line(err: str) -> str:
    return cli_helpers.error_line(err, ignore=("NumbaWarning", "warnings.warn"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return cli_helpers.write_small_reference(tmp_path_factory.mktemp("ref") / "rect_a.npz")


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    return save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("w") / "rects")


# ------------------------------------------------------------------------ degrade-study
@pytest.mark.parametrize(
    "extra, message",
    [
        (["--occ-threshold", "1.5"], "--occ-threshold: occupancy thresholds must lie in (0, 1); got [1.5]"),
        (["--metrics", "nope"], "--metrics 'nope': unknown metric(s) ['nope']"),
        (["--reg-dist", "-1"], "--reg-dist: registration distances must be finite and >= 0 m; got [-1.0]"),
        (
            ["--ground-offset", "0.05"],
            "rect_a.npz: --ground-offset 0.05 m is not a multiple of the voxel size res=0.1 m",
        ),
    ],
)
def test_degrade_study_bad_parameter_writes_nothing_and_rerun_works(
    reference, tmp_path, capsys, extra, message
):
    out = tmp_path / "study"
    code, err = run(["degrade-study", "-r", reference, "-o", str(out), *DEGRADE, *extra], capsys)
    line = error_line(err)
    assert code == 1 and message in line and "failed:" not in line, line
    assert not out.exists()
    code, err = run(["degrade-study", "-r", reference, "-o", str(out), *DEGRADE], capsys)
    assert code == 0, err
    assert json.loads((out / "summary.json").read_text())["timing"]["computed"] == 2


def test_degrade_study_connects_to_the_scheduler_before_writing(reference, tmp_path, capsys, monkeypatch):
    distributed = pytest.importorskip("distributed")

    def refused(*args, **kwargs):
        raise OSError("connection refused")

    monkeypatch.setattr(distributed, "Client", refused)
    out = tmp_path / "study"
    args = [a for a in DEGRADE if a != "--serial"]
    code, err = run(
        ["degrade-study", "-r", reference, "-o", str(out), *args, "--scheduler", "tcp://127.0.0.1:1"], capsys
    )
    assert code == 1 and "--scheduler tcp://127.0.0.1:1: cannot connect" in error_line(err)
    assert not out.exists()


def test_failure_before_the_first_saved_task_leaves_nothing(reference, tmp_path, capsys, monkeypatch):
    """The runner's safety net: a task error before any task was saved removes what the run created."""
    import mapqual.core.degradation.degrade as deg
    from mapqual.core.base.errors import MetricsError

    real = deg.degradation_task
    calls = []

    def failing(spec):
        calls.append(spec.task_id)
        if len(calls) == 1:
            raise MetricsError("planned failure")
        return real(spec)

    monkeypatch.setattr(deg, "degradation_task", failing)
    out = tmp_path / "new" / "study"  # parents created by the run go too
    code, err = run(["degrade-study", "-r", reference, "-o", str(out), *DEGRADE], capsys)
    line = error_line(err)
    assert code == 1 and "planned failure" in line and "no task was saved" in line, line
    assert not (tmp_path / "new").exists()
    # an (empty) folder that existed before the run stays, without what the run added
    kept = tmp_path / "kept"
    kept.mkdir()
    calls.clear()
    code, err = run(["degrade-study", "-r", reference, "-o", str(kept), *DEGRADE], capsys)
    assert code == 1 and "no task was saved" in error_line(err)
    assert kept.is_dir() and not any(kept.iterdir())

    # once a task is saved the study stays, to be resumed
    def second_fails(spec):
        calls.append(spec.task_id)
        if len(calls) == 2:
            raise MetricsError("late failure")
        return real(spec)

    monkeypatch.setattr(deg, "degradation_task", second_fails)
    calls.clear()
    code, err = run(["degrade-study", "-r", reference, "-o", str(out), *DEGRADE], capsys)
    assert code == 1 and "1/2 tasks are saved; rerun to resume" in error_line(err)
    assert (out / "study.json").exists() and len(list((out / "tasks").glob("*.npz"))) == 1
    monkeypatch.setattr(deg, "degradation_task", real)
    code, err = run(["degrade-study", "-r", reference, "-o", str(out), *DEGRADE], capsys)
    assert code == 0, err
    assert json.loads((out / "summary.json").read_text())["timing"]["reused"] == 1


# --------------------------------------------------------------------- compare-policies
@pytest.mark.parametrize(
    "extra, message",
    [
        (
            ["--noise-levels", "5"],
            "--noise-levels: 5 is not a localisation noise level; expected some of [0, 1, 2]",
        ),
        (["--noise-levels", ""], "--noise-levels: give at least one localisation noise level"),
        (["--policies", ""], "--policies: give at least one of nobs"),
        (["--alpha-sweep", "-1"], "--alpha must be a finite number >= 0; got -1.0"),
        (["--discovered", "2"], "--discovered must be a ratio in (0, 1]; got 2.0"),
        (["--cuboid", "0.05"], "--cuboid 0.05 m must be an integer multiple (>= 2) of --res 0.1 m"),
        (["--sensor", "nope"], "unknown sensor 'nope'"),
        (["--step-cost", "0"], "--step-cost must be a positive number"),
    ],
)
def test_compare_policies_bad_parameter_writes_nothing(world_dir, tmp_path, capsys, extra, message):
    out = tmp_path / "study"
    code, err = run(
        ["compare-policies", "--world", str(world_dir), *POLICIES, *extra, "-o", str(out)], capsys
    )
    line = error_line(err)
    # checked before the study folder was made, not by a task (whose failure would be cleaned up too)
    assert code == 1 and message in line and "failed:" not in line, line
    assert not out.exists()


def test_compare_policies_truncated_world_then_corrected_rerun(world_dir, tmp_path, capsys):
    bad = tmp_path / "rects"
    bad.mkdir()
    for name in ("world.json", "placements.csv"):
        (bad / name).write_bytes((world_dir / name).read_bytes())
    (bad / "world.ply").write_bytes((world_dir / "world.ply").read_bytes()[:600])
    out = tmp_path / "study"
    code, err = run(["compare-policies", "--world", str(bad), *POLICIES, "-o", str(out)], capsys)
    line = error_line(err)
    assert code == 1 and "world.ply" in line and "truncated" in line and "failed:" not in line, line
    assert not out.exists()
    code, err = run(
        ["compare-policies", "--world", str(world_dir), *POLICIES, "--noise-levels", "5", "-o", str(out)],
        capsys,
    )
    assert code == 1 and not out.exists()
    code, err = run(["compare-policies", "--world", str(world_dir), *POLICIES, "-o", str(out)], capsys)
    assert code == 0, err
    assert json.loads((out / "summary.json").read_text())["computed"] == 1


def test_studies_refuse_a_folder_that_holds_no_study(reference, world_dir, tmp_path, capsys):
    """-o into the user's folder, another command's result or an input's folder: refused, untouched."""
    import shutil

    from mapqual.formats.files.atomic import atomic_dir

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("precious")
    result = tmp_path / "explore_run"
    with atomic_dir(result, command="explore") as d:
        (d / "summary.json").write_text("{}")
    world = shutil.copytree(world_dir, tmp_path / "w")
    for out in (mine, result, world):
        before = sorted(p.name for p in out.iterdir())
        for args in (
            ["degrade-study", "-r", reference, "-o", out, *DEGRADE],
            ["compare-policies", "--world", world, *POLICIES, "-o", out],
        ):
            code, err = run(args, capsys)
            assert code == 1 and "holds no study" in error_line(err), err
        assert sorted(p.name for p in out.iterdir()) == before
    assert (mine / "notes.txt").read_text() == "precious" and (result / "summary.json").read_text() == "{}"
