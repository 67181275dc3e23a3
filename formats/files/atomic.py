"""Atomic outputs: write to a temporary sibling, rename into place only when complete.

Nothing is half-written and nothing already written is lost: if the writer raises, the
temporary is removed and any previous file at the destination is untouched.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from mapqual.core.base.errors import FormatError
from mapqual.core.base.jsonsafe import json_safe  # re-exported: the writers' JSON rule


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _publish_mode(path: Path) -> None:
    """Give a finished temporary the permissions a plain open()/mkdir() would have had
    (mkstemp/mkdtemp create them private, 0600/0700)."""
    base = 0o777 if path.is_dir() else 0o666
    with contextlib.suppress(OSError):
        os.chmod(path, base & ~_umask())


def _swap_in(new: Path, dest: Path) -> None:
    """Replace an existing ``dest`` by ``new``: the old one is moved aside first and put
    back if the final rename fails, so no moment exists where both are lost."""
    backup = dest.with_name(f".{dest.name}.old")
    if backup.exists():
        shutil.rmtree(backup) if backup.is_dir() else backup.unlink()
    os.replace(dest, backup)
    try:
        os.replace(new, dest)
    except BaseException:
        os.replace(backup, dest)
        raise
    shutil.rmtree(backup, ignore_errors=True) if backup.is_dir() else backup.unlink()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary file path next to ``path``; on success rename it to ``path``.

    The temporary keeps the destination's suffix (``suffix`` overrides it) so writers that
    choose a format from the name (open3d, numpy) behave the same.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    sfx = dest.suffix if suffix is None else suffix
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.stem}.", suffix=f".part{sfx}", dir=dest.parent)
    except OSError as err:
        raise FormatError(f"{dest}: cannot write in {dest.parent} ({err.strerror or err})") from None
    os.close(fd)
    os.unlink(tmp)  # let the writer create it (some refuse to overwrite)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        if tmp_path.exists():
            _publish_mode(tmp_path)
        if tmp_path.is_dir() and dest.exists():
            _swap_in(tmp_path, dest)
        else:
            os.replace(tmp_path, dest)
    except BaseException:
        if tmp_path.is_dir():
            shutil.rmtree(tmp_path, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                tmp_path.unlink()
        raise


RESULT_MANIFEST = ".mapqual-result.json"  # in every result folder: what the command wrote there


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def check_result_dir(path: str | os.PathLike, command: str | None = None, inputs: Iterable = ()) -> None:
    """Refuse (FormatError) an output folder whose replacement would lose something: a file,
    or a non-empty folder that is not a mapqual result folder (no `RESULT_MANIFEST`), holds
    entries its manifest does not list (added by someone else), holds one of this run's
    ``inputs``, or (with ``command``) is the result of another command. Commands call it
    before they compute; `atomic_dir` checks again before it replaces."""
    dest = Path(path)
    if not dest.exists():
        return
    if not dest.is_dir():
        raise FormatError(f"{dest}: exists and is not a folder; refusing to replace it (choose another -o)")
    entries = sorted(p.name for p in dest.iterdir())
    if not entries:
        return
    for item in inputs:
        if item is not None and _inside(Path(item), dest):
            raise FormatError(
                f"{item}: an input of this run lies inside the output folder {dest}, which the run "
                "would replace; choose another -o"
            )
    try:
        manifest = json.loads((dest / RESULT_MANIFEST).read_text())
        listed = set(manifest["files"])
    except (OSError, ValueError, KeyError, TypeError):
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise FormatError(
            f"{dest}: exists and is not a mapqual result folder (holds {shown}); refusing to replace "
            "it: choose another -o or empty it"
        ) from None
    recorded = manifest.get("command")
    if recorded is None:  # written before manifests named their command: its provenance's command line does
        line = (
            (manifest.get("provenance") or {}).get("command")
            if isinstance(manifest.get("provenance"), dict)
            else None
        )
        recorded = command if isinstance(line, str) and command in line.split() else None
    if command is not None and recorded != command:
        made_by = f"`mapqual {recorded}`" if isinstance(recorded, str) else "an unnamed command"
        raise FormatError(
            f"{dest}: holds a result of {made_by}, not of {command}; refusing to replace it: choose "
            "another -o"
        )
    extra = [e for e in entries if e != RESULT_MANIFEST and e not in listed]
    if extra:
        shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
        raise FormatError(
            f"{dest}: holds {len(extra)} entr{'y' if len(extra) == 1 else 'ies'} the previous run did "
            f"not write ({shown}); refusing to replace the folder: move them or choose another -o"
        )


@contextlib.contextmanager
def atomic_dir(
    path: str | os.PathLike,
    result: bool = True,
    command: str | None = None,
    inputs: Iterable = (),
    parameters: dict | None = None,
) -> Iterator[Path]:
    """Yield a temporary directory next to ``path``; on success it replaces ``path``.

    For result folders written in one go. With ``result`` (default) an existing ``path`` is
    replaced only if `check_result_dir` (with ``command`` and ``inputs``) allows it, and
    the new folder gets the manifest of its entries (with ``command`` and the provenance of
    ``parameters``); callers with their own rule for what they may replace (world folders)
    pass False. Studies that resume write into their folder directly, one atomic file per
    finished task, instead.
    """
    dest = Path(path)
    inputs = list(inputs)
    if result:
        check_result_dir(dest, command, inputs)
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent))
    except OSError as err:
        raise FormatError(f"{dest}: cannot write in {dest.parent} ({err.strerror or err})") from None
    try:
        yield tmp
        if result:
            check_result_dir(
                dest, command, inputs
            )  # again: the folder may have changed while the command ran
            from mapqual.core.base.provenance import provenance

            names = sorted(p.name for p in tmp.iterdir() if p.name != RESULT_MANIFEST)
            manifest = {"files": names, "command": command, "provenance": provenance(parameters=parameters)}
            (tmp / RESULT_MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        _publish_mode(tmp)
        if dest.exists():
            _swap_in(tmp, dest)
        else:
            os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


class Staging:
    """Where the files of one `atomic_set` are written before they are published: one hidden
    folder per destination folder; ``stage(path)`` returns ``path``'s stand-in in it."""

    def __init__(self) -> None:
        self.dirs: dict[
            Path, tuple[Path, Path]
        ] = {}  # resolved destination folder -> (folder, staging folder)
        self.order: list[tuple[Path, str]] = []  # the paths asked for, in order

    def __call__(self, path: str | os.PathLike) -> Path:
        dest = Path(path)
        dest.parent.mkdir(parents=True, exist_ok=True)
        key = dest.parent.resolve()
        if key not in self.dirs:
            try:
                staging = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".set", dir=dest.parent))
            except OSError as err:
                raise FormatError(f"{dest}: cannot write in {dest.parent} ({err.strerror or err})") from None
            self.dirs[key] = (dest.parent, staging)
        self.order.append((key, dest.name))
        return self.dirs[key][1] / dest.name

    def publish(self) -> list[Path]:
        """Move every staged entry to its place; the paths asked for first are moved last
        (the main output after its side files). Returns the published paths."""
        asked = {(k, n): i for i, (k, n) in enumerate(self.order)}
        entries = [(k, e) for k, (_, stage) in self.dirs.items() for e in stage.iterdir()]
        entries.sort(key=lambda ke: -asked.get((ke[0], ke[1].name), len(asked)))
        done = []
        for key, e in entries:
            target = self.dirs[key][0] / e.name
            if target.exists() and (target.is_dir() or e.is_dir()):
                _swap_in(e, target)
            else:
                os.replace(e, target)
            done.append(target)
        return done


@contextlib.contextmanager
def atomic_set() -> Iterator[Staging]:
    """Write several outputs as a set: nothing of it is published unless all of it was written.

    Yields a `Staging`; write each output (and the files derived from its name, e.g. a
    table's ``.parquet`` beside its ``.csv``) to ``stage(path)``, with the usual writers
    (which may themselves be atomic). When the block ends without error every entry staged
    is moved to its place — files renamed, folders swapped in (`_swap_in`); if the block
    raises, the staging folders are removed and whatever was at the destinations is
    untouched. (The moves themselves are renames in the same folder, done last.)"""
    st = Staging()
    try:
        yield st
        st.publish()
    finally:
        for _, stage in st.dirs.values():
            shutil.rmtree(stage, ignore_errors=True)


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write JSON atomically (indent 2, sorted keys off to keep the author's order). NaN and
    ±inf become ``null``: the file is standard JSON that every parser reads."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n")
