"""The per-cuboid metrics of thesis §4.2.1 (eq. 4.1–4.12), batched over ``(K, n, n, n)`` arrays.

``gt``: 0/1 reference cuboids (``> 0.5`` is occupied); ``rec``: occupancy probabilities,
unknown = 0.5. ``p̂`` is strict (``p > p̂``) and compared in float64; ``U_rec``/``U_gt`` are
the voxel centres of ``rec > p̂`` / ``gt > 0.5`` and distances (metres) are searched within
the cuboid. Distances are exact: squared voxel-index distances are integers, found by a
brute-force scan of small target sets or a scan of all offsets in increasing distance.
``d ≤ d_r`` is tested as ``d² ≤ (d_r/res)²·(1 + 1e-9)`` so ``d_r = res`` counts a face
neighbour despite rounding.

Columns (``p`` = each occupancy threshold, ``d`` = each registration distance, ``%g``):
``cov@p@d``, ``acc@p@d``, ``fscore@p@d``, ``ahd@p``, ``kap@p``, ``ahd_dkl@p``, ``n_rec@p``,
``dkl``, ``wd_occ``, ``wd_free``, ``uwd_occ``, ``uwd_free``, ``l1``, ``n_gt``; with WD also
``wd_occ_iter``, ``wd_free_iter``: the iterations of the Sinkhorn solve that gave the value
(POT's ``log['niter']`` + 1; `WD_MAX_ITER` = POT's cap reached, the value is its unconverged
iterate's; 0 when unobserved). With ``wd_solver="converged"`` the iterations of
`sinkhorn_converged_cuboids` (no 1000 cap; `WD_SAFETY_MAX_ITER` = its safety cap reached).

Beyond the thesis (its §7.2): ``fscore`` = Tanks-and-Temples F-score at ``d_r``,
``2·COV·ACC/(COV+ACC)`` (0 when both are 0); ``ahd_dkl`` = ``½·AHD/(RES√3) +
½·DKL/(N·log((1−m)/m))``, both terms normalised to [0, 1] by their largest possible value
(0 = perfect); ``uwd`` = unbalanced entropic OT (`sinkhorn_unbalanced_cuboids`) between
the unnormalised masses ``max(2V−1, 0) + 1e-6`` (resp. free), reg 1, marginal KL penalty
``reg_m`` 1, linear cost ``⟨γ, M⟩``, as ``ot.unbalanced.sinkhorn_unbalanced2``.

Worst-case values (thesis Algorithm 1 "maxMetrics") replace every metric of an unobserved cuboid and
any metric undefined on a cuboid: COV/ACC/F-score 0 (no U_gt resp. no U_rec), AHD ``RES·√3`` (U_rec
or U_gt empty), KAP −1, DKL and UWD their value for an all-0.5 cuboid, WD ``3(n−1)²``,
L1 ``0.5·N``. KAP is 1 when ``N = f_c``. ``n_rec``, ``n_gt`` are always the true counts.
"""

from __future__ import annotations

import math

import numpy as np

from mapqual.core.base.errors import ConfigError, MetricsError
from mapqual.core.quality.cuboids import OBSERVED_BOUNDS
from mapqual.core.quality.metric_inputs import (
    SATURATION,
    MetricInputs,
    ahd_from,
    dkl_observed,
    dkl_unknown,
    surface_counts,
)
from mapqual.core.quality.metric_kernels import (
    Screen,
    as_gt,
    kappa_from_counts,
    nearest_counts,
    refuse_invalid,
    screen,
)
from mapqual.core.quality.registry import (  # noqa: F401 (re-exported: the metrics API)
    ALL_METRICS,
    DEFAULT_METRICS,
    EXTRA_METRICS,
    METRICS,
    WD_SOLVERS,
    check_metrics,
    column_name,
    fmt,
    metric_columns,
    metric_of_column,
    ordered_specs,
    worst_case,
)
from mapqual.core.quality.sinkhorn import (
    POT_MAX_ITER,
    SinkhornState,
    sinkhorn_cuboids,
    sinkhorn_unbalanced_cuboids,
    transport_histograms,
)
from mapqual.core.quality.sinkhorn_converged import SAFETY_MAX_ITER

