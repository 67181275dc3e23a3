"""Degradation-study analysis: precision/recall vs scikit-learn, quantiles vs hand values,
the documented sensitivity rule on constructed curves."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import precision_score, recall_score

from mapqual.core.base.errors import StudyError
from mapqual.core.degradation.analysis import (
    analyse_degradation,
    confusion_counts,
    highlight_indices,
    metric_columns,
    metric_kind,
    precision_recall,
    sensitivity_markdown,
    sensitivity_symbol,
)


def synthetic_table(rng, k=9, s=31, worlds=("rect", "trees")):
    rows = {"sample": [], "model": [], "n": [], "world": [], "ahd@0.8": [], "cov@0.8@0.05": [], "n_gt": []}
    for model in ("occ", "flip"):
        for i in range(k):
            w = worlds[i % len(worlds)]
            noise = rng.normal(scale=0.02, size=s)
            for n in range(s):
                rows["sample"].append(i)
                rows["model"].append(model)
                rows["n"].append(n)
                rows["world"].append(w)
                rows["ahd@0.8"].append(0.01 * n * (1 + i / k) + noise[n])
                rows["cov@0.8@0.05"].append(1.0 - 0.02 * n * (model == "flip") + noise[n] / 4)
                rows["n_gt"].append(42)
    return {key: np.array(v) for key, v in rows.items()}


def test_metric_kinds_and_columns():
    assert metric_kind("ahd@0.8") == "distance" and metric_kind("wd_occ") == "distance"
    assert metric_kind("cov@0.8@0.05") == "score" and metric_kind("kap@0.7") == "score"
    assert metric_kind("dkl") == "distance"
    with pytest.raises(StudyError):
        metric_kind("foo")
    t = {"sample": 0, "model": 0, "n": 0, "dkl": 0, "n_rec@0.8": 0, "n_gt": 0, "acc@0.8@0.1": 0}
    assert metric_columns(t) == ["dkl", "acc@0.8@0.1"]
    assert highlight_indices(10) == (2, 5, 7)


@pytest.mark.parametrize("kind", ["distance", "score"])
def test_precision_recall_matches_sklearn(rng, kind):
    values = rng.normal(size=(13, 21)) + np.arange(21)[None, :] * (0.2 if kind == "distance" else -0.2)
    n = np.arange(21)
    n_hat = 4
    thetas = np.linspace(values.min(), values.max(), 10)
    counts = confusion_counts(values, n, n_hat, thetas, kind)
    precision, recall = precision_recall(counts)
    y_true = np.broadcast_to(n <= n_hat, values.shape).ravel()
    for j, th in enumerate(thetas):
        y_pred = (values <= th).ravel() if kind == "distance" else (values > th).ravel()
        p_ref = precision_score(y_true, y_pred, zero_division=np.nan)
        r_ref = recall_score(y_true, y_pred, zero_division=np.nan)
        if np.isnan(p_ref):
            assert np.isnan(precision[j])
        else:
            assert precision[j] == pytest.approx(p_ref)
        assert recall[j] == pytest.approx(r_ref)
    # the extreme thresholds behave as Table 4.2 says
    if kind == "distance":
        assert recall[-1] == 1.0  # θ̂ = max: every state is said good
    else:
        assert np.isnan(precision[-1]) and recall[-1] == 0.0  # θ > max never holds: undefined
    assert (
        counts["tp"].sum() + counts["fp"].sum() + counts["tn"].sum() + counts["fn"].sum() == values.size * 10
    )


def test_analysis_precision_recall_vs_sklearn_per_world(rng):
    table = synthetic_table(rng)
    a = analyse_degradation(table, n_hat=6, thresholds=10)
    assert a.worlds == ["rect", "trees", "all"]
    for metric, kind in (("ahd@0.8", "distance"), ("cov@0.8@0.05", "score")):
        for world in ("trees", "all"):
            mask = (table["model"] == "flip") & ((table["world"] == world) | (world == "all"))
            v = table[metric][mask]
            y_true = table["n"][mask] <= 6
            th = np.linspace(table[metric].min(), table[metric].max(), 10)
            np.testing.assert_allclose(a.thresholds[metric], th)
            res = a.pr[(metric, "flip", world)]
            for j in range(10):
                y_pred = v <= th[j] if kind == "distance" else v > th[j]
                ref = precision_score(y_true, y_pred, zero_division=np.nan)
                assert (np.isnan(ref) and np.isnan(res["precision"][j])) or res["precision"][
                    j
                ] == pytest.approx(ref)
                assert res["recall"][j] == pytest.approx(recall_score(y_true, y_pred, zero_division=np.nan))


def test_curves_are_quantiles_over_cuboids():
    # 11 cuboids, 3 states; at every state the values are a shuffled 0..10 (+10·n)
    rng = np.random.default_rng(0)
    rows = {"sample": [], "model": [], "n": [], "dkl": []}
    for i in range(11):
        for n in range(3):
            rows["sample"].append(i)
            rows["model"].append("occ")
            rows["n"].append(n)
    order = np.concatenate([rng.permutation(11) for _ in range(3)]).reshape(3, 11).T  # (cuboid, n)
    rows["dkl"] = [float(order[i, n] + 10 * n) for i in range(11) for n in range(3)]
    table = {k: np.array(v) for k, v in rows.items()}
    perm = rng.permutation(33)  # row order must not matter
    table = {k: v[perm] for k, v in table.items()}
    a = analyse_degradation(table, n_hat=0, thresholds=4)
    lo, med, hi = a.curves[("dkl", "occ", "all")]
    np.testing.assert_allclose(med, [5, 15, 25])
    np.testing.assert_allclose(lo, [1, 11, 21])
    np.testing.assert_allclose(hi, [9, 19, 29])


def test_sensitivity_rule_on_constructed_curves():
    n = np.arange(201)
    scale = 1.0
    flat = np.zeros((3, 201))
    assert sensitivity_symbol(n, flat, scale)[0] == "-"
    steep = np.stack([n / 200 - 0.1, n / 200, n / 200 + 0.1])
    sym, num = sensitivity_symbol(n, steep, scale)
    assert sym == "X" and num["spearman"] == pytest.approx(1.0) and num["median_change"] == pytest.approx(1.0)
    gentle = steep * 0.05  # median moves by 5 % of the range: neither flat nor sensitive
    assert sensitivity_symbol(n, gentle, scale)[0] == "?"
    band_only = np.stack([-n / 400, np.zeros(201), n / 400])  # flat median, spreading band
    assert sensitivity_symbol(n, band_only, scale)[0] == "?"
    zigzag = np.stack([np.zeros(201), 0.5 * (n % 2), np.zeros(201) + 0.5])  # big but not monotonic
    assert sensitivity_symbol(n, zigzag, scale)[0] == "?"
    decreasing = -steep
    assert sensitivity_symbol(n, decreasing, scale)[0] == "X"
    assert sensitivity_symbol(n, steep, 0.0)[0] == "-"
    # thresholds are parameters of the rule
    assert sensitivity_symbol(n, gentle, scale, {"sensitive_change": 0.01})[0] == "X"


def test_sensitivity_table_on_synthetic_study(rng):
    table = synthetic_table(rng)
    a = analyse_degradation(table, n_hat=6)
    rows = {r[0]: r[1:] for r in a.sensitivity_rows("all")}
    assert rows["ahd@0.8"] == ["X", "X"]
    assert rows["cov@0.8@0.05"][1] == "X"  # flip lowers COV steadily
    assert rows["cov@0.8@0.05"][0] in ("-", "?")  # occ leaves COV at 1 ± noise
    md = sensitivity_markdown(a, {"occ": "N_occ", "flip": "N_flip"})
    assert "| metric | N_occ | N_flip |" in md and "## trees" in md


def test_bad_analysis_inputs(rng):
    table = synthetic_table(rng)
    with pytest.raises(StudyError, match="no 'less good' state"):
        analyse_degradation(table, n_hat=30)
    with pytest.raises(StudyError, match="lacks metric"):
        analyse_degradation(table, n_hat=3, metrics=["kap@0.8"])
    with pytest.raises(StudyError, match="thresholds"):
        analyse_degradation(table, n_hat=3, thresholds=1)
    with pytest.raises(StudyError, match="lacks the column"):
        analyse_degradation({"model": table["model"]}, n_hat=3)


def test_thesis_agreement_counts_cells(rng):
    from mapqual.core.degradation.analysis import thesis_agreement

    a = analyse_degradation(synthetic_table(rng), n_hat=6)
    agg = thesis_agreement(a)
    # two thesis metrics (AHD, COV) × two models; thesis: AHD occ X, flip X; COV occ -, flip X
    assert agg["cells"] == 4
    expected = sum(
        a.sensitivity[(m, d, "all")][0] == want
        for (m, d), want in {
            ("ahd@0.8", "occ"): "X",
            ("ahd@0.8", "flip"): "X",
            ("cov@0.8@0.05", "occ"): "-",
            ("cov@0.8@0.05", "flip"): "X",
        }.items()
    )
    assert agg["equal"] == expected and len(agg["differences"]) == 4 - expected
