"""Studies on a cluster: the tasks read no client path (worlds and models travel to the workers),
every worker must run the client's mapqual, and a lost worker is reported while its task re-runs."""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest

from mapqual.core.base.errors import StudyError
from mapqual.core.runner import TaskOutput, TaskSpec, run_tasks
from mapqual.formats.products.study_folder import StudyFolder

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    import cloudpickle

    # the test module is not importable on the workers: ship its functions by value
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    cluster = distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        scheduler_kwargs={"dashboard": False},
        silence_logs=50,
        env={"NUMBA_NUM_THREADS": "1"},
    )
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


# ------------------------------------------------------------------ worlds travel to the workers
def _policy_tasks(world_dir):
    from mapqual.core.nbv.study import policy_tasks, world_entries

    explore = {"max_goals": 2, "discovered": 0.99, "q_norm": "fixed", "scans_per_stop": 1}
    entries = world_entries([world_dir], None, 0, 0.0, 0)
    return policy_tasks(entries, ["nobs", "random-free"], [0], 1, [], 0.5, explore, seed=3, check=False)


def test_world_folder_the_workers_cannot_read(tmp_path, client):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.study_inputs import check_policy_tasks, exploration_task, policy_inputs
    from mapqual.formats.products.world_folder import save_world

    world_dir = save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path / "rects")
    tasks = _policy_tasks(world_dir)
    assert tasks[0].params["world"]["path"] == str(world_dir.resolve())  # the spec names the folder
    ref = run_tasks(tasks, exploration_task, StudyFolder(tmp_path / "ref"), serial=True)  # reads the files

    inputs = policy_inputs(tasks)
    check_policy_tasks(tasks, inputs)
    world_dir.rename(tmp_path / "moved")  # from here on no process can read the world's path
    # the workers cannot read it either (without inputs the tasks would fail: "no such world folder")
    assert not any(client.run(os.path.exists, str(world_dir)).values())
    got = run_tasks(tasks, exploration_task, StudyFolder(tmp_path / "got"), scheduler=client, inputs=inputs)
    assert sorted(got.computed) == sorted(t.task_id for t in tasks)
    for tid in ref.tables:
        assert ref.tables[tid].keys() == got.tables[tid].keys()
        for k, col in ref.tables[tid].items():
            if k.endswith("seconds"):  # wall times
                continue
            np.testing.assert_array_equal(got.tables[tid][k], col, err_msg=f"{tid} {k}")
        assert {k: v for k, v in got.meta[tid].items() if k != "seconds"} == {
            k: v for k, v in ref.meta[tid].items() if k != "seconds"
        }
    # serially the same inputs serve too (the folder is gone)
    again = run_tasks(tasks, exploration_task, StudyFolder(tmp_path / "s"), serial=True, inputs=inputs)
    for tid in ref.tables:
        np.testing.assert_array_equal(again.tables[tid]["Q"], ref.tables[tid]["Q"])


def _seen_inputs(spec: TaskSpec, inputs=None):
    """A task reporting which worker ran it and the inputs object it got there."""
    return TaskOutput({"v": np.asarray(inputs["values"], dtype=np.int64)}, {"pid": os.getpid()})


def test_inputs_reach_every_task_on_every_worker(tmp_path, client):
    tasks = [TaskSpec(f"t{i}", {"i": i}) for i in range(6)]
    res = run_tasks(
        tasks, _seen_inputs, StudyFolder(tmp_path / "s"), scheduler=client, inputs={"values": [4, 5, 6]}
    )
    for tid in res.tables:
        np.testing.assert_array_equal(res.tables[tid]["v"], [4, 5, 6])
    # on the workers, not here
    assert all(m["pid"] != os.getpid() for m in res.meta.values())


# ------------------------------------------------------------------------ one mapqual version
def _pretend_version(version):
    import mapqual.core.base.provenance as pv

    real = getattr(pv, "_real_versions", pv._library_versions)
    pv._real_versions = real
    pv._library_versions = (lambda: {**real(), "mapqual": version}) if version else real


def _walk(spec: TaskSpec):
    time.sleep(spec.params.get("sleep", 0.0))
    rng = np.random.default_rng(spec.params["i"])
    return {"i": np.full(3, spec.params["i"]), "x": rng.normal(size=3)}


