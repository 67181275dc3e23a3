"""`--json` on every command (one JSON object on stdout, nothing else there), tables not cut
to 80 columns off a terminal, NO_COLOR on the error and warning lines.

The commands of `mapqual demo` are covered by tests/cli/test_demo_cli.py (the quick demo runs
with --json and keeps each step's summary); the others run here on tiny inputs built in
tmp_path. References: the files the commands write (read back with numpy / the project's
readers), and hand-made inputs whose numbers are known.
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np
import pytest
from cli_helpers import run_cli, write_small_reference

from mapqual.core.sim.world import generate_world
from mapqual.formats.products.control_points import write_control_points
from mapqual.formats.products.world_folder import save_world
from mapqual_cli.main import COMMANDS, cli

# the steps of `mapqual demo --quick` (their --json is checked in test_demo_cli.py)
DEMO_COMMANDS = {
    "gen-world",
    "explore",
    "build-map",
    "build-reference",
    "eval-metrics",
    "show-cuboid",
    "stats",
    "test-indicators",
    "train-predictor",
    "predict-quality",
    "plan-nbv",
    "report",
}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("jw") / "w")


@pytest.fixture(scope="module")
def bag(world, tmp_path_factory):
    from mapqual_cli.main import main

    out = tmp_path_factory.mktemp("jb") / "run.mcap"
    try:
        main(["-q", "simulate", "--world", str(world), "--stops", "2", "--seed", "5", "-o", str(out)])
    except SystemExit as exc:
        assert exc.code == 0
    return out


def _json(args, capsys, where: Path) -> dict:
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    summary = json.loads(out)  # one JSON object and nothing else on stdout
    assert isinstance(summary, dict)
    assert summary["command"] == args[0] or summary["command"] == args[1]
    assert summary["mapqual_version"] and isinstance(summary["outputs"], list)
    assert "┃" not in err and "┏" not in err  # no table drawn on stderr either
    return summary


def test_every_command_has_json(capsys):
    ctx = click.Context(cli)
    for name in COMMANDS:
        cmd = cli.get_command(ctx, name)
        flags = [o for p in cmd.params for o in getattr(p, "opts", [])]
        assert flags.count("--json") == 1, name
    assert set(COMMANDS) <= DEMO_COMMANDS | set(CASES) | {"demo"}


def _info(tmp, world, bag):
    return ["info", bag], lambda s: s["kind"] == "bag" and s["message_count"] > 0 and s["path"] == str(bag)


def _ingest(tmp, world, bag):
    scans = json.loads(Path(f"{bag}.json").read_text())["scans"]  # simulate's sidecar
    return [
        "ingest",
        bag,
        "-o",
        tmp / "log.mcap",
    ], lambda s: s["scans_read"] == s["scans_kept"] == scans and s["outputs"] == [str(tmp / "log.mcap")]


def _convert(tmp, world, bag):
    ref = write_small_reference(tmp / "ref.npz")
    return [
        "convert",
        ref,
        tmp / "ref.ot",
    ], lambda s: s["resolution_m"] == 0.1 and s["voxels_known"] == 512 and isinstance(s["time_s"], float)


def _extract(tmp, world, bag):
    from mapqual.formats.products.grid_npz import load_grid_npz

    ref = write_small_reference(tmp / "ref.npz")
    occupied = int((load_grid_npz(ref).values > 0.5).sum())
    return (
        ["extract-cuboids", "--reference", ref, "--cuboid", "0.4", "-o", tmp / "c.npz"],
        lambda s: (
            (s["cuboids"] >= 1 and s["u_occ"] >= 1 and s["reconstruction"] is False and s["observed"] is None)
            and occupied > 0
        ),
    )


def _align(tmp, world, bag):
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]])
    write_control_points(tmp / "cp.csv", ["A", "B", "C", "D"], src, src + [10.0, -5.0, 1.0])
    return (
        ["align", tmp / "cp.csv", "-o", tmp / "T.txt"],
        lambda s: (
            np.allclose(s["translation_m"], [10, -5, 1])
            and s["pairs"] == 4
            and s["rms_m"] < 1e-9
            and len(s["control_points"]) == 4
        ),
    )


def _simulate(tmp, world, bag):
    out = tmp / "sim.mcap"

    def check(s):
        side = json.loads(Path(f"{out}.json").read_text())
        return s["scans"] == side["scans"] > 0 and s["points"] == side["points"] and str(out) in s["outputs"]

    return ["simulate", "--world", world, "--stops", "2", "--seed", "1", "-o", out], check


def _compare(tmp, world, bag):
    args = ["compare-policies", "--world", world, "--policies", "nobs", "--noise-levels", "0", "--runs", "1"]
    args += ["--max-goals", "1", "--discovered", "0.99", "--serial", "-o", tmp / "study"]
    return args, lambda s: s["policies"] and s["policy_table"][0]["policy"] == "nobs"


def _degrade(tmp, world, bag):
    ref = write_small_reference(tmp / "ref.npz")
    args = ["degrade-study", ref, "--samples", "2", "--iterations", "4", "--cuboid", "0.4", "--seed", "3"]
    return [
        *args,
        "--no-plots",
        "--serial",
        "--models",
        "occ",
        "-o",
        tmp / "d",
    ], lambda s: s["sensitivity"] and s["cuboids"] >= 1 and s["states_per_cuboid"] == 5


def _warmup(tmp, world, bag):
    return ["warmup"], lambda s: [x["step"] for x in s["steps"]] == ["LZF round trip"]


CASES = {
    "info": _info,
    "ingest": _ingest,
    "convert": _convert,
    "extract-cuboids": _extract,
    "align": _align,
    "simulate": _simulate,
    "compare-policies": _compare,
    "degrade-study": _degrade,
    "warmup": _warmup,
}


@pytest.mark.parametrize(
    "name,where", [(n, "after") for n in sorted(CASES)] + [("info", "before"), ("align", "before")]
)
def test_json_summary(name, where, tmp_path, world, bag, capsys, monkeypatch):
    """``CMD ... --json`` (and ``mapqual --json CMD ...``): one JSON object on stdout."""
    if name == "warmup":  # the real warm-up takes minutes: one cheap step of it
        import mapqual_cli.commands.warmup as warm

        monkeypatch.setattr(warm, "warmup_steps", lambda work: [("LZF round trip", warm.lzf_round_trip)])
    args, check = CASES[name](tmp_path, world, bag)
    args = [str(a) for a in args]
    args = [*args, "--json"] if where == "after" else ["--json", *args]
    summary = _json(args, capsys, tmp_path)
    assert check(summary), summary


def test_json_error_leaves_stdout_empty(tmp_path, capsys):
    code, out, err = run_cli(["convert", "--json", tmp_path / "missing.npz", tmp_path / "x.ot"], capsys)
    assert code == 1 and out == "" and err.startswith("mapqual: error: ")


def test_tables_are_not_cut_off_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)
    long = tmp_path / ("a-rather-long-folder-name-" * 4) / "reference.ot"
    ref = write_small_reference(tmp_path / "ref.npz")
    code, _, err = run_cli(["convert", ref, long], capsys, quiet=False)
    assert code == 0, err
    row = next(line for line in err.splitlines() if "output" in line)
    assert str(long) in row and len(row) > 80  # one row, the path whole


def test_columns_sets_the_width(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "60")
    ref = write_small_reference(tmp_path / "ref.npz")
    code, _, err = run_cli(["convert", ref, tmp_path / ("b" * 80 + ".ot")], capsys, quiet=False)
    assert code == 0, err
    assert max(len(line) for line in err.splitlines()) <= 60


@pytest.mark.parametrize("value,plain", [("1", True), ("", False)])
def test_no_color_on_error_and_warning_lines(value, plain, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("NO_COLOR", value)
    import click._compat
    import click.utils

    from mapqual_cli import ui

    # a terminal as far as click is concerned: colour unless NO_COLOR (as click's CliRunner does)
    def strip(stream=None, color=None):
        return color is False

    monkeypatch.setattr(click.utils, "should_strip_ansi", strip)
    monkeypatch.setattr(click._compat, "should_strip_ansi", strip)
    code, _, err = run_cli(["convert", tmp_path / "missing.npz", tmp_path / "x.ot"], capsys)
    ui.warn("a warning")
    err += capsys.readouterr().err
    assert code == 1 and "mapqual: error: " in err and "mapqual: warning: a warning" in err
    assert ("\x1b[" not in err) == plain, repr(err)


@pytest.mark.parametrize("version", [None, "8", "9"])
def test_rosbag2_version_of_simulate(version, world, tmp_path, capsys):
    """The bag folder's metadata.yaml has the version asked for (default 8, which ROS 2 Humble
    reads), and rosbags' own Reader reads the bag back: every message the sidecar counts."""
    import yaml
    from rosbags.rosbag2 import Reader

    out = tmp_path / "bag"  # a ROS 2 bag folder (metadata.yaml beside the .mcap)
    args = ["simulate", "--world", world, "--stops", "2", "--seed", "1", "-o", out]
    code, _, err = run_cli([*args, *(["--rosbag2-version", version] if version else [])], capsys)
    assert code == 0, err
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == int(version or 8)
    side = json.loads(Path(f"{out}.json").read_text())
    with Reader(out) as reader:
        assert reader.message_count == sum(side["topics"].values())
        assert sum(1 for _ in reader.messages()) == reader.message_count


def test_rosbag2_version_is_checked(world, tmp_path, capsys):
    code, _, err = run_cli(
        ["simulate", "--world", world, "--rosbag2-version", "7", "-o", tmp_path / "b.mcap"], capsys
    )
    assert code == 2 and "--rosbag2-version" in err and "'7' is not one of '8', '9'" in err


def test_bag_writer_refuses_other_versions(tmp_path):
    from mapqual.core.base.errors import ConfigError
    from mapqual.formats.recordings.bag_writer import DEFAULT_ROSBAG2_VERSION, BagWriter

    assert DEFAULT_ROSBAG2_VERSION == 8 and BagWriter(tmp_path / "b").version == 8
    with pytest.raises(ConfigError, match="rosbag2_version must be one of 8, 9, got 10"):
        BagWriter(tmp_path / "b", version=10)