WD_MAX_ITER = POT_MAX_ITER  # POT's sinkhorn2 default iteration cap
WD_SAFETY_MAX_ITER = SAFETY_MAX_ITER  # the converged solver's safety cap (never reached in practice)
WD_ITER_COLUMNS = METRICS["wd"].diagnostics


def _floats(x) -> tuple[float, ...]:
    if isinstance(x, (int, float)):
        return (float(x),)
    if isinstance(x, (tuple, list)) and all(isinstance(v, (int, float)) for v in x):
        return tuple(float(v) for v in x)
    return tuple(float(v) for v in np.atleast_1d(x))


def _check_thresholds(occ_thresholds, reg_dists) -> tuple[tuple[float, ...], tuple[float, ...]]:
    ps = _floats(occ_thresholds)
    ds = _floats(reg_dists)
    if not ps or any(not (0.0 < p < 1.0) for p in ps):  # p̂ = 0 would count free voxels as occupied
        raise MetricsError(f"occupancy thresholds must lie in (0, 1); got {list(ps)}")
    if not ds or any(not (math.isfinite(d) and d >= 0) for d in ds):
        raise MetricsError(f"registration distances must be finite and >= 0 m; got {list(ds)}")
    return ps, ds


def _flatten(gt, rec=None) -> tuple[np.ndarray, np.ndarray | None, int]:
    """C-contiguous (K, n³) views of (K, n, n, n) arrays, shapes checked: rec float32, gt
    uint8 for bool/uint8 input, else float32 (see `as_gt`). K = 0 is allowed."""
    g = np.asarray(gt)
    if g.ndim != 4 or not (g.shape[1] == g.shape[2] == g.shape[3]) or g.shape[1] < 1:
        raise MetricsError(f"cuboid arrays must be (K, n, n, n); got gt shape {g.shape}")
    n = int(g.shape[1])
    g2 = as_gt(g.reshape(len(g), n**3))
    if rec is None:
        return g2, None, n
    r = np.asarray(rec)
    if r.shape != g.shape:
        raise MetricsError(f"gt and rec cuboid arrays differ in shape: {g.shape} vs {r.shape}")
    return g2, np.ascontiguousarray(r.reshape(len(r), n**3), dtype=np.float32), n


def _prepare(
    gt, rec, thresholds=(0.5,), dkl: bool = False, observed=None
) -> tuple[np.ndarray, np.ndarray, int, Screen]:
    """Flatten, then one `screen` pass: the input check (probabilities in [0, 1], no NaN),
    the observed test (unless ``observed`` is given), the confusion counts at each
    threshold and, with ``dkl``, DKL."""
    g2, r2, n = _flatten(gt, rec)
    assert r2 is not None  # rec is required here
    lo, hi = OBSERVED_BOUNDS if observed is None else (None, None)
    scr = refuse_invalid(screen(g2, r2, thresholds, lo, hi, SATURATION if dkl else None))
    return g2, r2, n, scr


def _observed(observed, scr: Screen) -> np.ndarray:
    if observed is None:
        return scr.observed
    k = len(scr.observed)
    if observed is True or observed is False:
        return np.full(k, bool(observed))
    obs = np.asarray(observed, dtype=bool).reshape(-1)
    if obs.shape[0] != k:
        raise MetricsError(f"observed mask has {obs.shape[0]} entries for {k} cuboids")
    return obs


# ------------------------------------------------------------------------- single metrics
def cov_acc(gt, rec, res, occ_threshold=0.8, reg_dist=0.05, observed=None) -> tuple[np.ndarray, np.ndarray]:
    """COV and ACC (K,) at one ``p̂`` and ``d_r``; worst case (0) when undefined or unobserved."""
    (p,), (d,) = _check_thresholds(occ_threshold, reg_dist)
    g2, r2, n, scr = _prepare(gt, rec, (p,), observed=observed)
    k_cov, k_acc, _, _ = surface_counts(g2, r2, scr, 0, p, n, [(d / float(res)) ** 2], False)
    obs = _observed(observed, scr)
    n_gt, n_rec = scr.n_gt, scr.n_rec[:, 0]
    cov = np.where((n_gt > 0) & obs, k_cov[:, 0] / np.maximum(n_gt, 1), 0.0)
    acc = np.where((n_rec > 0) & obs, k_acc[:, 0] / np.maximum(n_rec, 1), 0.0)
    return cov, acc


