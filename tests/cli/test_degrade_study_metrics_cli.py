"""`mapqual degrade-study --metrics` with the extra metrics: every requested metric reaches
the analysis (curves, sensitivity, summary), uwd included (it used to be dropped)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual_cli import main as cli_main

pytest.importorskip("pyarrow.parquet")


def _reference(path, seed):
    rng = np.random.default_rng(seed)
    v = np.zeros((8, 8, 8), np.float32)
    v[:, :, 0] = 1  # ground layer: every bottom cuboid is in U_occ
    v[rng.random(v.shape) < 0.04] = 1
    save_grid_npz(
        VoxelGrid(v, 0.1, np.full(3, KEY_OFFSET), kind="binary", metadata={"source": str(path)}), path
    )
    return str(path)


def test_uwd_and_the_other_extras_survive_to_the_analysis(tmp_path):
    ref = _reference(tmp_path / "rect_a.npz", 1)
    out = tmp_path / "study"
    args = ["degrade-study", "-r", ref, "-o", str(out), "--serial", "--no-plots", "--samples", "2"]
    args += ["--iterations", "8", "--cuboid", "0.4", "--models", "occ,flip", "--metrics", "uwd,fscore,cov"]
    try:
        cli_main.main(["-q", *args])
    except SystemExit as exc:  # main() may exit with the command's code
        assert exc.code == 0
    summary = json.loads((out / "summary.json").read_text())
    kinds = summary["analysis"]["metric_kinds"]
    assert kinds == {
        "uwd_occ": "distance",
        "uwd_free": "distance",
        "fscore@0.8@0.05": "score",
        "cov@0.8@0.05": "score",
    }
    assert {"UWD_occ", "UWD_free", "FSCORE p̂=0.8 d_r=0.05"} <= set(summary["sensitivity"]["all"])
    with open(out / "curves.csv") as f:
        metrics = {r["metric"] for r in csv.DictReader(line for line in f if not line.startswith("#"))}
    assert metrics == set(kinds)