def test_a_worker_with_another_mapqual_is_refused(tmp_path, client, capsys):
    (addr, *_) = sorted(client.scheduler_info(n_workers=-1)["workers"])
    client.run(_pretend_version, "0.0.1-other", workers=[addr])
    try:
        out = tmp_path / "s"
        tasks = [TaskSpec(f"t{i}", {"i": i}) for i in range(3)]
        with pytest.raises(StudyError) as err:
            run_tasks(tasks, _walk, StudyFolder(out), scheduler=client)
        from mapqual.core._version import __version__

        assert str(err.value).startswith(
            f"Dask worker {addr} runs mapqual 0.0.1-other, this client {__version__}: install mapqual"
        )
        assert not out.exists()  # refused before anything was written
        # the command says it in one line, and writes nothing
        from cli_helpers import error_line, run_quiet

        from mapqual.core.sim.world import generate_world
        from mapqual.formats.products.world_folder import save_world

        world = save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path / "rects")
        args = ["compare-policies", "--world", world, "--policies", "nobs", "--noise-levels", "0"]
        args += [
            "--seeds",
            "1",
            "--alpha-sweep",
            "",
            "--max-goals",
            "1",
            "--scheduler",
            client.scheduler.address,
        ]
        code, err = run_quiet([*args, "-o", tmp_path / "cp"], capsys)
        assert code == 1
        assert error_line(err).endswith(
            f"Dask worker {addr} runs mapqual 0.0.1-other, this client {__version__}: install mapqual "
            f"{__version__} (the client's) on every worker, or use workers that run it"
        )
        assert not (tmp_path / "cp").exists()
    finally:
        client.run(_pretend_version, None)
    res = run_tasks(tasks, _walk, StudyFolder(out), scheduler=client)  # the same version again: runs
    assert len(res.computed) == 3


# --------------------------------------------------------------------------- a lost worker
def _dies_once(spec: TaskSpec):
    flag = spec.params.get("kill_flag")
    if flag and os.path.exists(flag):
        os.unlink(flag)
        os._exit(3)  # the worker process dies; its nanny starts a new one
    return _walk(spec)


def test_a_lost_worker_is_reported_and_its_task_re_run(tmp_path, client):
    flag = tmp_path / "kill.flag"
    flag.touch()
    tasks = [TaskSpec(f"t{i}", {"i": i, "sleep": 0.2}) for i in range(6)]
    tasks[2] = TaskSpec("t2", {"i": 2, "sleep": 0.2, "kill_flag": str(flag)})
    warnings: list[str] = []
    res = run_tasks(
        tasks, _dies_once, StudyFolder(tmp_path / "s"), scheduler=client, on_warning=warnings.append
    )
    assert not flag.exists()  # the worker really died
    lost = [w for w in warnings if " lost" in w]
    assert len(lost) == 1, warnings
    assert lost[0].startswith("Dask worker tcp://127.0.0.1:")
    assert lost[0].endswith(" lost; its tasks are re-run on the other workers")
    assert sorted(res.computed) == sorted(t.task_id for t in tasks)
    for t in tasks:
        np.testing.assert_array_equal(
            res.tables[t.task_id]["x"], _walk(TaskSpec("x", {"i": t.params["i"]}))["x"]
        )


class _FakeClient:
    """What `Client.run(..., on_error="return")` gives for a worker without mapqual (checked on a
    real cluster: the worker cannot unpickle the function) and for one that left meanwhile."""

    def __init__(self, answers):
        self.answers = answers

    def run(self, fn, workers=None, on_error="raise"):
        assert on_error == "return"
        return {a: v for a, v in self.answers.items() if workers is None or a in workers}


def test_a_worker_without_mapqual_is_refused_and_a_gone_one_skipped():
    from mapqual.core.base.provenance import library_versions
    from mapqual.core.runner import check_worker_versions

    missing = Exception("ModuleNotFoundError(\"No module named 'mapqual'\")")
    gone = OSError("Comm closed")
    mine = library_versions()
    check_worker_versions(_FakeClient({"tcp://a:1": mine, "tcp://b:2": gone}))  # no error
    with pytest.raises(StudyError) as err:
        check_worker_versions(_FakeClient({"tcp://a:1": mine, "tcp://b:2": missing}))
    assert str(err.value).startswith(
        "Dask worker tcp://b:2 cannot run mapqual tasks (Exception: ModuleNotFoundError(\"No module named "
        f"'mapqual'\")); install mapqual {mine['mapqual']} (the client's) on every worker"
    )
    warned: list[str] = []
    other = {**mine, "numpy": "0.0.1"}
    check_worker_versions(_FakeClient({"tcp://a:1": other}), warn=warned.append)
    assert warned == [
        f"Dask workers run other library versions than this client (tcp://a:1: numpy 0.0.1 (here "
        f"{mine['numpy']})); results may differ in the last bits"
    ]
