"""A study folder holds one study: one run at a time (its lock), task files of another study
recomputed, no symbolic link followed out of it; the local cluster listens on 127.0.0.1."""

from __future__ import annotations

import contextlib
import json
import shutil
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from mapqual.core.base.errors import StudyError
from mapqual.core.runner import TaskOutput, TaskSpec, _open_client, run_tasks, task_seed, tasks_digest
from mapqual.formats.files.folder_lock import LOCK_NAME
from mapqual.formats.products.study_folder import StudyFolder, task_key, task_path


def walk_task(spec: TaskSpec):
    """A random walk seeded by (study seed, task index); waits for ``go`` to exist if given."""
    p = spec.params
    go = p.get("go")
    if go:
        t_end = time.monotonic() + 30
        while not Path(go).exists() and time.monotonic() < t_end:
            time.sleep(0.01)
    x = np.cumsum(np.random.default_rng(task_seed(p["seed"], "walk", p["i"])).normal(size=4))
    return TaskOutput({"x": x}, {"seed": p["seed"]})


def walks(n=3, seed=1, **extra):
    return [TaskSpec(f"walk-{i}", {"i": i, "seed": seed, **extra}) for i in range(n)]


def expected_walk(seed, i):
    """The walk computed here from numpy directly."""
    ss = np.random.SeedSequence(seed, spawn_key=task_seed(seed, "walk", i).spawn_key)
    return np.cumsum(np.random.default_rng(ss).normal(size=4))


# ------------------------------------------------------------------------------- lock
def test_two_runs_into_one_folder_the_second_fails_at_once(tmp_path):
    out, go = tmp_path / "study", tmp_path / "go"
    first: dict = {}

    def run_first():
        try:
            first["res"] = run_tasks(walks(seed=1, go=str(go)), walk_task, StudyFolder(out), serial=True)
        except BaseException as err:  # pragma: no cover - reported by the asserts below
            first["err"] = err

    thread = threading.Thread(target=run_first)
    thread.start()
    try:
        t_end = time.monotonic() + 20
        while not (out / "study.json").exists() and time.monotonic() < t_end:
            time.sleep(0.01)
        assert (out / LOCK_NAME).exists()
        t0 = time.monotonic()
        with pytest.raises(StudyError) as info:
            run_tasks(walks(seed=2), walk_task, StudyFolder(out), serial=True)
        assert time.monotonic() - t0 < 2
        message = str(info.value)
        assert "\n" not in message
        assert message.startswith(f"{out}: in use by another mapqual run (pid ")
        assert message.endswith("wait for it to end or choose another -o")
    finally:
        go.touch()
        thread.join(30)
    assert "err" not in first and first["res"].computed == ["walk-0", "walk-1", "walk-2"]
    # one study only: the first one's manifest and task files, nothing of the second
    digest = tasks_digest(walks(seed=1, go=str(go)))
    assert json.loads((out / "study.json").read_text())["tasks_digest"] == digest
    assert all(task_key(out, f"walk-{i}") == (f"walk-{i}", digest) for i in range(3))
    np.testing.assert_array_equal(first["res"].tables["walk-2"]["x"], expected_walk(1, 2))
    assert not (out / LOCK_NAME).exists()  # released at the end of the run
    again = run_tasks(walks(seed=1, go=str(go)), walk_task, StudyFolder(out), serial=True)  # free again
    assert again.reused == ["walk-0", "walk-1", "walk-2"] and again.computed == []


def test_a_run_starting_a_new_folder_that_another_run_took_meanwhile(tmp_path):
    out = tmp_path / "new" / "study"
    late = StudyFolder(out)
    late.check()  # the folder is new: nothing written, nothing locked yet
    assert not out.exists()
    done = run_tasks(walks(seed=1), walk_task, StudyFolder(out), serial=True)  # another run, meanwhile
    with pytest.raises(
        StudyError, match=r"another mapqual run began a study here while this one was starting"
    ):
        late.start({"format": "mapqual-study"})
    late.undo()  # as the runner does: the other run's study stays
    late.finish()
    assert sorted(p.name for p in (out / "tasks").iterdir()) == [f"walk-{i}.npz" for i in range(3)]
    again = run_tasks(walks(seed=1), walk_task, StudyFolder(out), serial=True)
    assert again.reused == done.computed


