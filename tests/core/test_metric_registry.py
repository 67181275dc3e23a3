"""The metric registry: worst cases and score direction against hand computations, the
registry as the one source of the column lists, and the degradation analysis keeping every
metric it was given (``uwd`` used to be dropped)."""

from __future__ import annotations

import math

import numpy as np
import ot
import pytest

from mapqual.core.degradation.analysis import analyse_degradation, metric_columns, metric_kind, metric_order
from mapqual.core.degradation.degrade import degradation_task, make_degradation_tasks
from mapqual.core.quality import metrics as M
from mapqual.core.quality.cuboids import CuboidSet
from mapqual.core.quality.registry import METRICS, MetricSpec, check_metrics, metric_of_column
from mapqual.core.stats.dataset import join_experiment

N, RES, M_SAT = 4, 0.1, 1e-12


def _reference():
    gt = np.zeros((1, N, N, N), np.float32)
    gt[0, :, :, 0] = 1  # a ground layer
    gt[0, 1, 2, 1:3] = 1
    return gt


def _hand_worst(gt) -> dict:
    """Every column of a cuboid with nothing observed (all 0.5), by hand."""
    g = np.clip(gt[0].astype(np.float64).ravel(), M_SAT, 1 - M_SAT)
    dkl = float(np.sum(0.5 * np.log(0.5 / g) + 0.5 * np.log(0.5 / (1 - g))))
    diag = N * RES * math.sqrt(3)
    idx = np.array([(i, j, k) for i in range(N) for j in range(N) for k in range(N)], float)
    cost = ((idx[:, None] - idx[None]) ** 2).sum(-1)
    v, t = np.full(N**3, 0.5), gt[0].astype(np.float64).ravel()
    uwd = {  # POT on the unnormalised masses max(2V−1, 0) + 1e-6 (occ), max(1−2V, 0) + 1e-6 (free)
        kind: float(ot.unbalanced.sinkhorn_unbalanced2(f(v) + 1e-6, f(t) + 1e-6, cost, 1.0, 1.0))
        for kind, f in (
            ("occ", lambda x: np.maximum(2 * x - 1, 0)),
            ("free", lambda x: np.maximum(1 - 2 * x, 0)),
        )
    }
    return {
        "cov@0.8@0.05": 0.0,
        "acc@0.8@0.05": 0.0,
        "fscore@0.8@0.05": 0.0,
        "ahd@0.8": diag,
        "kap@0.8": -1.0,
        "dkl": dkl,
        "wd_occ": 3.0 * (N - 1) ** 2,
        "wd_free": 3.0 * (N - 1) ** 2,
        "l1": 0.5 * N**3,
        "ahd_dkl@0.8": 0.5 + 0.5 * dkl / (N**3 * math.log((1 - M_SAT) / M_SAT)),
        "uwd_occ": uwd["occ"],
        "uwd_free": uwd["free"],
    }


HAND_PERFECT = {  # rec = gt (0/1): every score 1, every distance 0 (the entropic WD/UWD are not 0)
    "cov@0.8@0.05": 1.0,
    "acc@0.8@0.05": 1.0,
    "fscore@0.8@0.05": 1.0,
    "ahd@0.8": 0.0,
    "kap@0.8": 1.0,
    "dkl": 0.0,
    "ahd_dkl@0.8": 0.0,
}
HAND_SCORES = {"cov", "acc", "fscore", "kap"}  # higher is better (thesis Table 4.2: θ > θ̂ says good)


def test_registry_worst_case_and_direction_agree_with_hand_values():
    gt = _reference()
    worst = M.compute_metrics(gt, np.full_like(gt, 0.5), RES, metrics="all")  # unobserved
    perfect = M.compute_metrics(gt, gt.copy(), RES, metrics="all")
    hand = _hand_worst(gt)
    assert set(hand) == set(M.metric_columns("all"))
    for col, want in hand.items():
        spec = metric_of_column(col)
        assert worst[col][0] == pytest.approx(want, rel=1e-9, abs=1e-12), col
        if spec.worst is not None:  # the registry's content-independent worst case
            assert spec.worst(N, RES) == pytest.approx(want, rel=1e-12), col
        assert spec.higher_is_better == (spec.name in HAND_SCORES), col
    for col, want in HAND_PERFECT.items():
        assert perfect[col][0] == pytest.approx(want, abs=1e-9), col


UWD_REASON = (
    "UWD is the linear cost <γ, M> only (as POT's sinkhorn_unbalanced2): an all-unknown cuboid has "
    "~no mass to move and scores ~0.005, below a perfect reconstruction (~20): its registered worst "
    "case is not worse than the best value"
)


@pytest.mark.parametrize(
    "col",
    [
        *(c for c in HAND_PERFECT),
        "wd_occ",
        "wd_free",
        pytest.param("uwd_occ", marks=pytest.mark.xfail(strict=True, reason=UWD_REASON)),
        pytest.param("uwd_free", marks=pytest.mark.xfail(strict=True, reason=UWD_REASON)),
    ],
)
def test_perfect_beats_worst_in_the_registered_direction(col):
    gt = _reference()
    worst = M.compute_metrics(gt, np.full_like(gt, 0.5), RES, metrics="all")[col][0]
    perfect = M.compute_metrics(gt, gt.copy(), RES, metrics="all")[col][0]
    assert (perfect > worst) if metric_of_column(col).higher_is_better else (perfect < worst)


