"""Commands that write several files outside a result folder (stats, simulate, build-map with
--preview) publish them as a set: a failure while writing any of them leaves every file of
the previous run as it was. Commands that read a long input check their output's folder first."""

from __future__ import annotations

import numpy as np
import pytest
from cli_helpers import error_line
from cli_helpers import run_quiet as run

from mapqual.core.base.scan import Scan
from mapqual.formats.recordings.scanlog import write_scanlog
from mapqual_cli import main as cli_main


def snapshot(folder):
    """Every file under ``folder`` (relative path -> bytes); hidden names included."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def disk_full(path):
    return OSError(28, "No space left on device", str(path))


@pytest.fixture
def scanlog(tmp_path):
    rng = np.random.default_rng(4)
    scans = []
    for i in range(3):
        o = np.array([0.4 * i, 0.0, 1.0])
        d = rng.normal(size=(600, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        scans.append(
            Scan(i * 10**8, o, [0, 0, 0, 1], (o + d * rng.uniform(1.0, 5.0, (600, 1))).astype(np.float32))
        )
    return write_scanlog(tmp_path / "in" / "run.mcap", scans)


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("w") / "rects"
    try:
        cli_main.main(
            [
                "-q",
                "gen-world",
                "--asset",
                "rect",
                "--count",
                "3",
                "--size",
                "20",
                "--seed",
                "1",
                "-o",
                str(out),
            ]
        )
    except SystemExit as exc:
        assert exc.code == 0
    return out


def test_stats_grid_table_and_plots_are_published_together(tmp_path, scanlog, capsys, monkeypatch):
    out = tmp_path / "res" / "stats.npz"
    code, err = run(["stats", scanlog, "-o", out, "--sectors", "16"], capsys)
    assert code == 0, err
    before = snapshot(out.parent)
    assert {"stats.npz", "stats.csv"} <= set(before) and any(n.endswith(".png") for n in before)

    from mapqual_cli.plots import stats as stats_plots

    real, calls = stats_plots.plot_layers, []

    def failing(cols, values, name, path, *a, **k):  # the third plot hits a full disk
        calls.append(path)
        if len(calls) == 3:
            raise disk_full(path)
        return real(cols, values, name, path, *a, **k)

    monkeypatch.setattr(stats_plots, "plot_layers", failing)
    code, err = run(["stats", scanlog, "-o", out, "--sectors", "32"], capsys)
    assert code == 1 and "No space left on device" in error_line(err)
    assert len(calls) == 3
    assert snapshot(out.parent) == before  # the grid and table of the first run, no leftovers


def test_simulate_bag_world_copy_and_sidecar_are_published_together(tmp_path, world_dir, capsys, monkeypatch):
    out = tmp_path / "sim" / "run.mcap"
    code, err = run(["simulate", "--world", world_dir, "--stops", "1", "--seed", "1", "-o", out], capsys)
    assert code == 0, err
    before = snapshot(out.parent)
    assert {"run.mcap", "run.mcap.json", "run_world/world.json"} <= set(before)

    from mapqual.formats.files import atomic

    def failing(path, data):
        raise disk_full(path)

    monkeypatch.setattr(
        atomic, "write_json", failing
    )  # the sidecar, written after the bag and the world copy
    code, err = run(["simulate", "--world", world_dir, "--stops", "2", "--seed", "2", "-o", out], capsys)
    assert code == 1 and "No space left on device" in error_line(err)
    assert snapshot(out.parent) == before


def test_build_map_and_its_preview_are_published_together(tmp_path, scanlog, capsys, monkeypatch):
    out, pic = tmp_path / "maps" / "map.npz", tmp_path / "pics" / "top.png"
    code, err = run(["build-map", scanlog, "-o", out, "--preview", pic], capsys)
    assert code == 0, err
    maps, pics = snapshot(out.parent), snapshot(pic.parent)

    from mapqual_cli.plots import map_preview

    def failing(grid, path, *a, **k):
        raise disk_full(path)

    monkeypatch.setattr(map_preview, "write_preview", failing)
    code, err = run(["build-map", scanlog, "-o", out, "--preview", pic, "--res", "0.2"], capsys)
    assert code == 1 and "No space left on device" in error_line(err)
    assert snapshot(out.parent) == maps and snapshot(pic.parent) == pics


@pytest.mark.parametrize("command", ["ingest", "extract-cuboids", "simulate"])
def test_an_output_folder_that_cannot_be_made_is_refused_first(tmp_path, scanlog, world_dir, capsys, command):
    blocker = tmp_path / "plain"
    blocker.write_text("a file, not a folder")
    out = {
        "ingest": blocker / "log.mcap",
        "extract-cuboids": blocker / "c.npz",
        "simulate": blocker / "run.mcap",
    }[command]
    args = {
        "ingest": ["ingest", scanlog, "-o", out],
        # inputs that do not exist: the output's folder is checked before any of them is read
        "extract-cuboids": [
            "extract-cuboids",
            "--map",
            tmp_path / "absent.npz",
            "--reference",
            tmp_path / "absent_ref.npz",
            "-o",
            out,
        ],
        "simulate": ["simulate", "--world", world_dir, "--stops", "1", "-o", out],
    }[command]
    code, err = run(args, capsys)
    assert code == 1
    line = error_line(err)
    assert f"-o {out}: cannot make its folder" in line, line
    assert blocker.read_text() == "a file, not a folder"


def test_build_reference_and_its_preview_are_published_together(tmp_path, world_dir, capsys, monkeypatch):
    out, pic = tmp_path / "ref" / "ref.npz", tmp_path / "ref" / "ref.png"
    code, err = run(["build-reference", world_dir, "-o", out, "--res", "0.25", "--preview", pic], capsys)
    assert code == 0, err
    before = snapshot(out.parent)
    assert set(before) == {"ref.npz", "ref.png"}

    from mapqual_cli.commands import reference as reference_cmd

    def failing(grid, path, title):
        raise disk_full(path)

    monkeypatch.setattr(reference_cmd, "save_preview", failing)
    code, err = run(["build-reference", world_dir, "-o", out, "--res", "0.5", "--preview", pic], capsys)
    assert code == 1 and "No space left on device" in error_line(err)
    assert snapshot(out.parent) == before


MAGIC = {".png": b"\x89PNG", ".pdf": b"%PDF", ".svg": b"<?xml", ".jpg": b"\xff\xd8\xff"}


@pytest.mark.parametrize("suffix", list(MAGIC))
def test_pictures_are_written_in_the_format_their_suffix_names(tmp_path, scanlog, world_dir, capsys, suffix):
    """Every --preview accepts the picture suffixes `check_picture_path` allows, and writes that format."""
    runs = {
        "build-map": ["build-map", scanlog, "-o", tmp_path / "m.npz", "--preview", tmp_path / f"map{suffix}"],
        "build-reference": [
            "build-reference",
            world_dir,
            "-o",
            tmp_path / "r.npz",
            "--res",
            "0.5",
            "--preview",
            tmp_path / f"ref{suffix}",
        ],
        "gen-world": [
            "gen-world",
            "--asset",
            "rect",
            "--count",
            "2",
            "--size",
            "20",
            "-o",
            tmp_path / "w",
            "--preview",
            tmp_path / f"world{suffix}",
        ],
    }
    for name, args in runs.items():
        code, err = run(args, capsys)
        assert code == 0, (name, err)
        pic = args[-1]
        assert pic.read_bytes()[: len(MAGIC[suffix])] == MAGIC[suffix], (name, pic.read_bytes()[:16])


def test_outputs_never_land_on_an_input_or_inside_a_result_folder(tmp_path, scanlog, world_dir, capsys):
    import shutil

    from mapqual.formats.files.atomic import atomic_dir

    world = shutil.copytree(world_dir, tmp_path / "w")
    before = snapshot(world)
    code, err = run(["simulate", "--world", world, "--stops", "2", "-o", world / "world.ply"], capsys)
    assert code == 1 and "overlaps an input of this run" in error_line(err)
    code, err = run(
        ["stats", scanlog, "-o", scanlog.parent / "run" / "s.npz"], capsys
    )  # beside, not on, the input
    assert code == 0, err
    assert snapshot(world) == before
    code, err = run(
        ["build-reference", world, "-o", world / "ref.npz"], capsys
    )  # beside the world's files: harmless
    assert code == 0, err
    from mapqual_cli.ui import _read_by_folder_input

    scans = tmp_path / "scans"
    scans.mkdir()
    assert not _read_by_folder_input(scans, scans / "map.npz")  # a map beside the clouds: not read back
    assert _read_by_folder_input(scans, scans / "more.pcd")  # a cloud there would join the input
    assert _read_by_folder_input(world, world / "world.ply") and not _read_by_folder_input(
        world, world / "ref.npz"
    )
    result = tmp_path / "metrics"
    with atomic_dir(result, command="eval-metrics") as d:
        (d / "cuboids.csv").write_text("the table")
    kept = snapshot(result)
    for args in (
        ["stats", scanlog, "-o", result / "cuboids.npz"],
        ["build-map", scanlog, "-o", result / "map.ot"],
        ["simulate", "--world", world, "--stops", "2", "-o", result / "sub" / "run.mcap"],
    ):
        code, err = run(args, capsys)
        assert code == 1 and "a result folder of `mapqual eval-metrics`; write it elsewhere" in error_line(
            err
        ), err
    assert snapshot(result) == kept


def test_an_existing_file_is_replaced_only_by_its_own_kind(tmp_path, scanlog, capsys):
    foreign = tmp_path / "recording.mcap"
    foreign.write_bytes(b"\x89MCAP0\r\n" + b"someone's data" * 10)
    code, err = run(["ingest", scanlog, "-o", foreign], capsys)
    assert code == 1 and "recording.mcap: exists and was not written by mapqual" in error_line(err)
    assert foreign.read_bytes().endswith(b"someone's data")
    grid = tmp_path / "map.npz"
    assert run(["build-map", scanlog, "-o", grid], capsys)[0] == 0
    kept = grid.read_bytes()
    code, err = run(["stats", scanlog, "-o", grid], capsys)
    assert (
        code == 1
        and "map.npz: exists and is a mapqual-grid file; refusing to replace it with a mapqual-stats"
        in error_line(err)
    )
    assert grid.read_bytes() == kept
    assert run(["build-map", scanlog, "-o", grid], capsys)[0] == 0  # its own kind: a rerun
    # stats: a rerun without plots leaves no plot of the previous run behind
    out = tmp_path / "s" / "stats.npz"
    assert run(["stats", scanlog, "-o", out, "--sectors", "16"], capsys)[0] == 0
    assert any(p.suffix == ".png" for p in out.parent.iterdir())
    plot = next(p for p in out.parent.iterdir() if p.suffix == ".png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    fig.savefig(
        plot, format="png", metadata={"Software": None}
    )  # a plot as older versions saved it: no provenance
    plt.close(fig)
    assert (
        run(["stats", scanlog, "-o", out, "--sectors", "16", "--no-plots"], capsys)[0] == 0
    )  # beside its grid: its own
    # the table's provenance sits in its sidecar; Parquet where pyarrow is installed
    assert sorted(p.name for p in out.parent.iterdir()) in (
        ["stats.csv", "stats.csv.json", "stats.npz"],
        ["stats.csv", "stats.csv.json", "stats.npz", "stats.parquet"],
    )


def test_sigterm_leaves_no_staging_behind(tmp_path, world_dir):
    """A killed run (SIGTERM) unwinds like Ctrl-C: no hidden .set/.part files, nothing published."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "bags" / "run.mcap"
    out.parent.mkdir()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mapqual_cli.main",
            "-q",
            "simulate",
            "--world",
            str(world_dir),
            "--stops",
            "100000",
            "-o",
            str(out),
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not any(p.name.endswith(".set") for p in out.parent.iterdir()):  # simulating into its staging
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no staging folder appeared"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=120)[1]
    finally:
        proc.kill()
    assert proc.returncode == 143 and "terminated (SIGTERM)" in err, err
    assert list(out.parent.iterdir()) == []