def ahd(gt, rec, res, occ_threshold=0.8, observed=None) -> np.ndarray:
    """Average Hausdorff distance (metres), max of the two directed mean distances."""
    (p,), _ = _check_thresholds(occ_threshold, 0.0)
    g2, r2, n, scr = _prepare(gt, rec, (p,), observed=observed)
    _, _, d_sp, d_ps = nearest_counts(g2, r2, p, n, [0.0], True)
    return ahd_from(d_ps, scr.n_rec[:, 0], d_sp, scr.n_gt, _observed(observed, scr), n, res)


def kappa(gt, rec, occ_threshold=0.8, observed=None) -> np.ndarray:
    """Cohen's kappa of ``rec > p̂`` against ``gt`` (1 when ``N = f_c``; −1 if unobserved)."""
    (p,), _ = _check_thresholds(occ_threshold, 0.0)
    g2, r2, n, scr = _prepare(gt, rec, (p,), observed=observed)
    return kappa_from_counts(scr.tp[:, 0], scr.n_rec[:, 0], scr.n_gt, n**3, _observed(observed, scr))


def dkl_worst(gt) -> np.ndarray:
    """DKL of an all-unknown (0.5) cuboid against each ``gt`` (its worst case, thesis Algorithm 1)."""
    return dkl_unknown(_flatten(gt)[0])


def dkl(gt, rec, observed=None) -> np.ndarray:
    """Σ_k KL(Bernoulli(p_k) ‖ Bernoulli(g_k)), both saturated to [1e-12, 1 − 1e-12]."""
    g2, r2, _, scr = _prepare(gt, rec, dkl=True, observed=observed)
    return dkl_observed(g2, scr, _observed(observed, scr))


def l1(rec, observed=None) -> np.ndarray:
    """Σ C_rec per cuboid (meaningful on U_empty); ``0.5·N`` if unobserved."""
    return _l1_screen(rec, observed)[0]


def _l1_screen(rec, observed, thresholds=(0.5,)) -> tuple[np.ndarray, Screen]:
    """L1 per cuboid and the screen that checked ``rec`` (its n_rec at ``thresholds``)."""
    r = np.asarray(rec)
    _, r2, n, scr = _prepare(np.zeros(r.shape, np.uint8), r, thresholds, observed=observed)
    obs = _observed(observed, scr)
    return np.where(obs, r2.sum(axis=1, dtype=np.float64), 0.5 * n**3), scr


def wasserstein(
    gt, rec, reg=1.0, kind="occ", warm: SinkhornState | None = None, observed=None, accelerate: bool = False
) -> tuple[np.ndarray, SinkhornState]:
    """WD_occ / WD_free (K,) = POT's ``sinkhorn2(P_rec, P_gt, M, reg)`` and the scalings.

    Unobserved cuboids are not solved: value ``3(n−1)²``, state kept from ``warm``.
    """
    g2, r2, n, scr = _prepare(gt, rec, observed=observed)
    obs = _observed(observed, scr)
    a = transport_histograms(r2, kind)
    b = transport_histograms(g2, kind)
    val, state = sinkhorn_cuboids(a, b, reg=reg, warm=warm, active=obs, accelerate=accelerate)
    return np.where(obs, val, 3.0 * (n - 1) ** 2), state


def wasserstein_unbalanced(
    gt, rec, reg=1.0, reg_m=1.0, kind="occ", warm: SinkhornState | None = None, observed=None
) -> tuple[np.ndarray, SinkhornState]:
    """Unbalanced OT linear cost between unnormalised masses (unobserved: rec taken as 0.5)."""
    g2, r2, n, scr = _prepare(gt, rec, observed=observed)
    obs = _observed(observed, scr)
    r_use = np.where(obs[:, None], r2, np.float32(0.5))
    a = transport_histograms(r_use, kind, normalise=False)
    b = transport_histograms(g2, kind, normalise=False)
    return sinkhorn_unbalanced_cuboids(a, b, reg=reg, reg_m=reg_m, warm=warm)


