"""An exclusive lock on an output folder, held while a long command writes into it.

A command that owns a folder for a while (a study: `mapqual.formats.products.study_folder`)
takes ``FolderLock(folder)`` before it reads what the folder holds and keeps it until it ends.
A second mapqual run into the same folder then fails at once with one line naming the run
that holds it (pid, host, command and start time, read from the lock file) instead of
interleaving its files with the first one's.

The lock is ``fcntl.flock`` (exclusive, non-blocking) on ``FOLDER/.mapqual.lock``. The
operating system releases it when the process ends, however it ends (exception, Ctrl-C,
SIGKILL, a crash), so a lock file left behind never blocks a rerun; `release` removes the
file. flock locks an open file, not a process: two runs in one process (threads, or the
Python API called twice) exclude each other too. On a network file system the lock is as
good as the server's locking (NFSv4 and current Linux NFS clients: across machines).

Without ``fcntl`` (Windows) the lock file is created exclusively (``O_CREAT | O_EXCL``) and
holds the owner's pid: a lock file of a process of this host that no longer runs is stale and
taken over, one written on another host is trusted (delete it by hand if that run is gone).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import sys
import time
from pathlib import Path

from mapqual.core.base.errors import ConfigError, MapqualError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

LOCK_NAME = ".mapqual.lock"
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def _holder() -> bytes:
    """What the lock file says about the run holding it."""
    command = " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv and sys.argv[0] else "python"
    return json.dumps(
        {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": command,
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
    ).encode()


def _parse(text: bytes) -> dict:
    try:
        info = json.loads(text.decode("utf-8", "replace"))
    except ValueError:
        return {}
    return info if isinstance(info, dict) else {}


def describe_holder(text: bytes) -> str:
    """``pid 123 on HOST, 'mapqual degrade-study ...', since T`` from a lock file's content."""
    info = _parse(text)
    if not info.get("pid"):
        return "pid unknown"
    command = str(info.get("command", "?"))
    if len(command) > 80:
        command = command[:77] + "..."
    parts = [f"pid {info['pid']}"]
    if info.get("host") and info["host"] != socket.gethostname():
        parts[0] += f" on {info['host']}"
    parts.append(f"'{command}'")
    if info.get("started"):
        parts.append(f"since {info['started']}")
    return ", ".join(parts)


