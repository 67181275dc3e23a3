"""`mapqual stats --tile` (viewpoint statistics per tile on Dask) against the single-process grid.

The reference is `mapqual stats` itself (checked against hand-computed cells in
tests/core/test_viewpoint_stats*.py); per tile, every cell's raw record must be the same bits.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.scan import Scan
from mapqual.formats.products.stats_file import load_stats_npz


def run(args, capsys):
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """Four scans around the corner (2, 2) of 2 m tiles, rays crossing tile borders, some cut at the
    range, a few points not finite."""
    from mapqual.formats.recordings.scanlog import write_scanlog

    rng = np.random.default_rng(3)
    scans = []
    for i, o in enumerate([(0.6, 0.7, 1.0), (2.4, 0.9, 1.0), (2.2, 2.6, 1.2), (0.9, 3.1, 0.8)]):
        d = rng.normal(size=(2500, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = np.asarray(o) + d * rng.uniform(0.5, 3.0, (2500, 1))
        pts[:, 2] = np.clip(pts[:, 2], 0.0, 2.4)
        pts[:5] = np.nan
        scans.append(Scan(i * 100_000_000, o, [0, 0, 0, 1], pts.astype(np.float32)))
    return write_scanlog(tmp_path_factory.mktemp("tstats") / "run.mcap", scans)


@pytest.mark.parametrize(
    "opts",
    [
        ["--cuboid", "0.5", "--max-range", "2", "--workers", "2"],
        [
            "--cuboid",
            "0.5",
            "--max-range",
            "1.5",
            "--z-offset",
            "0.25",
            "--z-range",
            "0.1",
            "2",
            "--workers",
            "1",
        ],
        [
            "--cuboid",
            "0.5",
            "--max-range",
            "2",
            "--extent",
            "0",
            "0",
            "0",
            "3.2",
            "2.7",
            "2",
            "--workers",
            "2",
        ],
    ],
)
def test_tiled_stats_equal_the_single_process_grid(log, opts, tmp_path, capsys):
    base = opts[: opts.index("--workers")]  # the same options without the workers
    single = json.loads(
        run(["--json", "stats", str(log), *base, "--no-plots", "-o", str(tmp_path / "a.npz")], capsys)
    )
    tiled = json.loads(
        run(
            ["--json", "stats", str(log), *opts, "--tile", "2", "--no-plots", "-o", str(tmp_path / "b.npz")],
            capsys,
        )
    )
    a, b = load_stats_npz(tmp_path / "a.npz"), load_stats_npz(tmp_path / "b.npz")
    np.testing.assert_array_equal(a.origin_cell, b.origin_cell)
    assert a.shape == b.shape and a.scans == b.scans == 4
    np.testing.assert_array_equal(a.acc.view(np.uint64), b.acc.view(np.uint64))
    np.testing.assert_array_equal(a.n_hits, b.n_hits)
    assert (a.n_obs > 0).sum() > 50 and a.n_obs.max() >= 2  # cells seen by several scans
    assert (tmp_path / "a.csv").read_text().splitlines()[1:] == (tmp_path / "b.csv").read_text().splitlines()[
        1:
    ]
    for key in ("rays_walked", "cells_observed", "max_n_obs"):
        assert tiled[key] == single[key], key
    assert tiled["tiles_computed"] >= 4 and tiled["peak_rss_per_worker_mib"] > 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--tile", "0.75"], "--tile must be a positive whole multiple of --cuboid 0.5 m"),
        (["--workers", "2"], "--workers and --scheduler apply to tiled statistics: add --tile M"),
    ],
)
def test_bad_tiled_stats_options_are_one_line(log, tmp_path, capsys, args, message):
    code, _, err = run_cli(
        ["stats", str(log), "--cuboid", "0.5", *args, "-o", str(tmp_path / "s.npz")], capsys
    )
    assert code == 1 and message in error_line(err)
    assert not (tmp_path / "s.npz").exists()