def test_a_refused_run_keeps_nothing_locked(tmp_path):
    out = tmp_path / "study"
    run_tasks(walks(seed=1), walk_task, StudyFolder(out), serial=True)
    with pytest.raises(StudyError, match="different parameters"):
        run_tasks(walks(seed=1), walk_task, StudyFolder(out), parameters={"x": 1}, serial=True)
    assert not (out / LOCK_NAME).exists()
    assert run_tasks(walks(seed=1), walk_task, StudyFolder(out), serial=True).computed == []


# ------------------------------------------------------------------ foreign task files
def test_task_files_of_another_study_are_recomputed_and_counted(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run_tasks(walks(seed=1), walk_task, StudyFolder(a), serial=True)
    run_tasks(walks(seed=2), walk_task, StudyFolder(b), serial=True)
    shutil.copy(task_path(a, "walk-1"), task_path(b, "walk-1"))  # another study's result, same name
    shutil.copy(task_path(b, "walk-0"), task_path(b, "walk-2"))  # this study's, but another task's
    res = run_tasks(walks(seed=2), walk_task, StudyFolder(b), serial=True)
    assert res.replaced == ["walk-1", "walk-2"] and res.computed == ["walk-1", "walk-2"]
    assert res.reused == ["walk-0"]
    for i in range(3):
        np.testing.assert_array_equal(res.tables[f"walk-{i}"]["x"], expected_walk(2, i))
        assert res.meta[f"walk-{i}"] == {"seed": 2}
    digest = tasks_digest(walks(seed=2))
    assert task_key(b, "walk-1") == ("walk-1", digest)  # replaced by this study's own result
    assert run_tasks(walks(seed=2), walk_task, StudyFolder(b), serial=True).replaced == []


def test_a_valid_study_resumes_without_recomputing(tmp_path):
    out = tmp_path / "study"
    run_tasks(walks(n=4, seed=3), walk_task, StudyFolder(out), serial=True)
    task_path(out, "walk-3").unlink()  # as if the run had been killed before it
    res = run_tasks(walks(n=4, seed=3), walk_task, StudyFolder(out), serial=True)
    assert res.computed == ["walk-3"] and res.reused == ["walk-0", "walk-1", "walk-2"] and res.replaced == []


# --------------------------------------------------------------------------- symlinks
def test_a_symlinked_tasks_folder_is_refused(tmp_path):
    out, elsewhere = tmp_path / "study", tmp_path / "elsewhere"
    run_tasks(walks(n=2), walk_task, StudyFolder(out), serial=True)
    (out / "tasks").rename(elsewhere)
    (out / "tasks").symlink_to(elsewhere)
    before = sorted(p.name for p in elsewhere.iterdir())
    with pytest.raises(StudyError, match=rf"^{out / 'tasks'}: is a symbolic link \(to {elsewhere}\)"):
        run_tasks(walks(n=3), walk_task, StudyFolder(out), serial=True)
    assert sorted(p.name for p in elsewhere.iterdir()) == before  # nothing written through the link
    assert not (out / LOCK_NAME).exists()


def test_a_symlinked_task_file_is_refused(tmp_path):
    out = tmp_path / "study"
    run_tasks(walks(n=2), walk_task, StudyFolder(out), serial=True)
    outside = tmp_path / "outside.npz"
    task_path(out, "walk-1").rename(outside)
    task_path(out, "walk-1").symlink_to(outside)
    with pytest.raises(StudyError, match=r"walk-1\.npz: is a symbolic link; .*delete the link"):
        run_tasks(walks(n=2), walk_task, StudyFolder(out), serial=True)


def test_a_symlinked_output_folder_is_followed_and_a_dangling_one_refused(tmp_path, caplog):
    real, link = tmp_path / "scratch" / "study", tmp_path / "study"
    real.mkdir(parents=True)
    link.symlink_to(real)
    with caplog.at_level("INFO", logger="mapqual"):
        run_tasks(walks(n=2), walk_task, StudyFolder(link), serial=True)
    assert f"{link}: a symbolic link; the study is kept in {real}" in caplog.text
    assert link.is_symlink() and sorted(p.name for p in real.iterdir()) == ["study.json", "tasks"]
    assert run_tasks(walks(n=2), walk_task, StudyFolder(link), serial=True).reused == ["walk-0", "walk-1"]
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "missing")
    with pytest.raises(StudyError, match=r"dangling: is a symbolic link to .*missing, which is not a folder"):
        run_tasks(walks(n=2), walk_task, StudyFolder(dangling), serial=True)
    assert not (tmp_path / "missing").exists()