# ------------------------------------------------------------------------- all at once
class WarmStart:
    """Sinkhorn scalings carried from one `compute_metrics` call to the next on the same
    batch of cuboids (the degradation study: consecutive states differ by one voxel).

    ``accelerate`` (default True) adds the over-relaxation of `sinkhorn_cuboids`, which is
    what makes warm starts pay off; values stay within ~1e-7 relative of POT's where POT
    converges, and solves that do not converge are redone as POT (see `compute_metrics`).
    """

    def __init__(self, accelerate: bool = True) -> None:
        self.accelerate = bool(accelerate)
        self.states: dict[str, SinkhornState] = {}

    def reset(self) -> None:
        self.states.clear()


def compute_metrics(
    gt,
    rec,
    res: float,
    occ_thresholds=(0.8,),
    reg_dists=(0.05,),
    metrics=DEFAULT_METRICS,
    observed=None,
    wd_state: WarmStart | None = None,
    *,
    wd_reg: float = 1.0,
    uwd_reg_m: float = 1.0,
    wd_chain: bool | int = False,
    wd_accelerate: bool = False,
    wd_solver: str = WD_SOLVERS[0],
) -> dict[str, np.ndarray]:
    """Every requested metric for a batch of cuboids; columns as `metric_columns` (per p̂
    the distance-pass metrics first) plus ``n_gt``, ``n_rec@p`` and the specs' diagnostics
    (with WD ``wd_occ_iter``/``wd_free_iter``). ``observed``:
    None = thesis §4.2.1 test on ``rec``, True = all, or a (K,) mask. ``wd_state``: a `WarmStart`
    reused across calls on one batch.
    ``wd_chain``: the rows are consecutive states of one sequence (degradation study):
    each Wasserstein solve starts from the previous row's, over-relaxed (see
    `sinkhorn_cuboids`); True = two parallel segments, an int = segment length.
    ``wd_accelerate``: over-relaxed Sinkhorn on every solve (fewer iterations; equals POT
    to ~1e-7 where POT converges). A solve that does not converge (1000 iterations, or
    abandoned once its error, extrapolated, cannot reach 1e-9 in time) is solved again as
    POT, so the only values that differ from POT's are converged ones where POT stops at
    1000 iterations unconverged. Chains and ``wd_state`` solves are accelerated too.
    ``wd_solver``: ``"pot"`` (default: POT's iteration and its 1000-iteration cap, as above) or
    ``"converged"`` (`sinkhorn_converged_cuboids`: log-domain, run to `CONVERGED_TOL` with
    only the safety cap `SAFETY_MAX_ITER`; cold starts, ``wd_state``/``wd_chain``/``wd_accelerate``
    do not apply)."""
    if wd_solver not in WD_SOLVERS:
        raise ConfigError(
            f"{{parameter}} must be one of {', '.join(WD_SOLVERS)}; got {wd_solver!r}", parameter="wd_solver"
        )
    specs = ordered_specs(metrics)
    ps, ds = _check_thresholds(occ_thresholds, reg_dists)
    needs = set().union(*(s.needs for s in specs))
    g2, r2, n, scr = _prepare(gt, rec, ps, dkl="dkl" in needs, observed=observed)
    params = {
        "wd_state": wd_state,
        "wd_reg": wd_reg,
        "uwd_reg_m": uwd_reg_m,
        "wd_chain": wd_chain,
        "wd_accelerate": wd_accelerate,
        "wd_solver": wd_solver,
    }
    obs = _observed(observed, scr)
    inp = MetricInputs(g2, r2, n, float(res), scr, obs, ps, ds, "distances" in needs, params)
    out: dict[str, np.ndarray] = {}

    def emit(spec, i, j):  # the spec's columns at p̂ ps[i], d_r ds[j] (None: not per p̂ / d_r)
        p, d = (ps[i] if i is not None else None), (ds[j] if j is not None else None)
        for template, value in spec.compute(inp, i, j).items():
            out[column_name(template, p, d)] = value

    for i, p in enumerate(ps):
        out["n_gt"] = scr.n_gt
        out[f"n_rec@{fmt(p)}"] = scr.n_rec[:, i]
        for j in range(len(ds)):
            for spec in (s for s in specs if s.scope == "pd"):
                emit(spec, i, j)
        # the per-p̂ columns of the metrics on the distance pass first (AHD, AHD+DKL, then KAP):
        # the column order of the study tables written so far, which a resumed study must match
        for spec in sorted((s for s in specs if s.scope == "p"), key=lambda s: "distances" not in s.needs):
            emit(spec, i, None)
    for spec in (s for s in specs if s.scope == ""):
        emit(spec, None, None)
    return out


