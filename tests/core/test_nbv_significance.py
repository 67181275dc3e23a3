"""Paired policy tests (`core.nbv.significance`, STUDY/tests.csv): hand-computed cases and SciPy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import permutation_test, wilcoxon

from mapqual.core.nbv.significance import (
    bootstrap_ci,
    holm,
    pair_auc,
    paired_test,
    paired_tests,
    policy_label,
    sign_flip_p,
)


def test_sign_flip_p_by_hand():
    # |±1 ±2 ±3|: 6 4 2 0 0 2 4 6 -> two of eight reach the observed 6
    assert sign_flip_p([1.0, 2.0, 3.0]) == pytest.approx(2 / 8)
    # |±1 ±2 ±3| >= |1 - 2 + 3| = 2: all but the two zeros
    assert sign_flip_p([1.0, -2.0, 3.0]) == pytest.approx(6 / 8)
    # n pairs all one way: the smallest p, 2 / 2^n (3 pairs can never reach 0.05, 6 can)
    assert sign_flip_p([0.1] * 3) == pytest.approx(0.25)
    assert sign_flip_p([0.1, 0.2, 0.05, 0.3, 0.01, 0.02]) == pytest.approx(2 / 64)
    assert sign_flip_p([0.0, 0.0]) == 1.0
    assert math.isnan(sign_flip_p([]))


def test_sign_flip_p_equals_scipys_exact_permutation_test():
    rng = np.random.default_rng(4)
    for n in (4, 7, 11):
        d = rng.normal(0.01, 0.02, n)
        ref = permutation_test(
            (d,), np.mean, permutation_type="samples", n_resamples=np.inf, alternative="two-sided"
        )
        assert sign_flip_p(d) == pytest.approx(ref.pvalue)
        assert paired_test(d) == (pytest.approx(ref.pvalue), "sign-flip exact")


def test_more_than_16_pairs_use_scipys_wilcoxon():
    d = np.random.default_rng(5).normal(0.01, 0.02, 17)
    p, name = paired_test(d)
    assert name == "wilcoxon" and p == pytest.approx(wilcoxon(d).pvalue)
    assert paired_test(np.zeros(20)) == (1.0, "wilcoxon")


def test_bootstrap_ci_is_seeded_and_brackets_the_mean():
    d = np.array([0.01, 0.03, -0.01, 0.02, 0.04])
    lo, hi = bootstrap_ci(d)
    assert lo < d.mean() < hi and (lo, hi) == bootstrap_ci(d)
    assert lo >= d.min() and hi <= d.max()
    assert bootstrap_ci([0.2, 0.2]) == (0.2, 0.2) and bootstrap_ci([0.5]) == (0.5, 0.5)


def _run(disc, q, path):
    return {"discovered": np.array(disc, float), "Q": np.array(q, float), "travelled": np.array(path, float)}


def test_pair_auc_over_the_common_range_by_hand():
    a = _run([0.1, 0.5, 0.8], [0.2, 0.6, 0.7], [0, 10, 30])
    b = _run([0.1, 0.3], [0.2, 0.4], [0, 20])
    # discovered 0.1..0.3 (b's last stop): a holds 0.6 (its stop at 0.5 reached it first), b 0.4
    assert pair_auc(a, b) == pytest.approx((0.6, 0.4))
    # path 0..20 m (b's path): a 0.2 for 10 m then 0.6, b 0.2 until its last stop at 20 m
    assert pair_auc(a, b, "travelled") == pytest.approx((0.4, 0.2))
    # the same against a fine numerical integration of the two step functions
    ell = np.linspace(0, 20, 200_001)[:-1]
    qa = np.array([0.2, 0.6, 0.7])[np.searchsorted([0, 10, 30], ell, side="right") - 1]
    assert pair_auc(a, b, "travelled")[0] == pytest.approx(qa.mean(), abs=1e-4)
    # a stop without Q is skipped; a run with one stop has no common range
    c = _run([0.1, 0.2, 0.4], [0.3, np.nan, 0.5], [0, 5, 8])
    assert pair_auc(c, b) == pytest.approx((0.5, 0.4))
    assert all(math.isnan(v) for v in pair_auc(_run([0.1], [0.2], [0]), b, "travelled"))


def _table(q_hi, travelled_hi):
    """Two stops: Q 0.2 at 10 % discovered, then ``q_hi`` at 60 % after ``travelled_hi`` m."""
    return _run([0.1, 0.6], [0.2, q_hi], [0.0, travelled_hi])


def test_paired_tests_on_a_hand_made_study():
    tables, meta = {}, {}
    # trees: 2 worlds x 2 runs; nobs beats random-free by discovered (0.6 vs 0.4 after 10 %)
    # but drives 4x as far, so by path length it is worse; nobs at alpha 1 is left out
    diffs = {}
    for w in ("t1", "t2"):
        for r in range(2):
            q_pol = 0.6 + 0.05 * r + (0.1 if w == "t2" else 0.0)
            for pol, alpha, q, path in (
                ("nobs", 0.0, q_pol, 40.0),
                ("nobs", 1.0, 0.0, 40.0),
                ("random-free", 0.0, 0.4, 10.0),
                ("closest-frontier", 0.0, 0.5, 10.0),
            ):
                tid = f"{w}-r{r}-{pol}-{alpha}"
                tables[tid] = _table(q, path)
                meta[tid] = {"type": "trees", "world": w, "noise": 0, "run": r, "policy": pol, "alpha": alpha}
            diffs[(w, r)] = q_pol - 0.4
    # a rect world with a path-gain nobs run
    for pol, gain, q in (("nobs", "path", 0.5), ("random-free", "point", 0.45)):
        tid = f"r1-{pol}"
        tables[tid] = _table(q, 10.0)
        meta[tid] = {"type": "rect", "world": "r1", "noise": 0, "run": 0, "policy": pol, "alpha": 0.0}
        meta[tid]["gain"] = gain
    rows = paired_tests(tables, meta, default_alpha=0.0)
    by = {(r["world_type"], r["policy"], r["baseline"]): r for r in rows}
    assert set(by) == {
        ("trees", "nobs", "random-free"),
        ("trees", "nobs", "closest-frontier"),
        ("rect", "nobs+path", "random-free"),
        ("all", "nobs", "random-free"),
        ("all", "nobs", "closest-frontier"),
        ("all", "nobs+path", "random-free"),
    }
    t = by[("trees", "nobs", "random-free")]
    d = np.array(list(diffs.values()))
    assert t["n_pairs"] == 4 and t["auc_baseline"] == pytest.approx(0.4)
    assert t["auc_policy"] == pytest.approx(0.4 + d.mean()) and t["auc_diff"] == pytest.approx(d.mean())
    assert t["auc_rel_diff"] == pytest.approx(d.mean() / 0.4)
    assert t["p_value"] == pytest.approx(2 / 16) and t["test"] == "sign-flip exact"  # all four one way
    assert t["ci_low"] <= t["auc_diff"] <= t["ci_high"]
    # Holm over the two trees rows, both p = 2/16: 2 * 0.125, then max(0.25, 0.125)
    assert t["p_holm"] == pytest.approx(0.25)
    assert by[("trees", "nobs", "closest-frontier")]["p_holm"] == pytest.approx(0.25)
    # by path, over 0..10 m (the baseline's path): nobs still holds its first stop's 0.2,
    # random-free reached 0.4 at 10 m, so over [0, 10) both are 0.2: no difference
    assert t["auc_by_path_n_pairs"] == 4
    assert t["auc_by_path_policy"] == pytest.approx(0.2) and t["auc_by_path_baseline"] == pytest.approx(0.2)
    assert t["auc_by_path_diff"] == pytest.approx(0.0) and t["auc_by_path_p_value"] == 1.0
    r = by[("rect", "nobs+path", "random-free")]
    assert r["n_pairs"] == 1 and r["auc_diff"] == pytest.approx(0.05) and r["p_value"] == 1.0
    assert by[("all", "nobs", "random-free")]["n_pairs"] == 4  # the path variant is another policy


def test_holm_by_hand():
    # sorted 0.01, 0.03, 0.04 -> 3 * 0.01, 2 * 0.03, max(0.06, 1 * 0.04); back in the given order
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    adj = holm([0.02, np.nan])
    assert adj[0] == pytest.approx(0.02) and np.isnan(adj[1])  # NaN is not in the family


def test_policy_label():
    assert policy_label({"policy": "sigma"}) == "sigma"
    assert policy_label({"policy": "sigma", "gain": "point"}) == "sigma"
    assert policy_label({"policy": "sigma", "gain": "path"}) == "sigma+path"


def test_path_curve_holds_the_last_stop_reached():
    from mapqual.core.nbv.study import path_curve, path_grid

    grid = path_grid([{"travelled": np.array([0.0, 10.0])}, {"travelled": np.array([0.0, 5.0, 20.0])}], 5)
    assert grid.tolist() == [0.0, 5.0, 10.0, 15.0, 20.0]
    c = path_curve([0.0, 5.0, 20.0], [0.1, np.nan, 0.3], grid)  # the stop without Q is skipped
    assert c.tolist() == [0.1, 0.1, 0.1, 0.1, 0.3]
    c = path_curve([0.0, 10.0], [0.2, 0.4], grid)
    assert c[:3].tolist() == [0.2, 0.2, 0.4] and np.isnan(c[3:]).all()  # beyond its path: NaN
