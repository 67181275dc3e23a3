"""The runner's storage is an argument (`TaskStore`): a store in memory runs, resumes and
refuses like the study folder, and the runner itself touches no file."""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.errors import StudyError
from mapqual.core.runner import MANIFEST_FORMAT, TaskOutput, TaskSpec, run_tasks, unsaved_tasks


class MemoryStore:
    """Everything `run_tasks` needs, in dictionaries; records the calls it gets."""

    def __init__(self) -> None:
        self.name = "memory"
        self.manifest: dict | None = None
        self.results: dict[str, tuple[TaskOutput, str]] = {}
        self.calls: list[str] = []
        self._before: tuple | None = None
        self.open_runs = 0  # check() without finish()

    def check(self) -> None:
        self.calls.append("check")
        self.open_runs += 1
        self._before = (self.manifest, dict(self.results))

    def read_manifest(self):
        self.calls.append("read_manifest")
        if self.manifest is not None and self.manifest.get("format") != MANIFEST_FORMAT:
            raise StudyError("memory: not a study manifest")
        return self.manifest

    def saved(self, task_ids, digest):
        return {i: self.results[i][1] == digest for i in task_ids if i in self.results}

    def start(self, manifest):
        self.calls.append("start" if manifest is None else "start+manifest")
        if manifest is not None:
            self.manifest = manifest

    def save(self, task_id, output, digest):
        self.results[task_id] = (output, digest)

    def load(self, task_id):
        return self.results[task_id][0]

    def undo(self):
        self.calls.append("undo")
        self.manifest, self.results = self._before

    def finish(self):
        self.open_runs -= 1


def square(spec: TaskSpec):
    if spec.params.get("fail"):
        raise StudyError("planned")
    x = np.arange(3.0) * spec.params["k"]
    return TaskOutput({"x": x * x}, {"k": spec.params["k"]})


def tasks(n=4, **extra):
    return [TaskSpec(f"t{k}", {"k": k, **extra}) for k in range(n)]


def test_a_memory_store_runs_and_resumes(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    store = MemoryStore()
    res = run_tasks(tasks(), square, store, parameters={"n": 4, "bad": float("nan")}, serial=True)
    assert list(tmp_path.iterdir()) == []  # the runner wrote no file itself
    np.testing.assert_array_equal(res.tables["t3"]["x"], (np.arange(3.0) * 3) ** 2)
    assert res.meta["t2"] == {"k": 2} and res.computed == ["t0", "t1", "t2", "t3"]
    assert store.manifest["parameters"] == {"n": 4, "bad": None}  # as a JSON file would hold it
    assert store.calls[:3] == ["check", "read_manifest", "start+manifest"]

    del store.results["t1"]
    assert [t.task_id for t in unsaved_tasks(tasks(), store, {"n": 4, "bad": float("nan")})] == ["t1"]
    again = run_tasks(tasks(), square, store, parameters={"n": 4, "bad": float("nan")}, serial=True)
    assert again.computed == ["t1"] and again.reused == ["t0", "t2", "t3"]
    assert store.calls[-1] == "start"  # the manifest is recorded once
    with pytest.raises(
        StudyError, match=r"memory: holds a study run with different parameters \(n: 4 != 5\)"
    ):
        run_tasks(tasks(), square, store, parameters={"n": 5, "bad": None}, serial=True)
    assert store.open_runs == 0  # every run that began with check() ended with finish(), refused ones too


def test_a_result_saved_by_another_study_is_recomputed():
    store = MemoryStore()
    run_tasks(tasks(), square, store, serial=True)
    store.results["t2"] = (TaskOutput({"x": np.full(3, -1.0)}), "another study's digest")
    again = run_tasks(tasks(), square, store, serial=True)
    assert again.replaced == ["t2"] and again.computed == ["t2"] and again.reused == ["t0", "t1", "t3"]
    np.testing.assert_array_equal(again.tables["t2"]["x"], [0.0, 4.0, 16.0])
    assert [t.task_id for t in unsaved_tasks(tasks(), store)] == []


def test_a_new_study_failing_before_its_first_result_is_undone():
    store = MemoryStore()
    with pytest.raises(StudyError, match="memory: task t0 failed: planned"):
        run_tasks(tasks(2, fail=True), square, store, serial=True)
    assert store.calls[-1] == "undo" and store.manifest is None and store.results == {}


def test_a_path_is_not_a_store(tmp_path):
    with pytest.raises(TypeError, match="StudyFolder"):
        run_tasks(tasks(), square, tmp_path / "study", serial=True)
    with pytest.raises(TypeError, match="StudyFolder"):
        unsaved_tasks(tasks(), str(tmp_path / "study"))
