"""Analysis of a degradation study (thesis §4.2.2–4.3.3): curves, precision–recall,
and the sensitivity table (Table 4.5).

Input: the study table, one row per (cuboid ``sample``, ``model``, state ``n``) with one
column per metric and a ``world`` column (world type). Every result is computed for each
world type and for all of them pooled (``world = "all"``).

Curves
    per (metric, model, world): median and 10 % / 90 % quantiles over the cuboids of the
    metric value at each state ``n`` (thesis Fig. 4.2 / A.1). Non-finite values are ignored.

Precision–recall (thesis Table 4.2, eq. 4.13–4.14)
    a state is *good* when ``n ≤ n̂``; a distance metric (DKL, AHD, WD, L1, ...: lower is
    better in the metric registry) says good when ``θ ≤ θ̂``, a score metric (COV, ACC,
    KAP, F-score) when ``θ > θ̂``. Every state of every cuboid
    of the group is one sample. ``θ̂`` takes ``count`` (10) evenly spaced values from the
    metric's minimum to its maximum over the whole study (all models and worlds, so a
    threshold means the same in every panel). precision = TP/(TP+FP) and recall =
    TP/(TP+FN) are NaN ("undefined") when their denominator is 0. Non-finite metric values
    are left out of the counts.

Sensitivity rule (Table 4.5), per (metric, model, world), on the curves above
    Let ``S`` be the metric's study-wide range (max − min, the same scale as ``θ̂``),
    ``Δm`` the range (max − min over n) of the median curve divided by ``S``, ``Δb`` the
    largest such range of the 10 % and 90 % curves divided by ``S``, and ``ρ`` the Spearman
    correlation between ``n`` and the median curve (0 when the median is constant).

    * ``X`` (sensitive):     ``Δm ≥ 0.10`` and ``|ρ| ≥ 0.8`` — the median moves by at least
      a tenth of the metric's range, monotonically with the degradation;
    * ``-`` (not sensitive): ``Δm < 0.02`` and ``Δb < 0.02`` — median and band stay flat;
    * ``?`` (inconclusive):  anything else (a gentle or non-monotonic change, or a flat
      median under a moving band).

    ``S = 0`` (a metric constant over the whole study) gives ``-`` everywhere. The
    thresholds are keyword arguments of `analyse_degradation` and are recorded in its output.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapqual.core.base.errors import StudyError
from mapqual.core.quality.registry import METRICS, metric_of_column

NON_METRIC = (
    "sample",
    "model",
    "n",
    "world",
    "source",
    "observed",
    "cuboid_x",
    "cuboid_y",
    "cuboid_z",
    "index",
)
HIGHLIGHT_MARKERS = ("o", "D", "*")  # circle, diamond, star (thesis Fig. 4.3)
RULE_DEFAULTS = {"sensitive_change": 0.10, "min_spearman": 0.8, "flat_change": 0.02}
# thesis Table 4.5 (for comparison only, never used to decide): models occ, free, unknown,
# random, shift, flip
THESIS_TABLE_4_5 = {
    "dkl": "X?XX?X",
    "wd_occ": "X--X-X",
    "cov": "-XXXXX",
    "acc": "X--XXX",
    "ahd": "X??X?X",
    "kap": "X??X?X",
}
_THESIS_MODELS = ("occ", "free", "unknown", "random", "shift", "flip")
QUANTILES = (0.1, 0.5, 0.9)


def metric_kind(column: str) -> str:
    """``"score"`` (higher is better) or ``"distance"`` (lower is better), from the metric
    registry (`mapqual.core.quality.registry.MetricSpec.higher_is_better`)."""
    spec = metric_of_column(column)
    if spec is None:
        raise StudyError(
            f"metric column {column!r}: unknown metric; expected a column of {', '.join(METRICS)}"
        )
    return "score" if spec.higher_is_better else "distance"


def metric_columns(table: dict) -> list[str]:
    """The metric columns of a study table (counts such as ``n_rec@0.8`` and ``n_gt`` excluded)."""
    out = []
    for c in table:
        if c in NON_METRIC or c.startswith("n_"):
            continue
        try:
            metric_kind(c)
        except StudyError:
            continue
        out.append(c)
    return out


def metric_order(requested, present) -> list[str]:
    """The metric columns ``present`` in the order of the ``requested`` names: a column by
    its own name (``wd_occ``) or by its metric's (``wd`` → ``wd_occ``, ``wd_free``; ``uwd`` →
    ``uwd_occ``, ``uwd_free``; ``cov`` → every ``cov@p̂@d_r``)."""
    order: list[str] = []
    for req in requested:
        for c in present:
            spec = metric_of_column(c)
            if c not in order and (c == req or (spec is not None and spec.name == req)):
                order.append(c)
    return order


def highlight_indices(count: int) -> tuple[int, int, int]:
    """Which of the ``count`` thresholds get the circle, diamond and star markers (≈ ¼, ½, ¾)."""
    return tuple(int(q * (count - 1) + 0.5) for q in (0.25, 0.5, 0.75))  # type: ignore[return-value]


# ------------------------------------------------------------------------ primitives
def curve_quantiles(matrix: np.ndarray) -> np.ndarray:
    """(3, S): 10 %, 50 %, 90 % quantiles over the cuboids (rows), NaN ignored."""
    with np.errstate(all="ignore"), _quiet_nan_warnings():
        return np.nanquantile(matrix, QUANTILES, axis=0)


def theta_grid(values: np.ndarray, count: int) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if count < 2:
        raise StudyError(f"--thresholds must be at least 2; got {count!r}")
    if v.size == 0:
        return np.full(count, np.nan)
    return np.linspace(v.min(), v.max(), count)


def confusion_counts(values: np.ndarray, n: np.ndarray, n_hat: int, thetas: np.ndarray, kind: str) -> dict:
    """TP, FP, TN, FN per threshold (Table 4.2); ``values`` (..., S) with states ``n`` (S,)."""
    v = np.asarray(values, dtype=np.float64)
    good = np.broadcast_to(np.asarray(n) <= n_hat, v.shape).reshape(-1)
    v = v.reshape(-1)
    keep = np.isfinite(v)
    v, good = v[keep], good[keep]
    th = np.asarray(thetas, dtype=np.float64)[None, :]
    said_good = v[:, None] <= th if kind == "distance" else v[:, None] > th
    g = good[:, None]
    return {
        "tp": np.sum(said_good & g, axis=0),
        "fp": np.sum(said_good & ~g, axis=0),
        "tn": np.sum(~said_good & ~g, axis=0),
        "fn": np.sum(~said_good & g, axis=0),
    }


def precision_recall(counts: dict) -> tuple[np.ndarray, np.ndarray]:
    """precision, recall (float, NaN where undefined)."""
    tp, fp, fn = (np.asarray(counts[k], dtype=np.float64) for k in ("tp", "fp", "fn"))
    with np.errstate(invalid="ignore", divide="ignore"):
        precision = np.where(tp + fp > 0, tp / np.where(tp + fp > 0, tp + fp, 1), np.nan)
        recall = np.where(tp + fn > 0, tp / np.where(tp + fn > 0, tp + fn, 1), np.nan)
    return precision, recall


def sensitivity_symbol(
    n: np.ndarray, q: np.ndarray, scale: float, rule: dict | None = None
) -> tuple[str, dict]:
    """Apply the documented rule to one curve ``q`` = (3, S) quantiles; returns symbol, numbers."""
    from scipy.stats import spearmanr

    r = {**RULE_DEFAULTS, **(rule or {})}
    lo, med, hi = (np.asarray(x, dtype=np.float64) for x in q)

    def span(x):
        x = x[np.isfinite(x)]
        return float(x.max() - x.min()) if x.size else 0.0

    if not np.isfinite(scale) or scale <= 0:
        return "-", {"spearman": 0.0, "median_change": 0.0, "band_change": 0.0}
    dm = span(med) / scale
    db = max(span(lo), span(hi)) / scale
    ok = np.isfinite(med)
    rho = 0.0
    if ok.sum() >= 3 and np.ptp(med[ok]) > 0:
        rho = float(spearmanr(np.asarray(n)[ok], med[ok]).statistic)
        rho = 0.0 if not np.isfinite(rho) else rho
    if dm >= r["sensitive_change"] and abs(rho) >= r["min_spearman"]:
        sym = "X"
    elif dm < r["flat_change"] and db < r["flat_change"]:
        sym = "-"
    else:
        sym = "?"
    return sym, {"spearman": rho, "median_change": dm, "band_change": db}


class _quiet_nan_warnings:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


# ------------------------------------------------------------------------- the analysis
@dataclass
class DegradeAnalysis:
    metrics: list[str]
    models: list[str]
    worlds: list[str]  # world types, then "all"
    n_hat: int
    n: np.ndarray
    thresholds: dict[str, np.ndarray]
    scales: dict[str, float]
    rule: dict
    curves: dict = field(default_factory=dict)  # (metric, model, world) -> (3, S) quantiles
    pr: dict = field(default_factory=dict)  # (metric, model, world) -> dict(tp..., precision, recall)
    sensitivity: dict = field(default_factory=dict)  # (metric, model, world) -> (symbol, numbers)

    def sensitivity_rows(self, world: str = "all") -> list[list[str]]:
        """Table 4.5 layout: one row per metric, one column per model."""
        return [[m] + [self.sensitivity[(m, d, world)][0] for d in self.models] for m in self.metrics]

    def curve_records(self) -> dict:
        cols: dict[str, list] = {k: [] for k in ("metric", "model", "world", "n", "q10", "median", "q90")}
        for (m, d, w), q in self.curves.items():
            s = len(self.n)
            cols["metric"] += [m] * s
            cols["model"] += [d] * s
            cols["world"] += [w] * s
            cols["n"] += self.n.tolist()
            for name, row in zip(("q10", "median", "q90"), q):
                cols[name] += row.tolist()
        return cols

    def pr_records(self) -> dict:
        names = (
            "metric",
            "model",
            "world",
            "threshold_index",
            "theta",
            "tp",
            "fp",
            "tn",
            "fn",
            "precision",
            "recall",
        )
        cols: dict[str, list] = {k: [] for k in names}
        for (m, d, w), res in self.pr.items():
            th = self.thresholds[m]
            for j in range(len(th)):
                for k, v in zip(
                    names,
                    (
                        m,
                        d,
                        w,
                        j,
                        th[j],
                        *(res[c][j] for c in ("tp", "fp", "tn", "fn", "precision", "recall")),
                    ),
                ):
                    cols[k].append(v.item() if hasattr(v, "item") else v)
        return cols

    def sensitivity_records(self) -> dict:
        names = ("metric", "model", "world", "symbol", "spearman", "median_change", "band_change")
        cols: dict[str, list] = {k: [] for k in names}
        for (m, d, w), (sym, num) in self.sensitivity.items():
            for k, v in zip(names, (m, d, w, sym, num["spearman"], num["median_change"], num["band_change"])):
                cols[k].append(v)
        return cols


def analyse_degradation(
    table: dict,
    n_hat: int,
    *,
    metrics: list[str] | None = None,
    models: list[str] | None = None,
    thresholds: int = 10,
    rule: dict | None = None,
) -> DegradeAnalysis:
    """Curves, precision–recall and sensitivity of a study table (see the module docstring)."""
    for col in ("sample", "model", "n"):
        if col not in table:
            raise StudyError(f"study table lacks the column {col!r}")
    metrics = list(metrics or metric_columns(table))
    missing = [m for m in metrics if m not in table]
    if missing or not metrics:
        raise StudyError(f"study table lacks metric columns {missing or '(none found)'}")
    kinds = {m: metric_kind(m) for m in metrics}
    model_col = np.asarray(table["model"]).astype(str)
    models = list(models or dict.fromkeys(model_col.tolist()))
    world_col = np.asarray(table["world"]).astype(str) if "world" in table else np.full(len(model_col), "all")
    worlds = sorted(set(world_col.tolist()) - {"all"}) + ["all"]
    sample = np.asarray(table["sample"])
    n_col = np.asarray(table["n"])
    n_all = np.unique(n_col)
    if not (0 <= n_hat < n_all.max()):
        raise StudyError(
            f"n̂ = {n_hat} leaves no 'less good' state (states n = {n_all.min()}..{n_all.max()}); "
            "lower --good-fraction or degrade further"
        )
    grids, scales = {}, {}
    for m in metrics:
        v = np.asarray(table[m], dtype=np.float64)
        grids[m] = theta_grid(v, thresholds)
        fin = v[np.isfinite(v)]
        scales[m] = float(fin.max() - fin.min()) if fin.size else 0.0
    res = DegradeAnalysis(
        metrics, models, worlds, int(n_hat), n_all, grids, scales, {**RULE_DEFAULTS, **(rule or {})}
    )
    for d in models:
        for w in worlds:
            mask = model_col == d
            if w != "all":
                mask &= world_col == w
            if not mask.any():
                raise StudyError(f"study table has no rows for model {d!r} in world {w!r}")
            s_u, si = np.unique(sample[mask], return_inverse=True)
            ni = np.searchsorted(n_all, n_col[mask])
            for m in metrics:
                full = np.full((len(s_u), len(n_all)), np.nan)
                full[si, ni] = np.asarray(table[m], dtype=np.float64)[mask]
                q = curve_quantiles(full)
                res.curves[(m, d, w)] = q
                counts = confusion_counts(full, n_all, n_hat, grids[m], kinds[m])
                p, r = precision_recall(counts)
                res.pr[(m, d, w)] = {**counts, "precision": p, "recall": r}
                res.sensitivity[(m, d, w)] = sensitivity_symbol(n_all, q, scales[m], res.rule)
    return res


def sensitivity_markdown(analysis: DegradeAnalysis, labels: dict | None = None, metric_label=str) -> str:
    """Table 4.5 as Markdown, one table per world type (pooled first)."""
    labels = labels or {}
    r = analysis.rule
    out = [
        "# Metric sensitivity to the degradation models",
        "",
        f"X: sensitive (median moves by ≥ {r['sensitive_change']:.0%} of the metric's range, |Spearman ρ(n, "
        f"median)| ≥ {r['min_spearman']}); -: not sensitive (median and 10–90 % band move by < "
        f"{r['flat_change']:.0%}); ?: inconclusive.",
        "",
    ]
    for w in ["all"] + [x for x in analysis.worlds if x != "all"]:
        out.append(f"## {'all world types' if w == 'all' else w}")
        out.append("")
        out.append("| metric | " + " | ".join(labels.get(d, d) for d in analysis.models) + " |")
        out.append("|---|" + "---|" * len(analysis.models))
        for row in analysis.sensitivity_rows(w):
            out.append("| " + " | ".join([metric_label(row[0]), *row[1:]]) + " |")
        out.append("")
    return "\n".join(out)


def thesis_agreement(analysis: DegradeAnalysis, world: str = "all") -> dict:
    """Cells of the sensitivity table that equal thesis Table 4.5 (where both have the cell)."""
    same, total, cells = 0, 0, {}
    for m in analysis.metrics:
        key = m.split("@")[0]
        ref = THESIS_TABLE_4_5.get(key)
        if ref is None:
            continue
        for d in analysis.models:
            if d not in _THESIS_MODELS:
                continue
            want = ref[_THESIS_MODELS.index(d)]
            got = analysis.sensitivity[(m, d, world)][0]
            total += 1
            same += got == want
            if got != want:
                cells[f"{m}/{d}"] = {"mapqual": got, "thesis": want}
    return {"equal": same, "cells": total, "differences": cells}
