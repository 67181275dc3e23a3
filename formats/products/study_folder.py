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

One run at a time: a run holds the folder's lock (`mapqual.formats.files.folder_lock`,
``OUT/.mapqual.lock``) from `StudyFolder.check` (or, for a new folder, `StudyFolder.start`)
until `StudyFolder.finish`; a second run into the folder fails at once naming the first.
A resume trusts only the task files that record this study's digest and their own task id
(`StudyFolder.saved`): a file copied from another study is recomputed and replaced.
Symbolic links inside the folder (``tasks/``, ``study.json``, a task file) are refused, so
a study never writes outside its folder; ``OUT`` itself may be a link to a folder, which is
followed (and logged).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import StudyError
from mapqual.core.runner import MANIFEST_FORMAT, TaskOutput
from mapqual.formats.files.atomic import atomic_path, write_json
from mapqual.formats.files.folder_lock import LOCK_NAME, FolderLock

MANIFEST_NAME = "study.json"
TASKS_DIR = "tasks"
_log = logging.getLogger(__name__)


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


def _unreadable(path: Path, err: BaseException) -> StudyError:
    return StudyError(f"{path}: unreadable task result ({err}); delete it and rerun to recompute it")


def task_key(out_dir: str | os.PathLike, task_id: str) -> tuple[str | None, str | None]:
    """The task id and study digest a saved task file records (read from its ``__meta__``
    only); a `StudyError` if it is damaged."""
    path = task_path(out_dir, task_id)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
    except Exception as err:  # zip/EOF/JSON/key errors: a damaged file
        raise _unreadable(path, err) from err
    if not isinstance(meta, dict):
        raise _unreadable(path, ValueError("__meta__ is not a JSON object"))
    return meta.get("task_id"), meta.get("study_digest")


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
        raise _unreadable(path, err) from err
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
        self._lock = FolderLock(self.path, error=StudyError)

    def __repr__(self) -> str:
        return f"StudyFolder({self.name!r})"

    def task_path(self, task_id: str) -> Path:
        return task_path(self.path, task_id)

    def check(self) -> None:
        """A study goes into a new or empty folder, or one holding a study (its manifest): any
        other folder — a result of another command, an input's folder, the user's files — is
        refused before anything is written. A run begins with this check: `undo` restores
        the folder as it is now. An existing folder is locked here (a new one by `start`),
        so what `read_manifest` and `saved` then see stays this run's until `finish`; a
        folder another run holds is refused at once."""
        out = self.path
        if out.is_symlink():
            target = Path(os.path.realpath(out))
            if not target.is_dir():
                raise StudyError(
                    f"{out}: is a symbolic link to {target}, which is not a folder; create that folder "
                    "or choose another -o"
                )
            _log.info("%s: a symbolic link; the study is kept in %s", out, target)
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
        entries = self._entries()
        if entries and MANIFEST_NAME not in entries:
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise StudyError(
                f"{out}: exists and holds no study (it holds {shown}); a study needs a new or empty folder, "
                "or its own folder to resume: choose another -o"
            )
        self._refuse_links()
        self._lock.acquire()

    def _entries(self) -> list[str]:
        """The folder's entries, but the lock file (one left by a killed run is harmless)."""
        return sorted(p.name for p in self.path.iterdir() if p.name != LOCK_NAME)

    def _refuse_links(self) -> None:
        """A study writes only inside its folder: no symbolic link in it is followed."""
        out = self.path
        for name in (MANIFEST_NAME, TASKS_DIR):
            if (out / name).is_symlink():
                raise StudyError(
                    f"{out / name}: is a symbolic link (to {os.readlink(out / name)}); a study keeps its "
                    "files inside its own folder: replace the link by the real file or folder, or choose "
                    "another -o"
                )
        tasks = out / TASKS_DIR
        if tasks.is_dir():
            with os.scandir(tasks) as it:
                for entry in it:
                    if entry.is_symlink():
                        raise StudyError(
                            f"{entry.path}: is a symbolic link; a study keeps its task files inside its own "
                            "folder: delete the link (the task is recomputed) or choose another -o"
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

    def saved(self, task_ids: Iterable[str], digest: str) -> dict[str, bool]:
        """For every id among ``task_ids`` whose result file exists: whether it is this
        study's (its ``__meta__`` records ``digest`` and that task id). A file of another
        study (copied in, or left by a run into the wrong folder) is False: the runner
        recomputes it. A damaged file is a `StudyError` naming it."""
        held: dict[str, bool] = {}
        for i in task_ids:
            if self.task_path(i).exists():
                held[i] = task_key(self.path, i) == (i, digest)
        return held

    def start(self, manifest: dict | None) -> None:
        """Before the first result: write ``manifest`` if given (a new study), and the
        ``tasks/`` folder. A folder that was new at `check` is created and locked here; if
        another run has begun a study in it meanwhile, this run is refused."""
        out = self.path
        if not self._lock.held:
            out.mkdir(parents=True, exist_ok=True)
            self._lock.acquire()
            if manifest is not None and self._entries():
                self._lock.release()  # so that `undo` leaves the other run's study alone
                raise StudyError(
                    f"{out}: another mapqual run began a study here while this one was starting; rerun "
                    "to resume it, or choose another -o"
                )
        if manifest is not None:
            write_json(out / MANIFEST_NAME, manifest)
            self._manifest = True
        (out / TASKS_DIR).mkdir(parents=True, exist_ok=True)

    def save(self, task_id: str, output: TaskOutput, digest: str) -> None:
        save_task(self.path, task_id, output, digest)

    def load(self, task_id: str) -> TaskOutput:
        return load_task(self.path, task_id)

    def finish(self) -> None:
        """The run ended (however it ended): release the folder's lock."""
        self._lock.release()

    def undo(self) -> None:
        """Remove what this run created since `check` (the folder if it was new, else the
        ``study.json`` and ``tasks/`` it added), so that a run failing before any task is
        saved leaves the folder as it found it (a corrected rerun then starts afresh instead
        of being refused as "a study run with different parameters"). Never removes a saved
        result."""
        if self._before is None or not self._lock.held:  # no run began, or another run holds the folder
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
