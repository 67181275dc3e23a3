"""Paired tests of the policy study (thesis §6.3, Fig. 6.2): is a policy's Q curve above a baseline's?

The runs of one (world, noise level, run) share their start pose and noise streams
(`study.policy_tasks`), so a policy and a baseline run there form a **pair**. For each pair:

* ``auc`` — the mean Q over the discovered ratios **both** runs reached: from the larger of
  their first stops' ratios to the smaller of their last ones, with Q(d) the Q of the run's
  first stop whose discovered ratio reached d (the convention of `study.resample_curve`),
  integrated exactly (a step function: no grid);
* ``auc_by_path`` — the mean Q over the travelled path length both runs covered (0 to the
  shorter run's total), with Q(ℓ) the Q of the run's last stop reached within ℓ metres: the
  map the robot holds after driving ℓ. A policy that wins at equal discovered space only by
  scanning more per metre (a slow explorer) loses here.

A pair whose common range is empty (a run with one stop, or no Q) is left out (``n_pairs``
counts the others). Over the pairs of one (world type, policy, baseline) — seeds, worlds
and noise levels pooled — `paired_test` gives the mean difference, a 95 % percentile
bootstrap interval of it (`bootstrap_ci`, 10 000 resamples, seeded: the same table gives
the same interval) and a two-sided p-value: the **exact sign-flip permutation test**
(`sign_flip_p`: all 2ⁿ sign patterns of the differences, the mean's absolute value as the
statistic) for n ≤ 16 pairs, else SciPy's Wilcoxon signed-rank test
(``scipy.stats.wilcoxon``, zeros dropped). With n pairs the smallest exact p is 2/2ⁿ:
3 pairs can never give p < 0.05, 5 pairs can (0.0625 no, 6 pairs 0.031). ``p_value`` is not
corrected for the many (policy, baseline) rows; ``p_holm`` beside it is Holm's step-down
adjustment over the rows of one world type (`holm`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

EXACT_MAX_PAIRS = 16  # 2^16 sign patterns: exact up to here, Wilcoxon beyond
BOOTSTRAP_RESAMPLES = 10_000
CI_LEVEL = 0.95


# ------------------------------------------------------------------------- one pair of runs
def _steps(x, q, accumulate: bool) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    ok = np.isfinite(q) & np.isfinite(x)
    x, q = x[ok], q[ok]
    if accumulate and len(x):
        x = np.maximum.accumulate(x)
    return x, q


def _step_mean(x: np.ndarray, q: np.ndarray, lo: float, hi: float, side: str) -> float:
    """Mean over [lo, hi] of the step function of stops at ``x`` (non-decreasing) with values
    ``q``: ``side="first"``: at t the value of the first stop with x ≥ t (the last one beyond
    it); ``side="last"``: the value of the last stop with x ≤ t (the first one before it)."""
    cuts = np.unique(np.concatenate([[lo, hi], x[(x > lo) & (x < hi)]]))
    mid = 0.5 * (cuts[:-1] + cuts[1:])
    if side == "first":
        idx = np.minimum(np.searchsorted(x, mid, side="left"), len(x) - 1)
    else:
        idx = np.maximum(np.searchsorted(x, mid, side="right") - 1, 0)
    return float(np.sum(q[idx] * np.diff(cuts)) / (hi - lo))


def pair_auc(a: Mapping, b: Mapping, x: str = "discovered", min_width: float = 1e-9) -> tuple[float, float]:
    """(mean Q of run ``a``, of run ``b``) over the range of column ``x`` both reached (module
    docstring): ``x="discovered"`` (Q of the first stop reaching d) or ``"travelled"`` (Q of
    the last stop within ℓ, from 0). NaN, NaN when that range is narrower than ``min_width``."""
    by_path = x == "travelled"
    xa, qa = _steps(a[x], a["Q"], accumulate=True)
    xb, qb = _steps(b[x], b["Q"], accumulate=True)
    if not (len(xa) and len(xb)):
        return math.nan, math.nan
    lo = 0.0 if by_path else max(xa[0], xb[0])
    hi = min(xa[-1], xb[-1])
    if not hi - lo > min_width:
        return math.nan, math.nan
    side = "last" if by_path else "first"
    return _step_mean(xa, qa, lo, hi, side), _step_mean(xb, qb, lo, hi, side)


# ------------------------------------------------------------------------------- the tests
def sign_flip_p(diffs) -> float:
    """Exact two-sided p of the paired sign-flip permutation test: the share of the 2ⁿ sign
    patterns whose |Σ ±dᵢ| is at least the observed |Σ dᵢ| (1.0 for all-zero differences)."""
    d = np.asarray(diffs, dtype=np.float64)
    n = len(d)
    if n == 0:
        return math.nan
    if n > 24:
        raise ValueError(f"sign_flip_p enumerates 2^n patterns; n = {n} is too many (use wilcoxon)")
    patterns = np.arange(2**n)[:, None] >> np.arange(n)[None, :] & 1
    sums = np.abs((1 - 2 * patterns) @ d)
    observed = abs(float(d.sum()))
    tol = 1e-9 * max(1.0, float(np.abs(d).sum()))
    return float(np.mean(sums >= observed - tol))


def bootstrap_ci(diffs, level: float = CI_LEVEL, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0):
    """Percentile bootstrap interval of the mean of ``diffs`` (resampling pairs, seeded)."""
    d = np.asarray(diffs, dtype=np.float64)
    if len(d) == 0:
        return math.nan, math.nan
    if len(d) == 1 or np.all(d == d[0]):
        return float(d[0]), float(d[0])
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(int(resamples), len(d)))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def paired_test(diffs) -> tuple[float, str]:
    """(two-sided p, test name): `sign_flip_p` for ≤ `EXACT_MAX_PAIRS` pairs, else
    ``scipy.stats.wilcoxon`` (1.0 when every difference is 0)."""
    d = np.asarray(diffs, dtype=np.float64)
    if len(d) == 0:
        return math.nan, ""
    if len(d) <= EXACT_MAX_PAIRS:
        return sign_flip_p(d), "sign-flip exact"
    if np.all(d == 0):
        return 1.0, "wilcoxon"
    from scipy.stats import wilcoxon

    return float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue), "wilcoxon"


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (the family: ``p_values``; NaN stays NaN): the i-th
    smallest of m becomes max over j ≤ i of min(1, (m − j + 1)·p₍ⱼ₎)."""
    p = np.asarray(p_values, dtype=np.float64)
    out = np.full(len(p), np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = len(ok)
    if m:
        order = ok[np.argsort(p[ok], kind="stable")]
        adj = np.minimum(1.0, (m - np.arange(m)) * p[order])
        out[order] = np.maximum.accumulate(adj)
    return out


def _summary(pairs: list[tuple[float, float]], by_path: bool) -> dict:
    """The columns of one comparison: ``n_pairs, auc_policy, auc_baseline, auc_diff,
    auc_rel_diff, ci_low, ci_high, p_value, test``; ``by_path``: the same as
    ``auc_by_path_n_pairs, auc_by_path_policy, ...``."""
    ok = [(a, b) for a, b in pairs if math.isfinite(a) and math.isfinite(b)]
    a = np.array([p[0] for p in ok])
    b = np.array([p[1] for p in ok])
    d = a - b
    p, test = paired_test(d)
    lo, hi = bootstrap_ci(d)
    mean_b = float(b.mean()) if len(b) else math.nan
    mean_d = float(d.mean()) if len(d) else math.nan
    auc, other = ("auc_by_path", "auc_by_path_") if by_path else ("auc", "")
    return {
        f"{other}n_pairs": len(ok),
        f"{auc}_policy": float(a.mean()) if len(a) else math.nan,
        f"{auc}_baseline": mean_b,
        f"{auc}_diff": mean_d,
        f"{auc}_rel_diff": mean_d / mean_b if mean_b and math.isfinite(mean_b) else math.nan,
        f"{other}ci_low": lo,
        f"{other}ci_high": hi,
        f"{other}p_value": p,
        f"{other}p_holm": math.nan,  # `paired_tests` fills it in, over the rows of a world type
        f"{other}test": test,
    }


# ------------------------------------------------------------------------------ the table
def policy_label(meta: Mapping) -> str:
    """The name of a run's policy in the tables: the policy, with ``+path`` for the path gain."""
    gain = meta.get("gain")
    return str(meta["policy"]) + ("" if gain in (None, "point") else f"+{gain}")


def paired_tests(
    tables: Mapping[str, Mapping],
    meta: Mapping[str, Mapping],
    default_alpha: float,
    baselines: Iterable[str] | None = None,
) -> list[dict]:
    """`STUDY/tests.csv`: one row per (world type, policy, baseline) — and per (``all``, policy,
    baseline) when the study has several world types — with the paired AUC comparisons of
    the module docstring, by discovered ratio (``auc_*``, ``ci_*``, ``p_value``, ``p_holm``)
    and by path length (``auc_by_path_*``). ``tables``: the runs' tables, Q already in the study's
    normalisation (`study.study_tables`); the statistics policies count at ``default_alpha``
    only; ``baselines``: default `policies.BASELINES`. Every other policy of the study is
    compared with every baseline."""
    from mapqual.core.nbv.policies import ALPHA_POLICIES, BASELINES, POLICIES

    base = tuple(BASELINES if baselines is None else baselines)
    runs: dict = {}  # (type, world, noise, run) -> label -> task
    for tid, m in meta.items():
        if m["policy"] in ALPHA_POLICIES and not math.isclose(float(m["alpha"]), float(default_alpha)):
            continue
        runs.setdefault((m["type"], m["world"], m["noise"], m["run"]), {})[policy_label(m)] = tid
    labels = sorted(
        {lab for by in runs.values() for lab in by},
        key=lambda s: (list(POLICIES).index(s.split("+")[0]) if s.split("+")[0] in POLICIES else 99, s),
    )
    types = sorted({k[0] for k in runs})
    out = []
    for t in [*types, "all"] if len(types) > 1 else types:
        keys = [k for k in sorted(runs, key=str) if t == "all" or k[0] == t]
        for pol in (lab for lab in labels if lab not in base):
            for bl in (lab for lab in labels if lab in base):
                pairs = [
                    (tables[runs[k][pol]], tables[runs[k][bl]])
                    for k in keys
                    if pol in runs[k] and bl in runs[k]
                ]
                if not pairs:
                    continue
                row = {"world_type": t, "policy": pol, "baseline": bl}
                row.update(_summary([pair_auc(a, b, "discovered") for a, b in pairs], by_path=False))
                row.update(_summary([pair_auc(a, b, "travelled") for a, b in pairs], by_path=True))
                out.append(row)
    for t in {r["world_type"] for r in out}:
        rows = [r for r in out if r["world_type"] == t]
        for pre in ("", "auc_by_path_"):
            for r, adj in zip(rows, holm([r[f"{pre}p_value"] for r in rows])):
                r[f"{pre}p_holm"] = float(adj)
    return out