def test_l1_direction_on_an_empty_reference():
    empty = np.zeros((1, N, N, N), np.float32)
    out = {
        v: M.compute_metrics(empty, np.full_like(empty, v), RES, metrics="l1")["l1"][0] for v in (0.0, 0.5)
    }
    assert out[0.0] == 0.0 < out[0.5] == METRICS["l1"].worst(N, RES) and not METRICS["l1"].higher_is_better


def test_compute_functions_return_their_spec_columns(rng):
    gt = _reference()
    rec = np.clip(gt + 0.3 * rng.random(gt.shape, np.float32), 0, 1)
    out = M.compute_metrics(gt, rec, RES, (0.8, 0.6), (0.05, 0.2), metrics="all")
    cols = M.metric_columns("all", (0.8, 0.6), (0.05, 0.2))
    diagnostics = [c for s in METRICS.values() for c in s.diagnostics]
    got = [c for c in out if c != "n_gt" and not c.startswith("n_rec@") and c not in diagnostics]
    assert sorted(got) == sorted(cols) and len(got) == len(cols)
    # the study tables' column order (a resumed degradation study must match it)
    assert [c for c in out if c.endswith("@0.6") and not c.startswith("n_")] == [
        "ahd@0.6",
        "ahd_dkl@0.6",
        "kap@0.6",
    ]
    assert [c for c in cols if c.endswith("@0.6")] == ["ahd@0.6", "kap@0.6", "ahd_dkl@0.6"]
    for c in cols:
        assert metric_of_column(c) is not None and metric_kind(c) in ("score", "distance")
    assert metric_of_column("wd_occ_iter") is None and metric_of_column("n_gt") is None
    assert check_metrics("all") == M.ALL_METRICS == tuple(METRICS)


def test_degradation_analysis_keeps_uwd_columns():
    """``degrade-study --metrics uwd`` computed uwd_occ/uwd_free, then the analysis dropped them."""
    gt = np.zeros((1, N, N, N), np.float32)
    gt[0, :, :, 0] = 1
    opts = {"res": RES, "metrics": ("uwd", "cov", "fscore", "ahd_dkl")}
    tasks = make_degradation_tasks(gt, ("occ", "flip"), iterations=10, seed=1, metric_options=opts)
    parts = [degradation_task(t) for t in tasks]
    table = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    present = metric_columns(table)
    assert {"uwd_occ", "uwd_free", "cov@0.8@0.05", "fscore@0.8@0.05", "ahd_dkl@0.8"} <= set(present)
    order = metric_order(opts["metrics"], present)
    assert order == ["uwd_occ", "uwd_free", "cov@0.8@0.05", "fscore@0.8@0.05", "ahd_dkl@0.8"]
    analysis = analyse_degradation(table, 2, metrics=order)
    assert analysis.metrics == order
    assert {m for m, _, _ in analysis.sensitivity} == set(order)
    assert metric_kind("uwd_occ") == "distance" and metric_kind("fscore@0.8@0.05") == "score"


def test_quality_dataset_refuses_scores_from_the_registry():
    from mapqual.core.base.errors import StatsError

    stats = {"ix": np.array([0]), "iy": np.array([0]), "iz": np.array([0]), "n_obs": np.array([3.0])}
    metrics = {"ix": np.array([0]), "iy": np.array([0]), "iz": np.array([0]), "set": np.array(["occ"])}
    metrics.update({"fscore@0.8@0.05": np.array([0.5]), "uwd_occ": np.array([1.0]), "l1": np.array([2.0])})
    with pytest.raises(StatsError, match="a score .higher is better.*uwd_occ"):
        join_experiment(stats, metrics, 1.0, occ_metric="fscore")
    out, counts = join_experiment(stats, metrics, 1.0, occ_metric="uwd_occ")  # an error metric: accepted
    assert counts["kept"] == 1 and out["quality"][0] == 1.0


def _toy(inp, i, j):
    """Fraction of reconstructed voxels above 0.5 (a made-up metric for the test)."""
    return {"toy@{p}": (inp.r2 > inp.ps[i]).mean(axis=1)}


def test_a_new_registry_entry_is_enough(monkeypatch, rng):
    """Adding a metric = one `MetricSpec`: selection, columns, compute and the analysis follow."""
    spec = MetricSpec("toy", ("toy@{p}",), False, lambda n, res: 1.0, _toy, default=False)
    monkeypatch.setitem(METRICS, "toy", spec)
    gt = _reference()
    rec = np.clip(gt + 0.2 * rng.random(gt.shape, np.float32), 0, 1)
    assert "toy" in check_metrics("all") and M.metric_columns("toy,kap") == ["kap@0.8", "toy@0.8"]
    out = M.compute_metrics(gt, rec, RES, metrics="toy")
    assert out["toy@0.8"][0] == pytest.approx(float((rec > 0.8).mean()))
    cs = CuboidSet(gt > 0.5, rec, np.zeros((1, 3), np.int64), RES, N * RES)
    assert M.evaluate_cuboids(cs, metrics="toy")["toy@0.8"][0] == out["toy@0.8"][0]
    assert metric_kind("toy@0.8") == "distance"
