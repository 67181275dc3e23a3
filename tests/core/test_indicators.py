"""Mann–Whitney indicator tests: agree with scipy called directly and with hand counts."""

import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from mapqual.core.base.errors import StatsError
from mapqual.core.stats.indicators import experiment_tests, indicator_test, ratio_table, ratio_table_markdown


def test_higher_is_better_statistic_matches_scipy(rng):
    s = rng.integers(1, 30, size=300).astype(float)
    m = 1.0 / (1.0 + s) + rng.normal(0, 0.05, size=300)
    t = indicator_test(s, m, "n_obs", "occ", "exp1")
    thr = np.median(s)
    ref = mannwhitneyu(m[s >= thr], m[s < thr], alternative="less")
    assert t.threshold == thr
    assert t.n_better == int((s >= thr).sum()) and t.n_worse == int((s < thr).sum())
    assert t.u_statistic == pytest.approx(ref.statistic)
    assert t.p_value == pytest.approx(ref.pvalue, rel=1e-12)
    assert t.p_value < 1e-6  # quality clearly better when observed more


def test_r_min_direction_is_reversed(rng):
    r = rng.uniform(0.5, 20, size=200)
    m = 0.05 * r + rng.normal(0, 0.2, size=200)  # worse (larger) when seen from far
    t = indicator_test(r, m, "r_min", "empty")
    thr = np.median(r)
    ref = mannwhitneyu(m[r < thr], m[r >= thr], alternative="less")
    assert t.p_value == pytest.approx(ref.pvalue, rel=1e-12)
    assert t.u_statistic == pytest.approx(ref.statistic)
    assert t.p_value < 1e-6
    # the same data tested as if r_min were "higher is better" must not be significant
    wrong = mannwhitneyu(m[r >= thr], m[r < thr], alternative="less")
    assert wrong.pvalue > 0.5


def test_u_statistic_counts_pairs_by_hand():
    # better half (s >= 2): qualities [1, 2]; worse half (s < 2): qualities [3, 0]
    s = np.array([2.0, 3.0, 1.0, 0.0])
    m = np.array([1.0, 2.0, 3.0, 0.0])
    t = indicator_test(s, m, "sigma_theta")
    # U1 = #pairs (b, w) with b > w (+0.5 ties): (1>0), (2>0) -> 2
    assert t.threshold == 1.5
    assert t.u_statistic == 2.0


def test_undefined_when_one_half_is_empty():
    s = np.full(10, 4.0)
    t = indicator_test(s, np.arange(10.0), "n_omega")
    assert not t.defined and np.isnan(t.p_value)
    assert t.n_better == 10 and t.n_worse == 0


def test_nonfinite_rows_are_ignored_and_shape_checked(rng):
    s = np.array([1.0, 2.0, np.inf, 3.0, 4.0])
    m = np.array([4.0, 3.0, 0.0, 2.0, np.nan])
    t = indicator_test(s, m, "n_obs")
    assert t.n_better + t.n_worse == 3
    with pytest.raises(StatsError, match="equal"):
        indicator_test(np.zeros(3), np.zeros(4), "n_obs")
    with pytest.raises(StatsError, match="unknown viewpoint statistic"):
        indicator_test(np.zeros(3), np.zeros(3), "volume")


def test_ratio_table_counts_significant_over_defined(rng):
    tests = []
    for e in range(4):
        n = 200
        s = rng.uniform(0, 1, n)
        strength = 1.0 if e < 3 else -1.0  # 3 of 4 experiments carry the expected signal
        cols = {
            "set": np.array(["occ"] * 100 + ["empty"] * 100),
            "quality": -strength * s + rng.normal(0, 0.1, n),
            "n_obs": s,
            "r_min": -s,
            "n_omega": s,
            "sigma_theta": np.ones(n) if e == 0 else s,  # undefined in experiment 0
        }
        tests += experiment_tests(cols, experiment=f"e{e}")
    tab = ratio_table(tests, alpha=0.05)
    # independent count
    ref = [t for t in tests if t.statistic == "n_obs" and t.set == "occ"]
    expected = sum(t.p_value < 0.05 for t in ref) / len(ref)
    assert tab["n_obs"]["occ"]["ratio"] == expected == 0.75
    assert tab["sigma_theta"]["occ"]["defined"] == 3
    assert tab["sigma_theta"]["occ"]["experiments"] == 4
    md = ratio_table_markdown(tab)
    assert "| n_obs | 0.75 (3/4)" in md and "U_empty" in md
    with pytest.raises(StatsError, match="alpha"):
        ratio_table(tests, alpha=1.5)
