"""The study folder: where `mapqual.core.runner.run_tasks` keeps a study on disk.

Layout (the `TaskStore` of every study command)::

    OUT/study.json           the manifest (parameters, digest of the task specs, provenance)
    OUT/tasks/<task id>.npz  one file per finished task, written atomically as it arrives

A task file is plain numpy (``np.load``): ``col:<name>`` arrays, the task's table, and
``__meta__``, a JSON string with the task id, the study digest and the task's metadata.
The client writes them (remote workers need no shared file system); a rerun skips every
task whose file exists, so finished work is neither recomputed nor lost.

A study goes into a new or empty folder, or its own folder to resume; any other folder is
refused before anything is written. A new study that fails before its first task is saved
leaves the folder as it found it (`StudyFolder.undo`), so a corrected rerun starts afresh.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import StudyError
from mapqual.core.runner import MANIFEST_FORMAT, TaskOutput
from mapqual.formats.files.atomic import atomic_path, write_json

MANIFEST_NAME = "study.json"
TASKS_DIR = "tasks"


# -------------------------------------------------------------------------- task files
def task_path(out_dir: str | os.PathLike, task_id: str) -> Path:
    """The file of task ``task_id`` in the study folder ``out_dir``."""
    return Path(out_dir) / TASKS_DIR / f"{task_id}.npz"


def save_task(out_dir: str | os.PathLike, task_id: str, output: TaskOutput, digest: str = "") -> Path:
    """Write one task result atomically (see the module docstring for the layout)."""
    path = task_path(out_dir, task_id)
    arrays: dict = {f"col:{k}": np.asarray(v) for k, v in output.table.items()}
    meta = {"task_id": task_id, "study_digest": digest, "meta": output.meta}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, __meta__=np.array(json.dumps(meta, default=str)), **arrays)
    return path


def load_task(out_dir: str | os.PathLike, task_id: str) -> TaskOutput:
    """Read one task result; a `StudyError` if it is missing, damaged or another task's."""
    path = task_path(out_dir, task_id)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            table = {k[4:]: z[k] for k in z.files if k.startswith("col:")}
    except FileNotFoundError:
        raise StudyError(f"{path}: task result missing") from None
    except Exception as err:  # zip/EOF/JSON/key errors: a damaged file
        raise StudyError(
            f"{path}: unreadable task result ({err}); delete it and rerun to recompute it"
        ) from err
    if meta.get("task_id") != task_id:
        raise StudyError(f"{path}: holds task {meta.get('task_id')!r}; expected {task_id!r}")
    return TaskOutput(table, meta.get("meta", {}))


# ------------------------------------------------------------------------------ folder
class StudyFolder:
    """A `mapqual.core.runner.TaskStore` on a folder: ``run_tasks(tasks, fn, StudyFolder(out))``."""

    def __init__(self, out_dir: str | os.PathLike) -> None:
        self.path = Path(out_dir)
        self.name = str(self.path)  # how the runner's messages name the study
        self._before: tuple[list[Path], bool] | None = None  # what existed when the run began (check)
        self._manifest = False  # set once this run wrote study.json

    def __repr__(self) -> str:
        return f"StudyFolder({self.name!r})"

    def task_path(self, task_id: str) -> Path:
        return task_path(self.path, task_id)

    def check(self) -> None:
        """A study goes into a new or empty folder, or one holding a study (its manifest): any
        other folder — a result of another command, an input's folder, the user's files — is
        refused before anything is written. A run begins with this check: `undo` restores
        the folder as it is now."""
        out = self.path
        # the output folder and the parents it needs, outermost first, if they are new
        self._before = (
            [d for d in reversed((out, *out.parents)) if not d.exists()],
            not (out / TASKS_DIR).exists(),
        )
        self._manifest = False
        if out.exists() and not out.is_dir():
            raise StudyError(f"{out}: exists and is not a directory")
        if not out.is_dir():
            return
        entries = sorted(p.name for p in out.iterdir())
        if entries and MANIFEST_NAME not in entries:
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise StudyError(
                f"{out}: exists and holds no study (it holds {shown}); a study needs a new or empty folder, "
                "or its own folder to resume: choose another -o"
            )

    def read_manifest(self) -> dict | None:
        """The manifest of the study already in the folder (None if there is none); a
        `StudyError` if it is unreadable or not a study manifest. Writes nothing."""
        path = self.path / MANIFEST_NAME
        if not path.exists():
            return None
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise StudyError(f"{path}: unreadable study manifest ({err})") from err
        if old.get("format") != MANIFEST_FORMAT:
            raise StudyError(f"{path}: not a mapqual study manifest (format={old.get('format')!r})")
        return old

    def saved(self, task_ids: Iterable[str]) -> set[str]:
        """The ids among ``task_ids`` whose result file exists."""
        return {i for i in task_ids if self.task_path(i).exists()}

    def start(self, manifest: dict | None) -> None:
        """Before the first result: write ``manifest`` if given (a new study), and the
        ``tasks/`` folder."""
        out = self.path
        if manifest is not None:
            write_json(out / MANIFEST_NAME, manifest)
            self._manifest = True
        (out / TASKS_DIR).mkdir(parents=True, exist_ok=True)

    def save(self, task_id: str, output: TaskOutput, digest: str) -> None:
        save_task(self.path, task_id, output, digest)

    def load(self, task_id: str) -> TaskOutput:
        return load_task(self.path, task_id)

    def undo(self) -> None:
        """Remove what this run created since `check` (the folder if it was new, else the
        ``study.json`` and ``tasks/`` it added), so that a run failing before any task is
        saved leaves the folder as it found it (a corrected rerun then starts afresh instead
        of being refused as "a study run with different parameters"). Never removes a saved
        result."""
        if self._before is None:  # no run began
            return
        new_dirs, new_tasks_dir = self._before
        tasks = self.path / TASKS_DIR
        if tasks.is_dir() and any(tasks.glob("*.npz")):  # never lose a result
            return
        if new_dirs:  # the folder is this run's: all of it goes, then its new (empty) parents
            shutil.rmtree(self.path, ignore_errors=True)
            for d in reversed(new_dirs[:-1]):
                try:
                    d.rmdir()
                except OSError:
                    break
            return
        if self._manifest:
            (self.path / MANIFEST_NAME).unlink(missing_ok=True)
        if new_tasks_dir and tasks.is_dir():
            shutil.rmtree(tasks, ignore_errors=True)