def evaluate_cuboids(
    cset,
    occ_thresholds=(0.8,),
    reg_dists=(0.05,),
    metrics=DEFAULT_METRICS,
    chunk: int = 512,
    progress=None,
    **options,
) -> dict[str, np.ndarray]:
    """Algorithm 1 on a `CuboidSet`: each metric on its cuboid set (`MetricSpec.cuboid_set`:
    U_occ, or U_empty for L1), worst case when unobserved. Columns not applicable to a
    cuboid's set are NaN. ``progress(k)`` is called with the number of cuboids finished
    after each chunk."""
    if cset.rec is None:
        raise MetricsError("the cuboid set has no reconstruction (reference-only); give a map to evaluate")
    ms = check_metrics(metrics)
    ps, ds = _check_thresholds(occ_thresholds, reg_dists)
    k = len(cset)
    cols = metric_columns(ms, ps, ds)
    table = {c: np.full(k, np.nan) for c in cols}
    table["n_gt"] = cset.n_gt
    for m in ms:
        table.update({c: np.zeros(k, np.int64) for c in METRICS[m].diagnostics})
    n_rec = {p: f"n_rec@{fmt(p)}" for p in ps}
    table.update({c: np.zeros(k, np.int64) for c in n_rec.values()})
    occ_metrics = tuple(m for m in ms if METRICS[m].cuboid_set == "occ")
    empty_metrics = tuple(m for m in ms if METRICS[m].cuboid_set == "empty")
    rows = np.flatnonzero(cset.occ)
    for s in range(0, len(rows), chunk):  # U_occ: the metrics (their screen also counts n_rec)
        r = rows[s : s + chunk]
        if occ_metrics:
            res = compute_metrics(
                cset.gt[r], cset.rec[r], cset.res, ps, ds, occ_metrics, cset.observed[r], **options
            )
            for c, v in res.items():
                if c in table and c != "n_gt":
                    table[c][r] = v
        else:
            _, scr = _l1_screen(cset.rec[r], cset.observed[r], ps)
            for i, p in enumerate(ps):
                table[n_rec[p]][r] = scr.n_rec[:, i]
        if progress is not None:
            progress(len(r))
    empty = np.flatnonzero(~cset.occ)
    for s in range(0, len(empty), 8 * chunk):  # U_empty: its metrics (and n_rec from the input check)
        r = empty[s : s + 8 * chunk]
        if empty_metrics:
            res = compute_metrics(
                cset.gt[r], cset.rec[r], cset.res, ps, ds, empty_metrics, cset.observed[r], **options
            )
            for c, v in res.items():
                if c in table and c != "n_gt":
                    table[c][r] = v
        else:
            _, scr = _l1_screen(cset.rec[r], cset.observed[r], ps)
            for i, p in enumerate(ps):
                table[n_rec[p]][r] = scr.n_rec[:, i]
        if progress is not None:
            progress(len(r))
    return table


def summarize(table: dict[str, np.ndarray], occ: np.ndarray, observed: np.ndarray) -> dict[str, dict]:
    """Statistics per column: over observed cuboids of the column's set (U_occ; L1: U_empty)."""
    out: dict[str, dict] = {}
    for c, v in table.items():
        spec = metric_of_column(c)
        sel = (~occ if spec is not None and spec.cuboid_set == "empty" else occ) & observed
        x = np.asarray(v, dtype=np.float64)[sel]
        x = x[np.isfinite(x)]
        if not len(x):
            out[c] = {"count": 0}
            continue
        q = np.percentile(x, [10, 50, 90])
        out[c] = {
            "count": int(len(x)),
            "mean": float(x.mean()),
            "std": float(x.std()),
            "min": float(x.min()),
            "p10": float(q[0]),
            "median": float(q[1]),
            "p90": float(q[2]),
            "max": float(x.max()),
        }
    return out
