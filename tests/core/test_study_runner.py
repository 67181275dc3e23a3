"""The study runner: serial = distributed, resume without recomputation, refusal of foreign studies."""

from __future__ import annotations

import json
import os
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from mapqual.core.base.errors import MapqualError, StudyError
from mapqual.core.runner import (
    TaskOutput,
    TaskSpec,
    concat_tables,
    run_tasks,
    task_seed,
    tasks_digest,
)
from mapqual.formats.products.study_folder import StudyFolder, load_task, task_path


# --------------------------------------------------------------------- task functions
def _log_call(params) -> None:
    log = params.get("log")
    if log:
        Path(log).mkdir(parents=True, exist_ok=True)
        (Path(log) / f"{params['i']}-{uuid.uuid4().hex}").touch()


def random_walk_task(spec: TaskSpec):
    """Deterministic given its spec: a random walk seeded by (study seed, task index)."""
    p = spec.params
    _log_call(p)
    flag = p.get("fail_flag")
    if flag and p["i"] == p.get("fail_at") and os.path.exists(flag):
        raise StudyError(f"planned failure of task {spec.task_id}")
    kill = p.get("kill_flag")
    if kill and p["i"] == p.get("kill_at") and os.path.exists(kill):
        os.unlink(kill)
        os._exit(3)  # the worker process dies; the nanny restarts it, dask reschedules
    rng = np.random.default_rng(task_seed(p["seed"], "walk", p["i"]))
    steps = rng.normal(size=p["length"])
    return TaskOutput(
        {
            "i": np.full(p["length"], p["i"], dtype=np.int32),
            "t": np.arange(p["length"]),
            "x": np.cumsum(steps),
        },
        {"final": float(np.cumsum(steps)[-1])},
    )


def make_tasks(n=12, seed=7, length=5, **extra):
    return [TaskSpec(f"walk-{i:03d}", {"i": i, "seed": seed, "length": length, **extra}) for i in range(n)]


def calls(log: Path) -> list[int]:
    return sorted(int(p.name.split("-")[0]) for p in log.iterdir()) if log.exists() else []


@pytest.fixture(scope="module")
def dask_client():
    distributed = pytest.importorskip("distributed")
    import cloudpickle

    # the test module is not importable on the workers: ship its functions by value
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    cluster = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        scheduler_kwargs={"dashboard": False},
        silence_logs=50,
    )
    client = distributed.Client(cluster)
    yield client
    client.close()
    cluster.close()
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


