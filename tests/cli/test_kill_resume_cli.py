"""Kill and rerun: build-map, simulate, degrade-study, explore and demo started in a subprocess on small
inputs, SIGKILLed (or interrupted) at a few points, then rerun. The rerun's result must equal
an uninterrupted run's (map bytes, bag bytes, study table), and no temporary of the killed run
may be left (`mapqual.formats.files.atomic.remove_stale_temporaries` removes them)."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import run_cli

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.base.scan import Scan
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual.formats.recordings.scanlog import write_scanlog
from mapqual_cli import main as cli_main

pytestmark = pytest.mark.skipif(os.name != "posix", reason="SIGKILL and fork semantics: POSIX only")


def start(args, cwd=None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mapqual_cli.main", "-q", *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
    )


def kill_when(proc: subprocess.Popen, ready, sig=signal.SIGKILL, timeout: float = 60.0) -> bool:
    """Send ``sig`` as soon as ``ready()`` holds; False when the run ended first."""
    deadline = time.monotonic() + timeout
    try:
        while proc.poll() is None:
            if ready():
                proc.send_signal(sig)
                proc.wait(timeout=60)
                return True
            assert time.monotonic() < deadline, "the run never reached the kill point"
            time.sleep(0.002)
        return False
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def after(seconds: float):
    t_end = time.monotonic() + seconds
    return lambda: time.monotonic() > t_end


def temporaries(folder: Path) -> list[str]:
    """Every mapqual temporary under ``folder`` (and beside it): owner-tagged names, staging
    folders, moved-aside destinations, lock files."""
    found = []
    for root in (folder, folder.parent):
        for p in root.rglob(".*") if root == folder else root.glob(".*"):
            n = p.name
            if ".mq" in n or n.endswith((".part", ".set", ".old", ".previous", ".lock")) or ".part." in n:
                found.append(str(p.relative_to(folder.parent)))
    return sorted(found)


def logged(caplog) -> str:
    """The warnings logged so far (the in-process rerun's), then forgotten."""
    text = " ".join(r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING)
    caplog.clear()
    return text


def hidden_in(folder: Path, marker: str):
    return lambda: folder.is_dir() and any(marker in n for n in os.listdir(folder))


def run(args, capsys) -> tuple[int, str]:
    """(exit code, stderr with its line wrapping undone) of ``mapqual -q ARGS`` in this process."""
    code, _, err = run_cli(args, capsys)
    return code, " ".join(err.split())


# ---------------------------------------------------------------------------------- build-map
@pytest.fixture
def scanlog(tmp_path):
    rng = np.random.default_rng(1)
    scans = []
    for i in range(6):
        o = np.array([0.3 * i, -0.2 * i, 1.0])
        d = rng.normal(size=(8000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = (o + d * rng.uniform(0.5, 6.0, (8000, 1))).astype(np.float32)
        scans.append(Scan(i * 100_000_000, o, [0, 0, 0, 1], p))
    return write_scanlog(tmp_path / "in" / "run.mcap", scans)


def tree_bytes(path: Path) -> tuple[list[bytes], bytes]:
    """An OctoMap file without its provenance comment (it names the time and command)."""
    head, data = path.read_bytes().split(b"\ndata\n", 1)
    return [ln for ln in head.splitlines() if not ln.startswith(b"# mapqual-provenance")], data


def test_build_map_killed_then_rerun(tmp_path, scanlog, capsys, caplog):
    args = ["build-map", scanlog, "--res", "0.1", "--max-range", "6"]
    ref = tmp_path / "ref" / "map.ot"
    assert run([*args, "-o", ref], capsys)[0] == 0
    out = tmp_path / "out" / "map.ot"
    out.parent.mkdir()
    killed_in_staging = 0
    left: list[str] = []
    for point in (after(1.0), hidden_in(out.parent, ".map.ot.mq")):  # mapping; writing in its staging
        proc = start([*args, "-o", out])
        if kill_when(proc, point):
            assert proc.returncode == -signal.SIGKILL
            left = temporaries(out.parent)
            killed_in_staging += bool(left)
            # nothing published by a killed run, unless the kill landed after its atomic publish
            # (a fast machine can finish mapping within the first point): then it is complete
            assert not out.exists() or tree_bytes(out) == tree_bytes(ref)
        code, err = run([*args, "-o", out], capsys)
        assert code == 0, err
        if left:
            assert "removed 1 stale temporary of an interrupted run" in logged(caplog), err
        assert tree_bytes(out) == tree_bytes(ref)
        assert temporaries(out.parent) == [], temporaries(out.parent)
        out.unlink()
    assert killed_in_staging, "no run was killed while writing its map"


# ----------------------------------------------------------------------------------- simulate
@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("w") / "rects"
    code = 0
    try:
        cli_main.main(
            ["-q", "gen-world", "--asset", "rect", "--count", "3", "--size", "20", "--seed", "1"]
            + [
                "-o",
                str(out),
            ]
        )
    except SystemExit as exc:
        code = exc.code
    assert code == 0
    return out


def test_simulate_killed_then_rerun(tmp_path, world_dir, capsys, caplog):
    args = ["simulate", "--world", world_dir, "--stops", "6", "--scans-per-stop", "2", "--seed", "9"]
    ref = tmp_path / "ref" / "run.mcap"
    assert run([*args, "-o", ref], capsys)[0] == 0
    out = tmp_path / "out" / "run.mcap"  # the same name: a ROS 2 bag records it
    out.parent.mkdir()
    proc = start([*args, "-o", out])
    assert kill_when(proc, hidden_in(out.parent, ".run.mcap.mq")), (
        "simulate ended before its staging appeared"
    )
    assert temporaries(out.parent) and not out.exists()
    code, err = run([*args, "-o", out], capsys)
    assert code == 0 and "stale temporar" in logged(caplog), err
    assert out.read_bytes() == ref.read_bytes()
    assert temporaries(out.parent) == []


# ------------------------------------------------------------------------------ degrade-study
def study_table(folder: Path) -> dict:
    import pyarrow.parquet as pq

    return pq.read_table(folder / "metrics.parquet").to_pydict()


def test_degrade_study_killed_then_resumed(tmp_path, capsys):
    ref_path = tmp_path / "rect_a.npz"
    rng = np.random.default_rng(1)
    v = np.zeros((8, 8, 8), np.float32)
    v[:, :, 0] = 1
    v[rng.random(v.shape) < 0.04] = 1
    save_grid_npz(VoxelGrid(v, 0.1, np.full(3, KEY_OFFSET), kind="binary", metadata={}), ref_path)
    args = ["degrade-study", "-r", ref_path, "--serial", "--samples", "4", "--iterations", "12"]
    args += ["--cuboid", "0.4", "--models", "occ,free,shift", "--seed", "3", "--no-plots"]
    fresh = tmp_path / "fresh"
    assert run([*args, "-o", fresh], capsys)[0] == 0
    out = tmp_path / "study"
    tasks = out / "tasks"

    def some_tasks(n):
        return lambda: tasks.is_dir() and sum(not e.startswith(".") for e in os.listdir(tasks)) >= n

    kills = 0
    for point in (some_tasks(2), hidden_in(tasks, ".mq")):  # between tasks; while one is written
        proc = start([*args, "-o", out])
        if kill_when(proc, point):
            kills += 1
            assert proc.returncode == -signal.SIGKILL and not (out / "metrics.parquet").exists()
        code, err = run([*args, "-o", out], capsys)
        assert code == 0, err
        assert study_table(out) == study_table(fresh)
        assert [t for t in temporaries(out) if "study" in t] == [], temporaries(out)
        shutil.rmtree(out)
    assert kills, "no run was killed"


# ----------------------------------------------------------------------------------------- demo
def fake_previous_demo(folder: Path) -> dict[str, bytes]:
    """A finished demo as check_output_folder and recover_previous see it."""
    folder.mkdir(parents=True)
    (folder / "map").mkdir()
    (folder / "map" / "map.npz").write_bytes(b"the previous map")
    manifest = {
        "format": "mapqual-demo",
        "steps": [{"name": "map", "status": "done"}],
        "files": ["demo.json", "map"],
    }
    (folder / "demo.json").write_text(json.dumps(manifest))
    return snapshot(folder)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def demo_started(dest: Path):
    """The demo set the previous one aside and its first step wrote something."""
    backup = dest.with_name(f".{dest.name}.previous")
    return lambda: backup.is_dir() and dest.is_dir() and any(dest.iterdir())


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_demo_interrupted_keeps_the_previous_demo(tmp_path, sig, code):
    dest = tmp_path / "demo"
    before = fake_previous_demo(dest)
    proc = start(["demo", "--quick", "-o", dest])
    assert kill_when(proc, demo_started(dest), sig=sig), "the demo ended before it was interrupted"
    err = proc.stderr.read()
    assert proc.returncode == code and "internal error" not in err, err
    assert snapshot(dest) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]  # no .demo.previous, lock or temporary


def test_demo_killed_then_recovered_even_with_force(tmp_path, capsys, monkeypatch):
    dest = tmp_path / "demo"
    before = fake_previous_demo(dest)
    proc = start(["demo", "--quick", "-o", dest])
    assert kill_when(proc, demo_started(dest)), "the demo ended before it was killed"
    assert (tmp_path / ".demo.previous").is_dir() and snapshot(dest) != before  # hidden; half-written

    import mapqual_cli.commands.demo as demo_cmd

    def interrupted(group, argv):
        raise KeyboardInterrupt

    monkeypatch.setattr(demo_cmd, "run_cli", interrupted)
    code, err = run(["demo", "--quick", "--force", "-o", dest], capsys)  # recovered first, then interrupted
    assert code == 130, err
    assert snapshot(dest) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]

    (tmp_path / ".demo.previous").mkdir()  # killed while deleting the previous one after a finished run
    (tmp_path / ".demo.previous" / "leftover").write_text("x")
    monkeypatch.setattr(demo_cmd, "_demo", lambda *a: None)
    code, err = run(["demo", "--quick", "-o", dest], capsys)
    assert code == 0 and "removed .demo.previous" in err, err
    assert snapshot(dest) == before and sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


# ------------------------------------------------------------------------------------ explore
EXPLORE_FILES = ("steps.csv", "stops.txt", "trajectory.tum", "trajectory_mapping.tum", "map.ot", "stats.npz")


def explore_result(folder: Path) -> dict:
    """What an explore run decided and mapped: its tables without the timing columns (wall
    seconds differ run to run), the map without its provenance comment, the statistics arrays."""
    from mapqual.formats.products.study_table import read_table_csv

    steps, _ = read_table_csv(folder / "steps.csv")
    out: dict = {"steps": {k: list(v) for k, v in steps.items() if not k.endswith("_seconds")}}
    out["map.ot"] = tree_bytes(folder / "map.ot")
    with np.load(folder / "stats.npz") as z:
        out["stats"] = {k: z[k].tobytes() for k in z.files if k != "meta"}
    for name in ("stops.txt", "trajectory.tum", "trajectory_mapping.tum"):
        out[name] = [ln for ln in (folder / name).read_text().splitlines() if not ln.startswith("#")]
    return out


def test_explore_killed_then_rerun(tmp_path, world_dir, capsys, caplog):
    """explore keeps its whole run in memory and publishes its folder at the end (atomic_dir):
    it does not resume, so a rerun starts over; it must equal an uninterrupted run and remove
    what the killed one left (its lock file, its staging folder)."""
    args = ["explore", "--world", world_dir, "--seed", "2", "--res", "0.2", "--scans-per-stop", "1"]
    args += ["--max-goals", "2", "--discovered", "0.99", "--sensor", "vlp-16"]
    ref = tmp_path / "ref" / "run"
    assert run([*args, "-o", ref], capsys)[0] == 0
    expected = explore_result(ref)
    assert len(expected["steps"]["stop"]) == 3  # two goals: the planner ran, the map grew
    out = tmp_path / "out" / "run"
    out.parent.mkdir()
    lock = out.parent / ".run.lock"

    def exploring():  # the lock is taken when the work starts; the loop takes seconds after it
        started: list[float] = []

        def ready() -> bool:
            if not started and lock.exists():
                started.append(time.monotonic())
            return bool(started) and time.monotonic() - started[0] > 0.5

        return ready

    def staging_holds(name):
        return lambda: any((p / name).exists() for p in out.parent.glob(".run.mq*") if p.is_dir())

    kills, staged = 0, 0
    for point in (exploring(), staging_holds("map.ot")):  # planning and scanning; writing its folder
        proc = start([*args, "-o", out])
        left: list[str] = []
        if kill_when(proc, point):
            kills += 1
            assert proc.returncode == -signal.SIGKILL and not out.exists()
            left = [t for t in temporaries(out.parent) if ".mq" in t]
            staged += bool(left)
        code, err = run([*args, "-o", out], capsys)
        assert code == 0, err
        if left:
            assert "removed 1 stale temporary of an interrupted run" in logged(caplog), err
        assert explore_result(out) == expected
        assert temporaries(out.parent) == [], temporaries(out.parent)
        shutil.rmtree(out)
    assert kills == 2 and staged, (kills, staged)
