"""The output-folder lock: one run at a time, released by the OS when its process dies."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from mapqual.core.base.errors import ConfigError, StudyError
from mapqual.formats.files import folder_lock
from mapqual.formats.files.folder_lock import LOCK_NAME, FolderLock, describe_holder

HOLD = """
import sys, time
from mapqual.formats.files.folder_lock import FolderLock
lock = FolderLock(sys.argv[1])
lock.acquire()
print("held", flush=True)
time.sleep(60)
"""


def test_a_second_lock_on_the_folder_fails_at_once_naming_the_first(tmp_path):
    first = FolderLock(tmp_path)
    first.acquire()
    info = json.loads((tmp_path / LOCK_NAME).read_text())
    assert info["pid"] == os.getpid() and info["command"]
    t0 = time.monotonic()
    where = re.escape(str(tmp_path))
    with pytest.raises(StudyError, match=rf"^{where}: in use by another mapqual run \(pid {os.getpid()}, '"):
        FolderLock(tmp_path, error=StudyError).acquire()  # another open file: excluded in one process too
    assert time.monotonic() - t0 < 1.0  # non-blocking
    first.acquire()  # taking a lock one holds does nothing
    first.release()
    assert not (tmp_path / LOCK_NAME).exists()  # released: the file goes
    with FolderLock(tmp_path) as again:  # free again
        assert again.held
    assert not again.held and not (tmp_path / LOCK_NAME).exists()


def test_a_lock_file_left_by_a_killed_run_does_not_block(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(
            ConfigError, match=rf"in use by another mapqual run \(pid {proc.pid}, .*choose another -o"
        ):
            FolderLock(tmp_path).acquire()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert (tmp_path / LOCK_NAME).exists()  # SIGKILL: no cleanup ran, but the OS dropped the lock
    lock = FolderLock(tmp_path)
    lock.acquire()
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    lock.release()


def test_a_symlinked_lock_file_is_refused(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / LOCK_NAME).symlink_to(elsewhere)
    with pytest.raises(ConfigError, match=r"\.mapqual\.lock: is a symbolic link"):
        FolderLock(folder).acquire()
    assert not elsewhere.exists()  # nothing created through the link


def test_describe_holder():
    text = json.dumps(
        {"pid": 12, "host": "far-away-node", "command": "mapqual x " + "y" * 200, "started": "T"}
    )
    described = describe_holder(text.encode())
    assert described.startswith("pid 12 on far-away-node, 'mapqual x yyy") and described.endswith(
        "...', since T"
    )
    assert describe_holder(b"") == "pid unknown"  # a lock file being written, or not mapqual's


def test_without_fcntl_an_exclusive_lock_file_with_a_stale_pid_check(tmp_path, monkeypatch):
    monkeypatch.setattr(folder_lock, "fcntl", None)
    first = FolderLock(tmp_path)
    first.acquire()
    with pytest.raises(ConfigError, match=rf"in use by another mapqual run \(pid {os.getpid()}"):
        FolderLock(tmp_path).acquire()
    first.release()
    assert not (tmp_path / LOCK_NAME).exists()
    # a lock file of a process that has ended is stale: taken over
    proc = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    dead = int(proc.stdout)
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": dead, "command": "mapqual gone"}))
    lock = FolderLock(tmp_path)
    lock.acquire()
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    lock.release()


def test_a_failed_run_removes_only_the_empty_folders_it_made(tmp_path):
    from mapqual.formats.files.folder_lock import forget_made_folders, make_output_folder, remove_made_folders

    (tmp_path / "had").mkdir()
    make_output_folder(tmp_path / "had" / "a" / "b")  # makes a and a/b, not had
    make_output_folder(tmp_path / "c")
    make_output_folder(tmp_path / "d")
    (tmp_path / "d" / "result.csv").write_text("x")  # an output written before the failure
    assert remove_made_folders() == [tmp_path / "c", tmp_path / "had" / "a" / "b", tmp_path / "had" / "a"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "had"]
    assert not any((tmp_path / "had").iterdir())
    assert remove_made_folders() == []  # forgotten once removed
    make_output_folder(tmp_path / "e")
    forget_made_folders()  # the run succeeded: its folders stay
    assert remove_made_folders() == [] and (tmp_path / "e").is_dir()
