"""`explore`, `plan-nbv` and `simulate` hold the lock of their -o (``.NAME.lock`` beside it,
`mapqual.formats.files.folder_lock.lock_beside`) for the whole run: a second run into the same
-o fails at once with one line and writes nothing; a finished run leaves no lock file."""

from __future__ import annotations

import os

import pytest
from cli_helpers import error_line, run_quiet

from mapqual.formats.files.folder_lock import FolderLock


def _held_by_this_process(out):
    """The lock a concurrent run of -o ``out`` holds, taken here by hand (not via lock_beside)."""
    return FolderLock(out, lock_file=out.parent / f".{out.name}.lock")


def _assert_refused(code, err, out):
    assert code == 1
    line = error_line(err)
    assert line.startswith(f"mapqual: error: {out}: in use by another mapqual run (pid {os.getpid()}, '"), (
        line
    )
    assert line.endswith("; wait for it to end or choose another -o"), line


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    return save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("lockw") / "w")


def _explore_args(world_dir, out):
    return [
        "explore",
        "--world",
        world_dir,
        "--policy",
        "nomega",
        "--max-goals",
        "1",
        "--scans-per-stop",
        "1",
        "--seed",
        "1",
        "-o",
        out,
    ]


@pytest.fixture(scope="module")
def run_dir(world_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("lockrun") / "run"
    from mapqual_cli import main as cli_main

    try:
        cli_main.main(["-q", *[str(a) for a in _explore_args(world_dir, out)]])
    except SystemExit as exc:
        assert exc.code == 0
    return out


def test_explore_into_a_held_folder_fails_at_once(world_dir, run_dir, tmp_path, capsys):
    # the normal run (the fixture) left its result and no lock file
    assert (run_dir / "summary.json").is_file() and sorted(p.name for p in run_dir.parent.iterdir()) == [
        "run"
    ]
    out = tmp_path / "run"
    with _held_by_this_process(out):
        code, err = run_quiet(_explore_args(world_dir, out), capsys)
    _assert_refused(code, err, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written; the lock file went with it
    # a held existing result is left as it is
    before = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    with _held_by_this_process(run_dir):
        code, err = run_quiet(_explore_args(world_dir, run_dir), capsys)
    _assert_refused(code, err, run_dir)
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == before


def _plan_args(run_dir, out):
    return [
        "plan-nbv",
        "--map",
        run_dir / "map.ot",
        "--stats",
        run_dir / "stats.npz",
        "--pose",
        "0",
        "0",
        "0",
        "--bbox",
        "-8",
        "-8",
        "0",
        "8",
        "8",
        "6",
        "-o",
        out,
    ]


def test_plan_nbv_holds_its_folder(run_dir, tmp_path, capsys):
    out = tmp_path / "plan"
    with _held_by_this_process(out):
        code, err = run_quiet(_plan_args(run_dir, out), capsys)
    _assert_refused(code, err, out)
    assert list(tmp_path.iterdir()) == []
    code, err = run_quiet(_plan_args(run_dir, out), capsys)
    assert code == 0, err
    assert (out / "goals.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan"]  # the lock file is gone


@pytest.mark.parametrize("name", ["bag", "bag.mcap"])  # a ROS 2 bag folder and a bare MCAP file
def test_simulate_holds_its_output(world_dir, run_dir, tmp_path, capsys, name):
    out = tmp_path / name
    args = ["simulate", "--world", world_dir, "--experiment", "stops", run_dir / "stops.txt", "-o", out]
    with _held_by_this_process(out):
        code, err = run_quiet(args, capsys)
    _assert_refused(code, err, out)
    assert list(tmp_path.iterdir()) == []
    code, err = run_quiet(args, capsys)
    assert code == 0, err
    assert not (tmp_path / f".{name}.lock").exists() and out.exists()