def _pid_alive(pid: int) -> bool:
    if os.name == "nt":  # pragma: no cover - Windows
        import ctypes

        kernel32 = ctypes.windll.kernel32  # type: ignore[attr-defined]
        handle = kernel32.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return False
        code = ctypes.c_ulong()
        ok = kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        kernel32.CloseHandle(handle)
        return bool(ok) and code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class FolderLock:
    """The exclusive lock of one output folder (which must exist when `acquire` is called).

    ``error`` is the `MapqualError` subclass raised when the folder is in use (the caller's
    kind of error, e.g. ``StudyError``); ``option`` the flag that chooses another folder;
    ``lock_file`` another place for the lock file (beside a folder the command replaces as a
    whole, e.g. the demo's). Usable as a context manager."""

    def __init__(
        self,
        folder: str | os.PathLike,
        *,
        error: type[MapqualError] = ConfigError,
        option: str = "-o",
        lock_file: str | os.PathLike | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME if lock_file is None else Path(lock_file)
        self._error = error
        self._option = option
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> FolderLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def _busy(self, text: bytes):
        raise self._error(
            f"{self.folder}: in use by another mapqual run ({describe_holder(text)}); wait for it to end "
            f"or choose another {self._option}"
        )

    def _open(self, flags: int) -> int:
        try:
            return os.open(self.path, flags | _NOFOLLOW, 0o644)
        except FileExistsError:
            raise
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise self._error(
                    f"{self.path}: is a symbolic link; delete it or choose another {self._option}"
                ) from None
            raise self._error(
                f"{self.path}: cannot create the folder's lock file ({err.strerror or err}); "
                f"choose another {self._option}"
            ) from None

    def acquire(self) -> None:
        """Take the lock, or raise ``error`` at once naming the run that holds it. Taking a
        lock this object already holds does nothing."""
        if self._fd is not None:
            return
        if fcntl is None:
            self._acquire_exclusive_file()
            return
        for _ in range(10):
            fd = self._open(os.O_RDWR | os.O_CREAT)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                text = os.pread(fd, 4096, 0)
                os.close(fd)
                if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    self._busy(text)
                raise self._error(f"{self.path}: cannot lock ({err.strerror or err})") from None
            # the holder may have released (and removed) the file between our open and flock:
            # then this lock is on a file nobody else sees, and the current one is tried again
            try:
                current = os.stat(self.path, follow_symlinks=False)
                same = os.path.samestat(os.fstat(fd), current)
            except OSError:
                same = False
            if not same:
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.pwrite(fd, _holder(), 0)
            self._fd = fd
            return
        self._busy(b"")  # pragma: no cover - ten lost races in a row

    def _acquire_exclusive_file(self) -> None:
        for _ in range(3):
            try:
                fd = self._open(os.O_RDWR | os.O_CREAT | os.O_EXCL)
            except FileExistsError:
                try:
                    text = self.path.read_bytes()
                except OSError:
                    continue
                info = _parse(text)
                pid = info.get("pid")
                local = info.get("host") in (None, socket.gethostname())
                if isinstance(pid, int) and local and not _pid_alive(pid):  # stale: its run is gone
                    with contextlib.suppress(OSError):
                        if self.path.read_bytes() == text:
                            self.path.unlink()
                    continue
                self._busy(text)
            os.write(fd, _holder())
            self._fd = fd
            return
        self._busy(b"")

    def release(self) -> None:
        """Give the lock back and remove the lock file (nothing if not held)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        if fcntl is None:  # Windows: an open file cannot be removed
            os.close(fd)
            with contextlib.suppress(OSError):
                self.path.unlink()
            return
        try:
            # removed while still locked: a run waiting on this file retries on a new one
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path, follow_symlinks=False))
            except OSError:
                same = False
            if same:
                with contextlib.suppress(OSError):
                    self.path.unlink()
        finally:
            os.close(fd)  # releases the flock


_made_folders: list[Path] = []  # the folders `make_output_folder` made in this process, in order


def make_output_folder(folder: str | os.PathLike) -> None:
    """``folder.mkdir(parents=True, exist_ok=True)`` for an output, remembering the folders it
    made: when the command then fails, `remove_made_folders` removes those still empty, so a
    refused run leaves nothing behind, not even its output's folder."""
    folder = Path(folder)
    missing = []
    p = folder.absolute()
    while not os.path.lexists(p) and p != p.parent:
        missing.append(p)
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    _made_folders.extend(reversed(missing))


def remove_made_folders() -> list[Path]:
    """Remove the folders `make_output_folder` made that are still empty (deepest first), and
    forget them all; the command-line entry point calls it when a command fails."""
    removed = []
    for p in reversed(_made_folders):
        with contextlib.suppress(OSError):  # not empty (an output, a file of another run), or gone
            p.rmdir()
            removed.append(p)
    _made_folders.clear()
    return removed


def forget_made_folders() -> None:
    """Forget the folders made so far (the command succeeded: they hold its outputs)."""
    _made_folders.clear()


def lock_beside(
    output: str | os.PathLike, *, error: type[MapqualError] = ConfigError, option: str = "-o"
) -> FolderLock:
    """The lock of an output a command replaces as a whole (a result folder written by
    `mapqual.formats.files.atomic.atomic_dir`, a bag): ``.NAME.lock`` beside ``NAME``, so it
    works before the output exists and survives its replacement. Creates the output's parent
    folders (where the output goes anyway); not yet acquired."""
    dest = Path(output).resolve()
    try:
        make_output_folder(dest.parent)
    except OSError as err:
        raise error(
            f"{dest.parent}: cannot create the output's folder ({err.strerror or err}); "
            f"choose another {option}"
        ) from None
    return FolderLock(output, error=error, option=option, lock_file=dest.parent / f".{dest.name}.lock")