# ---------------------------------------------------------------------------- network
def where_am_i(spec: TaskSpec):
    """The address of the worker running this task and of its scheduler."""
    from distributed import get_worker

    worker = get_worker()
    return {"scheduler": np.array([worker.scheduler.address]), "worker": np.array([worker.address])}


def _http(port: int, path: str) -> int:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as err:
        return err.code


def test_the_local_cluster_listens_on_localhost_without_a_dashboard(tmp_path):
    pytest.importorskip("distributed")
    cloudpickle = pytest.importorskip("cloudpickle")
    with contextlib.ExitStack() as stack:
        client = _open_client(None, 1, stack)
        scheduler = client.cluster.scheduler
        assert scheduler.address.startswith("tcp://127.0.0.1:")
        assert all(a.startswith("tcp://127.0.0.1:") for a in client.scheduler_info()["workers"])
        # the scheduler's HTTP server listens on 127.0.0.1 only, and serves no dashboard,
        # no worker list, logs or call stacks: its health check only
        bound = {sock.getsockname()[0] for sock in scheduler.http_server._sockets.values()}
        assert bound == {"127.0.0.1"}
        port = scheduler.http_server.port
        assert _http(port, "/health") == 200
        for page in ("/status", "/info/main/workers.html", "/info/call-stacks/x", "/json/counts.json"):
            assert _http(port, page) == 404, page
        # a task runs there, on a worker at 127.0.0.1 (the module is shipped by value)
        cloudpickle.register_pickle_by_value(sys.modules[__name__])
        try:
            res = run_tasks([TaskSpec("where")], where_am_i, StudyFolder(tmp_path / "s"), scheduler=client)
        finally:
            cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
        assert str(res.tables["where"]["worker"][0]).startswith("tcp://127.0.0.1:")
        assert str(res.tables["where"]["scheduler"][0]) == scheduler.address


def test_the_dashboard_only_when_asked_and_on_localhost(tmp_path):
    pytest.importorskip("distributed")
    told: list[str] = []
    try:
        import bokeh  # noqa: F401
    except ImportError:
        with pytest.raises(StudyError, match=r"--dashboard needs the bokeh package \(pip install bokeh\)"):
            run_tasks(
                [TaskSpec("a")], walk_task, StudyFolder(tmp_path / "s"), workers=1, dashboard=told.append
            )
        assert not (tmp_path / "s").exists() and told == []
        return
    with contextlib.ExitStack() as stack:  # pragma: no cover - where bokeh is installed
        client = _open_client(None, 1, stack, told.append)
        assert len(told) == 1 and told[0].startswith("Dask dashboard: http://127.0.0.1:")
        assert told[0] == f"Dask dashboard: {client.dashboard_link} (this machine only)"
        assert _http(client.cluster.scheduler.http_server.port, "/status") == 200
