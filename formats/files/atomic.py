"""Atomic outputs: write to a temporary sibling, rename into place only when complete.

Nothing is half-written and nothing already written is lost: if the writer raises, the
temporary is removed and any previous file at the destination is untouched.

A run that is killed outright (SIGKILL, power loss) cannot remove its temporaries, so each
one is named after its owner: ``.NAME.mq<pid>-<host>.XXXXXXXX.part`` (``.set`` for staging
folders, ``.old`` for a destination moved aside while it is replaced), ``<host>`` a short
digest of the host name and process namespace; folders also hold a `TEMP_MARKER` file. The
next write to the same destination removes that destination's temporaries whose owner is
gone (`remove_stale_temporaries`: the pid no longer runs on this host, or, written on another
host, untouched for `STALE_AGE` seconds), puts back a destination that was moved aside and
never replaced, and says so in one log line. Nothing else is ever removed.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging
import os
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from mapqual.core.base import interrupt
from mapqual.core.base.errors import FormatError
from mapqual.core.base.jsonsafe import json_safe  # re-exported: the writers' JSON rule
from mapqual.formats.files.folder_lock import _pid_alive, make_output_folder

_log = logging.getLogger("mapqual.files")

TEMP_MARKER = ".mapqual-temporary"  # in every temporary folder: who owns it
STALE_AGE = 7 * 86400  # a temporary of another host is stale when untouched this long (s)
FULL_DISK = (errno.ENOSPC, errno.EDQUOT)  # "no space left", "disk quota exceeded"


def full_disk_named(
    err: BaseException, dest: str | os.PathLike, tmp: str | os.PathLike | None = None, inside: bool = True
):
    """``err`` or, for a full disk (`FULL_DISK`), the same error naming the file being written:
    a write's OSError carries no file name, and a temporary's hidden name means nothing to the
    user, so the name becomes ``dest`` (a path inside the temporary folder ``tmp``: the same
    path inside ``dest``, or ``dest`` itself without ``inside``, for a folder that is one
    output such as a bag). Callers ``raise full_disk_named(err, ...) from err`` when it differs."""
    if not isinstance(err, OSError) or err.errno not in FULL_DISK:
        return err
    if err.filename is None:
        name = os.fspath(dest)
    else:
        t, name = os.fspath(tmp) if tmp is not None else None, os.fspath(err.filename)
        if t is None or not (name == t or name.startswith(t + os.sep)):
            return err  # already names a file of the user's
        name = os.fspath(dest) + (name[len(t) :] if inside else "")
    return OSError(err.errno, err.strerror or os.strerror(err.errno), name)


@contextlib.contextmanager
def naming_full_disk(
    dest: str | os.PathLike, tmp: str | os.PathLike | None = None, inside: bool = True
) -> Iterator[None]:
    """Re-raise a full disk inside the block as `full_disk_named` (``dest``, ``tmp``, ``inside``)."""
    try:
        yield
    except OSError as err:
        named = full_disk_named(err, dest, tmp, inside)
        if named is err:
            raise
        raise named from err


def _host_tag() -> str:
    """8 hex digits naming this host and pid namespace: pids are compared only within it."""
    try:
        ns = os.readlink("/proc/self/ns/pid")
    except OSError:
        ns = ""
    return hashlib.sha256(f"{socket.gethostname()}\0{ns}".encode()).hexdigest()[:8]


_HOST = _host_tag()


def _owner() -> str:
    return f"mq{os.getpid()}-{_HOST}"


def _pattern(base: str, suffix: str, random_part: bool = True) -> re.Pattern:
    rand = r"\.[a-z0-9_]{8}" if random_part else ""
    return re.compile(rf"\.{re.escape(base)}\.mq(\d+)-([0-9a-f]{{8}}){rand}{re.escape(suffix)}")


def _newest_mtime(path: Path) -> float:
    try:
        newest = path.lstat().st_mtime
        if path.is_dir() and not path.is_symlink():
            for e in os.scandir(path):
                with contextlib.suppress(OSError):
                    newest = max(newest, e.stat(follow_symlinks=False).st_mtime)
    except OSError:
        return time.time()
    return newest


def _owner_gone(path: Path, pid: int, host: str) -> bool:
    if host == _HOST:
        return pid != os.getpid() and not _pid_alive(pid)
    return time.time() - _newest_mtime(path) > STALE_AGE


def _marked(folder: Path, pid: int) -> bool:
    """The folder is a mapqual temporary of ``pid``: its `TEMP_MARKER` says so."""
    try:
        info = json.loads((folder / TEMP_MARKER).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(info, dict) and info.get("format") == "mapqual-temporary" and info.get("pid") == pid


def _size(path: Path) -> int:
    if not path.is_dir() or path.is_symlink():
        with contextlib.suppress(OSError):
            return path.lstat().st_size
        return 0
    total = 0
    for root, _dirs, files in os.walk(path):
        for f in files:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(root, f)).st_size
    return total


def _human(n: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} bytes"  # pragma: no cover


_LISTINGS: dict[str, tuple[float, list[str]]] = {}  # big folders: their owner-tagged names, when read
_BIG_FOLDER, _RELIST_AFTER = 2000, 60.0


def _candidates(folder: Path) -> list[str]:
    """The owner-tagged hidden names in FOLDER. A folder of more than `_BIG_FOLDER` entries (a
    study's tasks/, written into thousands of times) is read again only after `_RELIST_AFTER`
    seconds: a run that died since waits for the next one."""
    key = os.path.abspath(folder)
    cached = _LISTINGS.get(key)
    if cached is not None and time.monotonic() - cached[0] < _RELIST_AFTER:
        return [n for n in cached[1] if os.path.lexists(os.path.join(key, n))]
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    found = sorted(n for n in names if n.startswith(".") and ".mq" in n)
    if len(names) > _BIG_FOLDER:
        _LISTINGS[key] = (time.monotonic(), found)
    else:
        _LISTINGS.pop(key, None)
    return found


def remove_stale_temporaries(dest: str | os.PathLike, base: str | None = None, suffix: str = ".part") -> int:
    """Remove what interrupted runs left for ``dest``: temporaries named
    ``.BASE.mq<pid>-<host>.XXXXXXXX SUFFIX`` (``BASE`` defaults to ``dest``'s name; folders
    only with their `TEMP_MARKER`) and ``.NAME.mq<pid>-<host>.old`` (``dest`` moved aside
    while being replaced: put back when ``dest`` is missing, else removed), whose owner is gone
    (see the module docstring). Logs one line when it removed or restored anything; returns
    how many entries it handled. Errors (an unreadable folder) are ignored: this is tidying."""
    dest = Path(dest)
    base = dest.name if base is None else base
    temp, backup = _pattern(base, suffix), _pattern(dest.name, ".old", random_part=False)
    removed: list[tuple[Path, int]] = []
    restored = None
    entries = _candidates(dest.parent)
    for name in entries:
        path = dest.parent / name
        m, b = temp.fullmatch(name), backup.fullmatch(name)
        hit = m or b
        if not hit:
            continue
        pid, host = int(hit.group(1)), hit.group(2)
        if not _owner_gone(path, pid, host):
            continue
        is_dir = path.is_dir() and not path.is_symlink()
        try:
            if b and not dest.exists() and not dest.is_symlink():
                os.replace(path, dest)  # the previous result, never replaced: it is the result again
                restored = name
                continue
            if m and is_dir and not _marked(path, pid):
                continue  # not recognisably a mapqual temporary
            size = _size(path)
            shutil.rmtree(path) if is_dir else path.unlink()
        except OSError:
            continue
        removed.append((path, size))
    if removed:
        n = len(removed)
        names = ", ".join(p.name for p, _ in removed[:3]) + (", ..." if n > 3 else "")
        _log.warning(
            "%s: removed %d stale temporar%s of an interrupted run (%s): %s",
            dest.parent,
            n,
            "y" if n == 1 else "ies",
            _human(sum(s for _, s in removed)),
            names,
        )
    if restored:
        _log.warning("%s: put back from %s, left there by an interrupted run", dest, restored)
    return len(removed) + bool(restored)


def make_temp_file(dest: str | os.PathLike, base: str, suffix: str) -> tuple[int, Path]:
    """``mkstemp`` beside ``dest`` named ``.BASE.mq<pid>-<host>.XXXXXXXX SUFFIX``, after
    removing the stale ones of that name; returns (fd, path). FormatError names ``dest``."""
    dest = Path(dest)
    remove_stale_temporaries(dest, base, suffix)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{base}.{_owner()}.", suffix=suffix, dir=dest.parent)
    except OSError as err:
        raise FormatError(f"{dest}: cannot write in {dest.parent} ({err.strerror or err})") from None
    return fd, Path(tmp)


def make_temp_dir(dest: str | os.PathLike, suffix: str = ".part") -> Path:
    """``mkdtemp`` beside ``dest`` named ``.NAME.mq<pid>-<host>.XXXXXXXX SUFFIX`` holding
    its `TEMP_MARKER`, after removing the stale ones of that name. FormatError names ``dest``."""
    dest = Path(dest)
    remove_stale_temporaries(dest, dest.name, suffix)
    tmp = None
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.{_owner()}.", suffix=suffix, dir=dest.parent))
        marker = {"format": "mapqual-temporary", "pid": os.getpid(), "host": socket.gethostname()}
        marker.update(output=dest.name, started=time.strftime("%Y-%m-%d %H:%M:%S"))
        (tmp / TEMP_MARKER).write_text(json.dumps(marker) + "\n")
    except OSError as err:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise FormatError(f"{dest}: cannot write in {dest.parent} ({err.strerror or err})") from None
    return tmp


def _drop_marker(folder: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        (folder / TEMP_MARKER).unlink()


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
    backup = dest.with_name(f".{dest.name}.{_owner()}.old")  # its owner named: see remove_stale_temporaries
    if backup.exists() or backup.is_symlink():
        shutil.rmtree(backup) if backup.is_dir() and not backup.is_symlink() else backup.unlink()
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
    make_output_folder(dest.parent)
    sfx = dest.suffix if suffix is None else suffix
    fd, tmp = make_temp_file(dest, dest.stem, f".part{sfx}")  # after removing what a killed run left
    os.close(fd)
    os.unlink(tmp)  # let the writer create it (some refuse to overwrite)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        interrupt.check()  # a Ctrl-C swallowed while this was written: publish nothing
        if tmp_path.exists():
            _publish_mode(tmp_path)
        if tmp_path.is_dir() and dest.exists():
            _swap_in(tmp_path, dest)
        else:
            os.replace(tmp_path, dest)
    except BaseException as err:
        if tmp_path.is_dir():
            shutil.rmtree(tmp_path, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                tmp_path.unlink()
        named = full_disk_named(err, dest, tmp_path)
        if named is not err:
            raise named from err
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
    make_output_folder(dest.parent)
    tmp = make_temp_dir(dest, ".part")
    try:
        yield tmp
        interrupt.check()  # a Ctrl-C swallowed while this was written: publish nothing
        _drop_marker(tmp)  # complete: no longer a temporary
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
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        named = full_disk_named(err, dest, tmp)
        if named is not err:
            raise named from err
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
        make_output_folder(dest.parent)
        key = dest.parent.resolve()
        if key not in self.dirs:
            self.dirs[key] = (dest.parent, make_temp_dir(dest, ".set"))
        else:  # the staging folder is named after the first output: a killed run's, after any of them
            remove_stale_temporaries(dest, dest.name, ".set")
        self.order.append((key, dest.name))
        return self.dirs[key][1] / dest.name

    def publish(self) -> list[Path]:
        """Move every staged entry to its place; the paths asked for first are moved last
        (the main output after its side files). Returns the published paths."""
        asked = {(k, n): i for i, (k, n) in enumerate(self.order)}
        entries = [
            (k, e) for k, (_, stage) in self.dirs.items() for e in stage.iterdir() if e.name != TEMP_MARKER
        ]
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
        interrupt.check()  # a Ctrl-C swallowed while these were written: publish nothing
        st.publish()
    except OSError as err:  # a full disk names the staged file (the last one asked for, if no name)
        named = err
        for folder, stage in st.dirs.values():
            named = full_disk_named(err, folder, stage) if err.filename is not None else named
            if named is not err:
                break
        if named is err and err.filename is None and st.order:
            key, name = st.order[-1]
            named = full_disk_named(err, st.dirs[key][0] / name)
        if named is not err:
            raise named from err
        raise
    finally:
        for _, stage in st.dirs.values():
            shutil.rmtree(stage, ignore_errors=True)


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write JSON atomically (indent 2, sorted keys off to keep the author's order). NaN and
    ±inf become ``null``: the file is standard JSON that every parser reads."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n")
