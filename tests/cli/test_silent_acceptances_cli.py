"""Absurd parameters that used to be accepted (or to end in a traceback) are refused with one
line naming the option, a full disk names the file being written, no progress bar stands
above an error line, and Ctrl-C stops a long training at once (issue 21)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.scan import Scan
from mapqual.core.quality.cuboids import cuboid_flat_id
from mapqual.core.stats.grid import StatsGrid
from mapqual.formats.products.stats_file import save_stats_npz
from mapqual.formats.products.study_table import write_table_csv
from mapqual.formats.recordings.scanlog import write_scanlog

NO_SPACE = "No space left on device"


def files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def disk_full() -> OSError:
    """What a write(2) on a full disk raises in Python: no file name."""
    return OSError(28, NO_SPACE)


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    return save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("w") / "rects")


def _experiment(folder: Path, name: str, n: int, seed: int = 0):
    """A stats grid of n x n x 3 cuboids and a cuboids.csv whose quality follows n_obs."""
    rng = np.random.default_rng(seed)
    shape = (n, n, 3)
    n_obs = rng.integers(1, 40, shape)
    r_min = rng.uniform(0.5, 15, shape)
    sum_u = rng.normal(0, 1, shape + (3,))
    sum_u *= (n_obs * rng.uniform(0.3, 1.0, shape) / np.linalg.norm(sum_u, axis=-1))[..., None]
    mask = rng.integers(0, 2**32, shape, dtype=np.uint64)
    g = StatsGrid.from_arrays(
        1.0, (0, 0, 0), n_obs, r_min, r_min * n_obs * 1.5, r_min * 2, sum_u, mask, np.zeros(shape, np.int32)
    )
    stats = save_stats_npz(g, folder / f"{name}.npz", {"producer": "test"})
    cells = np.argwhere(np.ones(shape, bool)) + g.origin_cell
    k = cells.shape[0]
    is_occ = rng.uniform(size=k) < 0.4
    no = n_obs.reshape(-1).astype(float)
    table = {
        "cuboid_id": cuboid_flat_id(cells),
        "ix": cells[:, 0],
        "iy": cells[:, 1],
        "iz": cells[:, 2],
        "x": cells[:, 0] * 1.0,
        "y": cells[:, 1] * 1.0,
        "z": cells[:, 2] * 1.0,
        "set": np.where(is_occ, "occ", "empty"),
        "observed": np.ones(k, bool),
        "n_gt": np.where(is_occ, 5, 0),
        "n_rec": np.where(is_occ, 4, 0),
        "ahd@0.8": np.where(is_occ, np.clip(0.6 - 0.01 * no + rng.normal(0, 0.05, k), 0, None), np.nan),
        "l1": np.clip(300 - 5 * no + rng.normal(0, 10, k), 0, None),
    }
    metrics = folder / f"{name}_metrics"
    metrics.mkdir()
    write_table_csv(table, metrics / "cuboids.csv", {"producer": "test", "parameters": {"cuboid": 1.0}})
    return stats, metrics


@pytest.fixture
def scanlog(tmp_path):
    rng = np.random.default_rng(4)
    scans = []
    for i in range(4):
        o = np.array([0.4 * i, 0.0, 1.0])
        d = rng.normal(size=(500, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        scans.append(
            Scan(i * 10**8, o, [0, 0, 0, 1], (o + d * rng.uniform(1.0, 5.0, (500, 1))).astype(np.float32))
        )
    return write_scanlog(tmp_path / "in" / "run.mcap", scans)


def refused(args, capsys, out: Path, *expected: str, quiet: bool = True) -> str:
    """Run ARGS, assert exit 1, one error line containing every ``expected`` and no ``out``."""
    code, _, err = run_cli(args, capsys, quiet=quiet)
    line = error_line(err)
    assert code == 1, err
    for text in expected:
        assert text in line, line
    assert "Traceback" not in err and not out.exists()
    return line


# ------------------------------------------------------------------------- absurd parameters
def test_gen_world_bounds_the_size_by_octomaps_key_range(tmp_path, capsys):
    from mapqual.core.sim.world import MAX_WORLD_SIZE

    assert MAX_WORLD_SIZE == pytest.approx(6553.6)  # 2 x 32768 keys x 0.1 m
    out = tmp_path / "w"
    refused(["gen-world", "--size", "1e7", "-o", out], capsys, out, "--size", "at most 6553.6 m", "1e+07")
    refused(["gen-world", "--size", "6553.7", "-o", out], capsys, out, "--size", "6553.7")
    # the suite checks it before its progress bar: the error is the only line, even with bars on
    refused(
        ["gen-world", "--suite", "thesis", "--size", "1e7", "-o", out], capsys, out, "--size", quiet=False
    )
    code, _, err = run_cli(["gen-world", "--size", "6553.6", "--count", "2", "-o", out], capsys)
    assert code == 0, err  # the bound itself is a world


def test_explore_refuses_zero_goals(world_dir, tmp_path, capsys):
    out = tmp_path / "r"
    refused(
        ["explore", "--world", world_dir, "--max-goals", "0", "-o", out],
        capsys,
        out,
        "--max-goals must be a positive integer; got 0",
    )


@pytest.mark.parametrize("res", ["1e-9", "1e-4"])
def test_explore_refuses_a_res_far_too_fine_before_allocating(world_dir, tmp_path, capsys, res):
    out = tmp_path / "r"
    line = refused(
        ["explore", "--world", world_dir, "--res", res, "--max-goals", "1", "-o", out],
        capsys,
        out,
        f"--res {float(res):g} m is too fine",
        "GiB of dense grids",
        "16x16x6 m",
    )
    # the estimate: (16 + 2) x (16 + 2) x (6 + 2) m (a cuboid of margin) / res^3 voxels x 10 bytes
    voxels = 18 * 18 * 8 / float(res) ** 3
    assert f"{voxels:,.3g} voxels" in line and f"{voxels * 10 / 2**30:,.3g} GiB" in line


def test_compare_policies_refuses_a_res_far_too_fine(world_dir, tmp_path, capsys):
    out = tmp_path / "study"
    refused(
        [
            "compare-policies",
            "--world",
            world_dir,
            "--policies",
            "nobs",
            "--noise-levels",
            "0",
            "--runs",
            "1",
            "--res",
            "1e-9",
            "--max-goals",
            "1",
            "--serial",
            "-o",
            out,
        ],
        capsys,
        out,
        "--res 1e-09 m is too fine",
        "GiB",
    )


def test_dense_grid_check_names_the_key_range_when_memory_is_not_known(monkeypatch):
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.mapping import block_store
    from mapqual.core.nbv.exploration import check_dense_grids

    monkeypatch.setattr(block_store, "_available_bytes", lambda: None)
    box = (-8.0, -8.0, 0.0, 8.0, 8.0, 6.0)
    check_dense_grids(box, 0.1, 1.0)  # 9 m of reach: 90 keys
    with pytest.raises(ConfigError, match=r"^res 0.0001 m: OctoMap's keys reach ±3.2768 m") as exc:
        check_dense_grids(box, 1e-4, 1.0)  # 9 m from the origin at 0.1 mm: beyond 32768 keys
    assert exc.value.parameter == "res"
    monkeypatch.setattr(block_store, "_available_bytes", lambda: 2**30)  # 1 GiB left
    check_dense_grids(box, 0.05, 1.0)  # 18 x 18 x 8 m at 5 cm: 2.07e7 voxels, 207 MB
    with pytest.raises(
        ConfigError, match=r"2.59e\+09 voxels, about 24.1 GiB of dense grids, and the machine has 1.0"
    ):
        check_dense_grids(box, 0.01, 1.0)  # 2592 m³ / 1e-6 m³ = 2.59e9 voxels x 10 bytes


def test_train_predictor_bounds_the_forest_before_reading(tmp_path, capsys):
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.stats.predictor import MAX_ESTIMATORS, QualityPredictor

    assert MAX_ESTIMATORS == 10_000
    out = tmp_path / "model"
    missing = tmp_path / "nothing.npz"  # never read: the bound is checked first
    refused(
        [
            "train-predictor",
            "--stats",
            missing,
            "--metrics",
            tmp_path,
            "--n-estimators",
            "100000000",
            "-o",
            out,
        ],
        capsys,
        out,
        "--n-estimators must be at most 10,000 trees; got 100,000,000",
    )
    with pytest.raises(ConfigError, match=r"^n_estimators must be at most 10,000 trees; got 10,001$"):
        QualityPredictor(n_estimators=10_001).fit(np.zeros((4, 4)), np.arange(4.0))


def test_train_predictor_ctrl_c_stops_a_big_training_at_once(tmp_path):
    stats, metrics = _experiment(tmp_path, "e", 40)
    out = tmp_path / "model"
    # the interpreter and the heavy modules load first (a SIGINT during numba's compilation can
    # be swallowed by an llvmlite callback); "ready" marks the start of the command itself
    code = (
        "import sklearn.ensemble, mapqual_cli.commands.predictor, mapqual.formats.products.experiments\n"
        "import mapqual.formats.products.predictor_file, mapqual.core.stats.predictor\n"
        "from mapqual_cli.main import main\n"
        "print('ready', flush=True)\n"
        f"main(['-q', 'train-predictor', '--stats', {str(stats)!r}, '--metrics', {str(metrics)!r}, "
        f"'--n-estimators', '10000', '--no-plots', '-o', {str(out)!r}])\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as a terminal's foreground job
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(1.0)  # into the training of 2 x 10,000 trees (minutes)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=20)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    assert rc == 130, err
    assert took < 2.0, took
    assert "aborted" in err and "Traceback" not in err
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".model")]


def test_forest_is_the_same_for_the_same_seed():
    """Training stays what it was: one seed gives tree for tree the same forest, serial or on
    two threads (an interrupt leaves no model at all, above)."""
    from mapqual.core.stats.predictor import QualityPredictor

    rng = np.random.default_rng(3)
    X = rng.uniform(size=(300, 4))
    y = X[:, 0] * 2 + rng.normal(0, 0.1, 300)

    def trees(**kw):
        f = QualityPredictor(n_estimators=30, **kw).fit(X, y).forest_
        return [
            (e.tree_.feature, e.tree_.threshold, e.tree_.children_left, e.tree_.value) for e in f.estimators_
        ]

    a, b, c = trees(random_state=7), trees(random_state=7, n_jobs=2), trees(random_state=8)
    assert len(a) == len(b) == 30
    assert all(np.array_equal(u, v) for ta, tb in zip(a, b) for u, v in zip(ta, tb))
    assert not all(np.array_equal(ta[1], tc[1]) for ta, tc in zip(a, c))  # the seed does matter


# --------------------------------------------------------------------------------- full disk
def test_full_disk_while_writing_a_scan_log_names_it(scanlog, tmp_path, capsys, monkeypatch):
    from mapqual.formats.recordings import mcap_stream

    real, calls = mcap_stream.McapStreamWriter.add_message, []

    def failing(self, *a, **k):
        calls.append(1)
        if len(calls) > 3:
            raise disk_full()
        return real(self, *a, **k)

    monkeypatch.setattr(mcap_stream.McapStreamWriter, "add_message", failing)
    out = tmp_path / "logs" / "copy.mcap"
    line = refused(["ingest", scanlog, "-o", out], capsys, out, NO_SPACE)
    assert line == f"mapqual: error: {out}: {NO_SPACE}"
    assert files(out.parent) == set()  # no temporary left


def test_full_disk_while_writing_a_bag_names_it(world_dir, tmp_path, capsys, monkeypatch):
    from rosbags.rosbag2 import Writer

    def failing(self, *a, **k):
        raise disk_full()

    monkeypatch.setattr(Writer, "write", failing)
    out = tmp_path / "sim" / "run.mcap"
    line = refused(["simulate", "--world", world_dir, "--stops", "1", "-o", out], capsys, out, NO_SPACE)
    assert line == f"mapqual: error: {out}: {NO_SPACE}"
    assert files(out.parent) == set()


def test_full_disk_in_a_result_folder_names_the_file_inside_it(tmp_path, capsys, monkeypatch):
    from mapqual.formats.products import predictor_file

    stats, metrics = _experiment(tmp_path, "e", 8)

    def failing(models, path, prov):  # as open(path, "wb") on a full disk reports it
        raise OSError(28, NO_SPACE, str(path))

    monkeypatch.setattr(predictor_file, "save_predictor", failing)
    out = tmp_path / "model"
    args = ["train-predictor", "--stats", stats, "--metrics", metrics, "--n-estimators", "5", "--no-plots"]
    line = refused([*args, "-o", out], capsys, out, NO_SPACE)
    assert line == f"mapqual: error: {out / 'model.skops'}: {NO_SPACE}"  # not the hidden temporary
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".model")]


def test_atomic_writers_name_the_destination_on_a_full_disk(tmp_path):
    from mapqual.formats.files.atomic import atomic_dir, atomic_path, atomic_set

    dest = tmp_path / "a" / "table.csv"
    with pytest.raises(OSError) as exc, atomic_path(dest) as tmp:
        tmp.write_text("x")
        raise disk_full()
    assert exc.value.filename == str(dest) and exc.value.errno == 28
    with pytest.raises(OSError) as exc, atomic_dir(tmp_path / "res", result=False) as tmp:
        raise OSError(28, NO_SPACE, str(tmp / "sub" / "f.npz"))
    assert exc.value.filename == str(tmp_path / "res" / "sub" / "f.npz")
    with pytest.raises(OSError) as exc, atomic_set() as stage:
        stage(tmp_path / "s" / "one.csv").write_text("1")
        stage(tmp_path / "s" / "two.csv")
        raise disk_full()
    assert exc.value.filename == str(tmp_path / "s" / "two.csv")  # the last one asked for
    with pytest.raises(OSError) as exc, atomic_path(dest):
        raise OSError(13, "Permission denied", "/elsewhere")
    assert exc.value.filename == "/elsewhere"  # other errors pass unchanged
    assert files(tmp_path) == {"a", "s"}  # nothing published, no temporary left


# ------------------------------------------------------------------------- no bar, then error
def test_build_map_draws_no_bar_above_its_error(scanlog, tmp_path, capsys):
    """The points-beyond-the-key-range check comes after the mapping loop: its finished bar is
    dropped, not printed above the error line (progress bars on: no -q)."""
    out = tmp_path / "m.ot"
    refused(
        ["build-map", scanlog, "--res", "1e-7", "-o", out],
        capsys,
        out,
        "beyond OctoMap's key range",
        quiet=False,
    )
    code, _, err = run_cli(["build-map", scanlog, "-o", out], capsys, quiet=False)
    assert code == 0 and "mapping (native)" in err  # the bar is drawn when the command succeeds


@pytest.mark.parametrize("command", ["build-map", "stats"])
def test_bad_sources_give_only_the_error_line_with_bars_on(tmp_path, capsys, command):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(300))
    out = tmp_path / "out.npz"
    refused([command, bad, "-o", out], capsys, out, "bad.mcap", quiet=False)
