"""`mapqual compare-policies`' paired tests (STUDY/tests.csv) and its Q-against-path figure, on a
tiny world: the table against an independent integration of the saved runs and SciPy's exact
permutation test; --seeds; quality joins the default policies with --model."""

from __future__ import annotations

import numpy as np
import pytest
from cli_helpers import error_line as _error_line
from cli_helpers import run_quiet as _run
from scipy.stats import permutation_test

from mapqual.formats.products.study_table import read_table_csv


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    return save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("cpw") / "rects")


def _step_mean(x, q, lo, hi, first: bool, n: int = 400_001) -> float:
    """Mean of a run's Q step function over [lo, hi], on a fine grid (the reference)."""
    ok = np.isfinite(q)
    x, q = np.maximum.accumulate(np.asarray(x, float)[ok]), np.asarray(q, float)[ok]
    t = np.linspace(lo, hi, n)[1:-1]
    if first:  # Q of the first stop whose discovered ratio reached t
        idx = np.minimum(np.searchsorted(x, t, side="left"), len(x) - 1)
    else:  # Q of the last stop within t metres
        idx = np.maximum(np.searchsorted(x, t, side="right") - 1, 0)
    return float(q[idx].mean())


def test_tests_csv_pairs_the_seeds(world_dir, tmp_path, capsys):
    from mapqual.formats.products.study_folder import StudyFolder

    out = tmp_path / "study"
    args = ["compare-policies", "--world", world_dir, "--policies", "nobs,random-free", "--noise-levels", "0"]
    args += [
        "--seeds",
        "3",
        "--alpha-sweep",
        "",
        "--max-goals",
        "3",
        "--discovered",
        "0.99",
        "--q-norm",
        "fixed",
    ]
    code, err = _run([*args, "--scans-per-stop", "1", "--serial", "-o", out], capsys)
    assert code == 0, err
    for name in ("q_vs_path.png", "q_vs_discovered.png", "path_curves.csv"):
        assert (out / name).stat().st_size > 0, name
    cols, _ = read_table_csv(out / "tests.csv")
    assert list(cols)[:4] == ["world_type", "policy", "baseline", "n_pairs"]
    assert (cols["world_type"], cols["policy"], cols["baseline"]) == (["rect"], ["nobs"], ["random-free"])
    for c in (
        "auc_policy",
        "auc_baseline",
        "auc_diff",
        "ci_low",
        "ci_high",
        "p_value",
        "auc_by_path_p_value",
    ):
        assert c in cols, c
    # the reference: the saved runs, paired by seed, integrated on a fine grid
    folder = StudyFolder(out)
    runs = {}
    for path in (out / "tasks").glob("*.npz"):
        t = folder.load(path.stem)
        runs[(t.meta["run"], t.meta["policy"])] = t.table
    assert len(runs) == 6
    for by_path, prefix, p_col in ((False, "auc", "p_value"), (True, "auc_by_path", "auc_by_path_p_value")):
        x = "travelled" if by_path else "discovered"
        diffs, pol, base = [], [], []
        for r in range(3):
            a, b = runs[(r, "nobs")], runs[(r, "random-free")]
            xa, xb = np.maximum.accumulate(a[x]), np.maximum.accumulate(b[x])
            lo = 0.0 if by_path else max(xa[0], xb[0])
            hi = min(xa[-1], xb[-1])
            if hi - lo <= 1e-9:
                continue
            pol.append(_step_mean(a[x], a["Q"], lo, hi, not by_path))
            base.append(_step_mean(b[x], b["Q"], lo, hi, not by_path))
            diffs.append(pol[-1] - base[-1])
        n = int(cols["auc_by_path_n_pairs" if by_path else "n_pairs"][0])
        assert n == len(diffs) >= 1
        assert float(cols[f"{prefix}_policy"][0]) == pytest.approx(np.mean(pol), abs=1e-4)
        assert float(cols[f"{prefix}_baseline"][0]) == pytest.approx(np.mean(base), abs=1e-4)
        assert float(cols[f"{prefix}_diff"][0]) == pytest.approx(np.mean(diffs), abs=1e-4)
        d = np.array(diffs)
        ref = permutation_test((d,), np.mean, permutation_type="samples", n_resamples=np.inf)
        assert float(cols[p_col][0]) == pytest.approx(ref.pvalue if np.any(np.abs(d) > 1e-6) else 1.0)
    runs_csv, _ = read_table_csv(out / "runs.csv")
    assert set(runs_csv["gain"]) == {"point"}


def _model(path):
    from mapqual.core.stats.predictor import train_quality_models
    from mapqual.formats.products.predictor_file import save_predictor

    rng = np.random.default_rng(0)
    n = 80
    d = {
        "set": np.where(np.arange(n) % 2 == 0, "occ", "empty"),
        "quality": rng.uniform(0, 1, n),
        "n_obs": rng.integers(1, 60, n).astype(float),
        "r_min": rng.uniform(0.5, 20, n),
        "n_omega": rng.integers(1, 33, n).astype(float),
        "sigma_theta": rng.uniform(0, 0.6, n),
        "z": np.zeros(n),
        "world": np.array(["RECT", "TREES"])[np.arange(n) // 2 % 2],
    }
    models, _ = train_quality_models(d, seed=0, group_by="world", n_estimators=3, n_repeats=1)
    return save_predictor(models, path, {})


def test_default_policies_take_quality_with_a_model(world_dir, tmp_path, capsys):
    # the grouped model needs --model-group: the up-front check of the quality runs says so,
    # before anything is written, which it only does when quality is among the default policies
    out = tmp_path / "study"
    args = ["compare-policies", "--world", world_dir, "--noise-levels", "0", "--seeds", "1", "--serial"]
    code, err = _run([*args, "--model", _model(tmp_path / "m.skops"), "-o", out], capsys)
    assert code == 1 and _error_line(err).endswith("choose one with --model-group") and not out.exists()


def test_path_gain_is_a_policy_variant(world_dir, tmp_path, capsys):
    out = tmp_path / "study"
    args = [
        "compare-policies",
        "--world",
        world_dir,
        "--policies",
        "nobs,random-free",
        "--gains",
        "point,path",
    ]
    args += [
        "--noise-levels",
        "0",
        "--seeds",
        "1",
        "--alpha-sweep",
        "",
        "--max-goals",
        "2",
        "--discovered",
        "0.99",
    ]
    code, err = _run([*args, "--scans-per-stop", "1", "--serial", "-o", out], capsys)
    assert code == 0, err
    assert sorted(p.stem for p in (out / "tasks").glob("*.npz")) == [
        "rects-n0-r0-nobs-a0",
        "rects-n0-r0-nobs-a0-path",
        "rects-n0-r0-random-free",
    ]
    runs, _ = read_table_csv(out / "runs.csv")
    assert sorted(zip(runs["policy"], runs["gain"])) == [
        ("nobs", "path"),
        ("nobs", "point"),
        ("random-free", "point"),
    ]
    tests, _ = read_table_csv(out / "tests.csv")
    assert sorted(zip(tests["policy"], tests["baseline"])) == [
        ("nobs", "random-free"),
        ("nobs+path", "random-free"),
    ]
    table, _ = read_table_csv(out / "policy_table.csv")
    assert set(table["policy"]) == {"nobs", "nobs+path", "random-free"}
    code, err = _run([*args[:6], "point,curve", *args[7:], "--serial", "-o", tmp_path / "bad"], capsys)
    assert code == 1 and "--gains: unknown gain 'curve'" in _error_line(err)
