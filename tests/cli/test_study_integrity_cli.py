"""degrade-study and compare-policies own their study folder: a second run into it is one
error line, task files of another study are recomputed and counted, a symlinked tasks/ is
refused, and the Dask dashboard runs only when asked."""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
from pathlib import Path

import cli_helpers
import numpy as np
import pytest
from cli_helpers import run_quiet as run

from mapqual.core.runner import TaskOutput, TaskSpec, run_tasks
from mapqual.formats.products.study_folder import StudyFolder

DEGRADE = [
    "--samples",
    "2",
    "--iterations",
    "5",
    "--cuboid",
    "0.4",
    "--models",
    "occ,free",
    "--metrics",
    "cov",
]
DEGRADE += ["--no-plots"]


def error_line(err: str) -> str:
    return cli_helpers.error_line(err, ignore=("NumbaWarning", "warnings.warn"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return cli_helpers.write_small_reference(tmp_path_factory.mktemp("ref") / "rect_a.npz")


def waiting_task(spec: TaskSpec):
    go = Path(spec.params["go"])
    t_end = time.monotonic() + 30
    while not go.exists() and time.monotonic() < t_end:
        time.sleep(0.01)
    return TaskOutput({"x": np.zeros(1)})


def test_degrade_study_into_a_folder_another_run_holds(reference, tmp_path, capsys):
    out, go = tmp_path / "study", tmp_path / "go"
    first: dict = {}
    spec = [TaskSpec("t", {"go": str(go)})]
    thread = threading.Thread(
        target=lambda: first.update(res=run_tasks(spec, waiting_task, StudyFolder(out), serial=True))
    )
    thread.start()
    try:
        t_end = time.monotonic() + 20
        while not (out / "study.json").exists() and time.monotonic() < t_end:
            time.sleep(0.01)
        manifest = (out / "study.json").read_text()
        code, err = run(
            ["degrade-study", "-r", reference, "-o", out, "--serial", *DEGRADE, "--seed", "2"], capsys
        )
    finally:
        go.touch()
        thread.join(30)
    assert code == 1
    line = error_line(err)
    assert line.startswith(f"mapqual: error: {out}: in use by another mapqual run (pid {os.getpid()}, '")
    assert line.endswith("; wait for it to end or choose another -o")
    assert (out / "study.json").read_text() == manifest  # the first run's study, untouched
    assert sorted(p.name for p in out.iterdir()) == ["study.json", "tasks"]  # and no output of the second
    assert first["res"].computed == ["t"]


def test_degrade_study_recomputes_task_files_of_another_study(reference, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert (
        run(["degrade-study", "-r", reference, "-o", a, "--serial", *DEGRADE, "--seed", "1"], capsys)[0] == 0
    )
    assert (
        run(["degrade-study", "-r", reference, "-o", b, "--serial", *DEGRADE, "--seed", "2"], capsys)[0] == 0
    )
    metrics = (b / "metrics.parquet").read_bytes()
    names = sorted(p.name for p in (b / "tasks").iterdir())
    assert names == sorted(p.name for p in (a / "tasks").iterdir()) and len(names) == 4
    shutil.copy(a / "tasks" / names[0], b / "tasks" / names[0])
    code, err = run(["degrade-study", "-r", reference, "-o", b, "--serial", *DEGRADE, "--seed", "2"], capsys)
    assert code == 0
    assert f"mapqual: warning: 1 task files in {b} belonged to another study and were recomputed" in err
    summary = json.loads((b / "summary.json").read_text())
    assert summary["timing"]["replaced"] == 1 and summary["timing"]["computed"] == 1
    assert summary["timing"]["reused"] == 3
    assert (b / "metrics.parquet").read_bytes() == metrics  # seed 2's results, not seed 1's


def test_degrade_study_refuses_a_symlinked_tasks_folder(reference, tmp_path, capsys):
    out, elsewhere = tmp_path / "study", tmp_path / "elsewhere"
    assert run(["degrade-study", "-r", reference, "-o", out, "--serial", *DEGRADE], capsys)[0] == 0
    (out / "tasks").rename(elsewhere)
    (out / "tasks").symlink_to(elsewhere)
    code, err = run(["degrade-study", "-r", reference, "-o", out, "--serial", *DEGRADE], capsys)
    assert code == 1
    assert error_line(err).startswith(f"mapqual: error: {out / 'tasks'}: is a symbolic link (to {elsewhere})")


def test_dashboard_flag(reference, tmp_path, capsys):
    code, err = run(
        ["degrade-study", "-r", reference, "-o", tmp_path / "s", "--serial", "--dashboard", *DEGRADE], capsys
    )
    assert code == 1 and error_line(err).endswith("no dashboard: drop --dashboard or --serial")
    code, err = run(
        ["compare-policies", "--suite", "small", "-o", tmp_path / "p", "--serial", "--dashboard"], capsys
    )
    assert code == 1 and error_line(err).endswith("no dashboard: drop --dashboard or --serial")
    try:
        import bokeh  # noqa: F401
    except ImportError:
        code, err = run(
            ["degrade-study", "-r", reference, "-o", tmp_path / "s", "--dashboard", *DEGRADE], capsys
        )
        assert code == 1
        assert (
            error_line(err)
            == "mapqual: error: --dashboard needs the bokeh package (pip install bokeh); or drop --dashboard"
        )
    assert not (tmp_path / "s").exists() and not (tmp_path / "p").exists()