# ------------------------------------------------------------------------------- seeds
def test_task_seed_is_keyed_not_positional():
    a = np.random.default_rng(task_seed(3, "walk", 5)).random(4)
    b = np.random.default_rng(task_seed(3, "walk", 5)).random(4)
    c = np.random.default_rng(task_seed(3, "walk", 6)).random(4)
    d = np.random.default_rng(task_seed(4, "walk", 5)).random(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(a, d)
    # keyed by the spawn key: the same stream as numpy's own SeedSequence with that key
    ss = task_seed(3, 5)
    assert ss.entropy == 3 and ss.spawn_key == (5, 0)
    with pytest.raises(StudyError):
        task_seed(-1, "x")
    with pytest.raises(StudyError):
        task_seed(1, 2.5)


def test_serial_results_independent_of_task_order(tmp_path):
    tasks = make_tasks()
    r1 = run_tasks(tasks, random_walk_task, StudyFolder(tmp_path / "a"), serial=True)
    r2 = run_tasks(list(reversed(tasks)), random_walk_task, StudyFolder(tmp_path / "b"), serial=True)
    for t in tasks:
        np.testing.assert_array_equal(r1.tables[t.task_id]["x"], r2.tables[t.task_id]["x"])
    # the walk is what numpy gives for that seed, computed here independently
    ref = np.cumsum(
        np.random.default_rng(np.random.SeedSequence(7, spawn_key=task_seed(7, "walk", 3).spawn_key)).normal(
            size=5
        )
    )
    np.testing.assert_array_equal(r1.tables["walk-003"]["x"], ref)
    assert r1.meta["walk-003"]["final"] == pytest.approx(ref[-1])
    assert list(r1.tables) == [t.task_id for t in tasks]


# ------------------------------------------------------------------ serial = distributed
def test_serial_and_distributed_tables_identical(tmp_path, dask_client):
    tasks = make_tasks(n=16)
    seen = []
    serial = run_tasks(tasks, random_walk_task, StudyFolder(tmp_path / "serial"), serial=True)
    dist = run_tasks(
        tasks,
        random_walk_task,
        StudyFolder(tmp_path / "dist"),
        scheduler=dask_client,
        progress=lambda d, t: seen.append((d, t)),
    )
    a, b = serial.concat(), dist.concat()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert seen[0] == (0, 16) and seen[-1] == (16, 16) and len(seen) == 17
    assert sorted(dist.computed) == sorted(t.task_id for t in tasks) and dist.reused == []
    # files on disk are plain numpy
    with np.load(task_path(tmp_path / "dist", "walk-004")) as z:
        np.testing.assert_array_equal(z["col:x"], serial.tables["walk-004"]["x"])


def test_scheduler_address_submits_to_an_existing_cluster(tmp_path, dask_client):
    address = dask_client.scheduler.address  # "tcp://127.0.0.1:PORT", as --scheduler
    assert address.startswith("tcp://")
    res = run_tasks(make_tasks(n=6), random_walk_task, StudyFolder(tmp_path / "remote"), scheduler=address)
    ref = run_tasks(make_tasks(n=6), random_walk_task, StudyFolder(tmp_path / "ref"), serial=True)
    np.testing.assert_array_equal(res.concat()["x"], ref.concat()["x"])
    assert dask_client.status == "running"  # the runner closed only its own client


# ------------------------------------------------------------------------------ resume
def test_resume_after_failure_serial_no_recomputation(tmp_path):
    log = tmp_path / "calls"
    flag = tmp_path / "fail.flag"
    flag.touch()
    tasks = make_tasks(n=10, log=str(log), fail_flag=str(flag), fail_at=6)
    out = tmp_path / "study"
    with pytest.raises(StudyError, match="walk-006 failed.*6/10 tasks are saved"):
        run_tasks(tasks, random_walk_task, StudyFolder(out), parameters={"seed": 7}, serial=True)
    assert calls(log) == list(range(7))  # 0..5 done, 6 raised
    assert sorted(p.stem for p in (out / "tasks").iterdir()) == [f"walk-{i:03d}" for i in range(6)]
    flag.unlink()
    for p in log.iterdir():
        p.unlink()
    res = run_tasks(tasks, random_walk_task, StudyFolder(out), parameters={"seed": 7}, serial=True)
    assert calls(log) == [6, 7, 8, 9]  # finished tasks were not recomputed
    assert res.reused == [f"walk-{i:03d}" for i in range(6)]
    fresh = run_tasks(
        tasks, random_walk_task, StudyFolder(tmp_path / "fresh"), parameters={"seed": 7}, serial=True
    )
    for k, v in fresh.concat().items():
        np.testing.assert_array_equal(res.concat()[k], v)
    # a third run computes nothing
    for p in log.iterdir():
        p.unlink()
    again = run_tasks(tasks, random_walk_task, StudyFolder(out), parameters={"seed": 7}, serial=True)
    assert calls(log) == [] and again.computed == []


def test_resume_after_failure_distributed(tmp_path, dask_client):
    log = tmp_path / "calls"
    flag = tmp_path / "fail.flag"
    flag.touch()
    tasks = make_tasks(n=12, log=str(log), fail_flag=str(flag), fail_at=9)
    out = tmp_path / "study"
    with pytest.raises(StudyError, match="walk-009 failed"):
        run_tasks(tasks, random_walk_task, StudyFolder(out), scheduler=dask_client)
    saved = {p.stem for p in (out / "tasks").iterdir()}
    assert "walk-009" not in saved
    flag.unlink()
    for p in log.iterdir():
        p.unlink()
    res = run_tasks(tasks, random_walk_task, StudyFolder(out), scheduler=dask_client)
    recomputed = {f"walk-{i:03d}" for i in calls(log)}
    assert not (recomputed & saved)
    assert set(res.computed) | saved == {t.task_id for t in tasks}
    ref = run_tasks(make_tasks(n=12), random_walk_task, StudyFolder(tmp_path / "ref"), serial=True).concat()
    got = res.concat()
    for k in ("i", "t", "x"):
        np.testing.assert_array_equal(got[k], ref[k])


def test_killed_worker_is_recovered(tmp_path, dask_client):
    kill = tmp_path / "kill.flag"
    kill.touch()
    tasks = make_tasks(n=8, kill_flag=str(kill), kill_at=3)
    res = run_tasks(tasks, random_walk_task, StudyFolder(tmp_path / "study"), scheduler=dask_client)
    assert not kill.exists()  # the worker really died once
    ref = run_tasks(make_tasks(n=8), random_walk_task, StudyFolder(tmp_path / "ref"), serial=True).concat()
    for k in ("i", "t", "x"):
        np.testing.assert_array_equal(res.concat()[k], ref[k])


# ----------------------------------------------------------------------- refusals etc.
def test_resume_with_other_parameters_is_refused(tmp_path):
    out = tmp_path / "study"
    run_tasks(make_tasks(n=3), random_walk_task, StudyFolder(out), parameters={"samples": 3}, serial=True)
    with pytest.raises(StudyError, match=r"different parameters \(samples: 3 != 4\)"):
        run_tasks(make_tasks(n=3), random_walk_task, StudyFolder(out), parameters={"samples": 4}, serial=True)
    with pytest.raises(StudyError, match="different tasks"):
        run_tasks(
            make_tasks(n=3, seed=8),
            random_walk_task,
            StudyFolder(out),
            parameters={"samples": 3},
            serial=True,
        )
    manifest = json.loads((out / "study.json").read_text())
    assert manifest["format"] == "mapqual-study" and manifest["provenance"]["producer"] == "mapqual"
    assert manifest["tasks_digest"] == tasks_digest(make_tasks(n=3))


def test_digest_sees_array_contents():
    a = [TaskSpec("t", {"gt": np.zeros(4, np.float32)})]
    b = [TaskSpec("t", {"gt": np.array([0, 0, 0, 1], np.float32)})]
    c = [TaskSpec("t", {"gt": np.zeros(4, np.float64)})]
    assert len({tasks_digest(a), tasks_digest(b), tasks_digest(c)}) == 3


def test_bad_inputs(tmp_path):
    with pytest.raises(StudyError, match="bad task id"):
        run_tasks([TaskSpec("a/b")], random_walk_task, StudyFolder(tmp_path / "x"), serial=True)
    with pytest.raises(StudyError, match="duplicate"):
        run_tasks([TaskSpec("a"), TaskSpec("a")], random_walk_task, StudyFolder(tmp_path / "x"), serial=True)
    with pytest.raises(StudyError, match="workers"):
        run_tasks(make_tasks(2), random_walk_task, StudyFolder(tmp_path / "x"), workers=0)
    with pytest.raises(StudyError, match="scheduler"):
        run_tasks(make_tasks(2), random_walk_task, StudyFolder(tmp_path / "y"), scheduler="localhost:1")
    with pytest.raises(StudyError, match="expected 1D"):
        run_tasks(
            [TaskSpec("a")], lambda s: {"x": np.zeros((2, 2))}, StudyFolder(tmp_path / "z"), serial=True
        )
    with pytest.raises(StudyError, match="different lengths"):
        run_tasks(
            [TaskSpec("a")],
            lambda s: {"x": np.zeros(2), "y": np.zeros(3)},
            StudyFolder(tmp_path / "w"),
            serial=True,
        )
    # a non-mapqual exception is a bug: it keeps its type and traceback
    with pytest.raises(ZeroDivisionError):
        run_tasks([TaskSpec("a")], lambda s: 1 / 0, StudyFolder(tmp_path / "v"), serial=True)
    assert issubclass(StudyError, MapqualError)


def test_damaged_task_file_is_reported(tmp_path):
    out = tmp_path / "study"
    run_tasks(make_tasks(n=2), random_walk_task, StudyFolder(out), serial=True)
    task_path(out, "walk-001").write_bytes(b"not a zip")
    with pytest.raises(StudyError, match="walk-001.npz: unreadable task result"):
        run_tasks(make_tasks(n=2), random_walk_task, StudyFolder(out), serial=True)
    with pytest.raises(StudyError, match="missing"):
        load_task(out, "walk-999")


def test_concat_tables():
    t = concat_tables([{"a": np.arange(2), "b": np.ones(2)}, {"a": np.arange(3), "b": np.zeros(3)}])
    np.testing.assert_array_equal(t["a"], [0, 1, 0, 1, 2])
    with pytest.raises(StudyError):
        concat_tables([{"a": np.arange(2)}, {"b": np.arange(2)}])
