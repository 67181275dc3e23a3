"""Temporaries of killed runs: named after their owner, removed by the next write to the same
destination only when their owner is gone, never a file or folder someone else made."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time

import pytest

from mapqual.formats.files import atomic
from mapqual.formats.files.atomic import TEMP_MARKER, atomic_dir, atomic_path, atomic_set, write_json


@pytest.fixture
def dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def tagged(pid, host=None) -> str:
    return f"mq{pid}-{host or atomic._HOST}"


def marked_dir(path, pid):
    path.mkdir()
    (path / TEMP_MARKER).write_text(json.dumps({"format": "mapqual-temporary", "pid": pid}))
    (path / "big.bin").write_bytes(b"x" * 5000)
    return path


def test_a_dead_runs_temporaries_go_others_stay(tmp_path, dead_pid, caplog):
    live = os.getpid()
    dead_file = tmp_path / f".res.{tagged(dead_pid)}.abcd1234.part.json"
    live_file = tmp_path / f".res.{tagged(live)}.abcd1234.part.json"
    other_name = tmp_path / f".resx.{tagged(dead_pid)}.abcd1234.part.json"  # another output's
    users = [tmp_path / ".res.abcd1234.part.json", tmp_path / ".res.json.bak", tmp_path / "res.part.json"]
    for p in (dead_file, live_file, other_name, *users):
        p.write_text("{}")
    with caplog.at_level(logging.WARNING, logger="mapqual"):
        write_json(tmp_path / "res.json", {"a": 1})
    assert not dead_file.exists()
    assert live_file.exists() and other_name.exists() and all(p.exists() for p in users)
    assert json.loads((tmp_path / "res.json").read_text()) == {"a": 1}
    (line,) = [r.getMessage() for r in caplog.records]
    assert "removed 1 stale temporary of an interrupted run" in line and dead_file.name in line


def test_folders_need_their_marker(tmp_path, dead_pid):
    stale = marked_dir(tmp_path / f".out.{tagged(dead_pid)}.abcd1234.part", dead_pid)
    unmarked = tmp_path / f".out.{tagged(dead_pid)}.zzzz1234.part"
    unmarked.mkdir()
    (unmarked / "notes.txt").write_text("mine")
    wrong_pid = marked_dir(tmp_path / f".out.{tagged(dead_pid)}.yyyy1234.part", dead_pid + 1)
    with atomic_dir(tmp_path / "out", command="explore") as tmp:
        assert (tmp / TEMP_MARKER).exists()  # while it is written
        (tmp / "a.txt").write_text("a")
    assert not stale.exists() and unmarked.exists() and wrong_pid.exists()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".mapqual-result.json", "a.txt"]


def test_staging_folders_and_another_hosts_by_age(tmp_path, dead_pid):
    stale = marked_dir(tmp_path / f".big.mcap.{tagged(dead_pid)}.abcd1234.set", dead_pid)
    recent = marked_dir(tmp_path / f".big.mcap.{tagged(4242, 'ffffffff')}.abcd1234.set", 4242)
    old = marked_dir(tmp_path / f".big.mcap.{tagged(4243, 'ffffffff')}.abcd1235.set", 4243)
    past = time.time() - atomic.STALE_AGE - 60
    for p in (old, old / TEMP_MARKER, old / "big.bin"):
        os.utime(p, (past, past))
    with atomic_set() as stage:
        stage(tmp_path / "big.mcap").write_bytes(b"bag")
        assert stage.dirs[tmp_path.resolve()][1].name.startswith(f".big.mcap.{tagged(os.getpid())}.")
    assert not stale.exists() and not old.exists() and recent.exists()
    assert (tmp_path / "big.mcap").read_bytes() == b"bag"
    assert sorted(p.name for p in tmp_path.iterdir()) == [recent.name, "big.mcap"]


def test_a_destination_moved_aside_and_never_replaced_is_put_back(tmp_path, dead_pid, caplog):
    (tmp_path / f".map.ot.{tagged(dead_pid)}.old").write_bytes(b"previous map")
    with caplog.at_level(logging.WARNING, logger="mapqual"):
        atomic.remove_stale_temporaries(tmp_path / "map.ot", "map", ".part.ot")
    assert (tmp_path / "map.ot").read_bytes() == b"previous map"
    assert "put back" in caplog.text
    (tmp_path / f".map.ot.{tagged(dead_pid)}.old").write_bytes(b"older map")  # dest exists: leftover
    with atomic_path(tmp_path / "map.ot") as tmp:
        tmp.write_bytes(b"new map")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.ot"]
    assert (tmp_path / "map.ot").read_bytes() == b"new map"
