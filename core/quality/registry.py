"""The metric registry: every per-cuboid metric (thesis §4.2.1 and its §7.2 extras) as one
`MetricSpec` in `METRICS`, name → spec, in table order.

A spec states every fact the rest of mapqual needs about a metric: its output columns,
whether higher is better (a *score*: COV, ACC, F-score, KAP; the rest are *errors*,
lower is better), its worst-case value (what an unobserved cuboid gets: thesis Algorithm 1
"maxMetrics"),
the cuboid set it is evaluated on (``U_occ``, or ``U_empty`` for L1), the shared passes it
needs, and its compute function. `mapqual.core.quality.metrics.compute_metrics` runs the
selected specs over one `MetricInputs`; the selection (`check_metrics`), the column lists
(`metric_columns`), the degradation analysis (score vs distance), the quality dataset
(which columns are errors), the report and the CLI option texts all read this registry.

Adding a metric: write its compute function below (and any new kernel in
`mapqual.core.quality.metric_kernels`) and add one `MetricSpec` to `METRICS`.

Column templates: ``{p}`` = each occupancy threshold p̂, ``{d}`` = each registration
distance d_r, both formatted with ``%g`` (`fmt`). All templates of one spec have the same
placeholders (its *scope*: ``"pd"``, ``"p"`` or ``""``). Column order, here and in
`compute_metrics`: per p̂ the ``"pd"`` columns (per d_r) then the ``"p"`` columns, then the
scalar ``U_occ`` columns, then the ``U_empty`` ones, each group in registry order.

Heavy kernels (numba) are imported inside the functions, so importing this module is
cheap (the CLI reads it to build its option texts).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mapqual.core.base.errors import MetricsError

if TYPE_CHECKING:  # pragma: no cover
    from mapqual.core.quality.metric_inputs import MetricInputs

SATURATION = 1e-12  # DKL saturation m (reference code)

WD_SOLVERS = ("pot", "converged")  # compute_metrics(wd_solver=...): POT's capped iteration (default), ...
NEEDS = ("surface", "distances", "dkl", "sinkhorn", "wd_reg", "uwd_reg_m")  # vocabulary of MetricSpec.needs
CUBOID_SETS = ("occ", "empty")


def fmt(x: float) -> str:
    return f"{float(x):g}"


# ------------------------------------------------------------------------- worst cases
def _zero(n: int, res: float) -> float:
    return 0.0


def _minus_one(n: int, res: float) -> float:
    return -1.0


def cuboid_diagonal(n: int, res: float) -> float:
    """The diagonal ``RES·√3`` of an ``n``-voxel cuboid (metres): AHD's worst case."""
    return n * float(res) * math.sqrt(3.0)


def _wd_worst(n: int, res: float) -> float:
    """WD's worst case ``3(n−1)²``: the squared index diagonal."""
    return 3.0 * (n - 1) ** 2


def _half_n(n: int, res: float) -> float:
    """L1's worst case ``0.5·N``: every voxel unknown."""
    return 0.5 * n**3


# ------------------------------------------------------------------------- compute functions
# Each returns {column template: (K,) array} for p̂ index ``i`` and d_r index ``j`` (None
# outside the metric's scope), templates as in its spec (then its diagnostics). numpy and
# the kernels are imported inside (this module is read by the CLI before any heavy import).
def _cov(inp: MetricInputs, i, j) -> dict:
    return {"cov@{p}@{d}": inp.cov_acc(i, j)[0]}


def _acc(inp: MetricInputs, i, j) -> dict:
    return {"acc@{p}@{d}": inp.cov_acc(i, j)[1]}


def _fscore(inp: MetricInputs, i, j) -> dict:
    import numpy as np

    cov, acc = inp.cov_acc(i, j)
    s = cov + acc
    return {"fscore@{p}@{d}": np.where(s > 0, 2.0 * cov * acc / np.where(s > 0, s, 1.0), 0.0)}


def _ahd(inp: MetricInputs, i, j) -> dict:
    return {"ahd@{p}": inp.ahd(i)}


def _kap(inp: MetricInputs, i, j) -> dict:
    from mapqual.core.quality.metric_kernels import kappa_from_counts

    scr = inp.scr
    return {"kap@{p}": kappa_from_counts(scr.tp[:, i], scr.n_rec[:, i], scr.n_gt, inp.N, inp.obs)}


def _ahd_dkl(inp: MetricInputs, i, j) -> dict:
    dkl_scale = inp.N * math.log((1.0 - SATURATION) / SATURATION)
    return {"ahd_dkl@{p}": 0.5 * inp.ahd(i) / cuboid_diagonal(inp.n, inp.res) + 0.5 * inp.dkl() / dkl_scale}


def _dkl(inp: MetricInputs, i, j) -> dict:
    return {"dkl": inp.dkl()}


def _wd(inp: MetricInputs, i, j) -> dict:
    import numpy as np

    from mapqual.core.quality.sinkhorn import (
        POT_MAX_ITER,
        redo_unconverged_as_pot,
        sinkhorn_cuboids,
        transport_histograms,
    )

    g2, r2, obs, par = inp.g2, inp.r2, inp.obs, inp.params
    wd_state, reg, chain = par.get("wd_state"), par.get("wd_reg", 1.0), par.get("wd_chain", False)
    out = {}
    if par.get("wd_solver", "pot") == "converged":  # log-domain, to the tolerance (sinkhorn_converged)
        from mapqual.core.quality.sinkhorn_converged import sinkhorn_converged_cuboids

        for kind in ("occ", "free"):
            key = f"wd_{kind}"
            a, b = transport_histograms(r2, kind), transport_histograms(g2, kind)
            val, iters, _ = sinkhorn_converged_cuboids(a, b, reg=reg, active=obs)
            out[key] = np.where(obs, val, _wd_worst(inp.n, inp.res))
            out[key + "_iter"] = np.where(obs, iters, 0).astype(np.int64)
        return out
    for kind in ("occ", "free"):
        key = f"wd_{kind}"
        warm = wd_state.states.get(key) if wd_state is not None else None
        if warm is not None and warm.u.shape != (len(g2), inp.N):
            warm = None
        a = transport_histograms(r2, kind)
        b = transport_histograms(g2, kind)
        fast = bool(par.get("wd_accelerate")) or bool(chain) or (wd_state is not None and wd_state.accelerate)
        val, st = sinkhorn_cuboids(
            a,
            b,
            reg=reg,
            max_iter=POT_MAX_ITER,
            warm=warm,
            active=obs,
            accelerate=fast,
            chain=chain,
            give_up=fast,
        )
        if fast:
            redo_unconverged_as_pot(a, b, val, st, reg, active=obs)
        out[key] = np.where(obs, val, _wd_worst(inp.n, inp.res))
        out[key + "_iter"] = np.where(obs, st.iterations, 0).astype(np.int64)
        if wd_state is not None:
            wd_state.states[key] = st
    return out


def _uwd(inp: MetricInputs, i, j) -> dict:
    import numpy as np

    from mapqual.core.quality.sinkhorn import sinkhorn_unbalanced_cuboids, transport_histograms

    g2, par = inp.g2, inp.params
    wd_state = par.get("wd_state")
    r_use = np.where(inp.obs[:, None], inp.r2, np.float32(0.5))
    out = {}
    for kind in ("occ", "free"):
        key = f"uwd_{kind}"
        warm = wd_state.states.get(key) if wd_state is not None else None
        if warm is not None and warm.u.shape != (len(g2), inp.N):
            warm = None
        a = transport_histograms(r_use, kind, normalise=False)
        b = transport_histograms(g2, kind, normalise=False)
        out[key], st = sinkhorn_unbalanced_cuboids(
            a, b, reg=par.get("wd_reg", 1.0), reg_m=par.get("uwd_reg_m", 1.0), warm=warm
        )
        if wd_state is not None:
            wd_state.states[key] = st
    return out


def _l1(inp: MetricInputs, i, j) -> dict:
    import numpy as np

    return {"l1": np.where(inp.obs, inp.r2.sum(axis=1, dtype=np.float64), _half_n(inp.n, inp.res))}


# ------------------------------------------------------------------------- the registry
@dataclass(frozen=True)
class MetricSpec:
    """One metric. ``worst``: its worst-case value from ``(n, res)``, or None when it depends
    on the reference (DKL, UWD, AHD+DKL: the metric's value on an all-unknown 0.5 cuboid).
    ``needs``: the shared passes and parameters it reads (`NEEDS`): ``distances`` (the
    surface pass also sums the mean nearest distances) and ``dkl`` (the screen also sums
    DKL) change what `compute_metrics` prepares; ``surface`` (counts within d_r, computed
    on first use), ``sinkhorn`` (an optimal-transport solve) and ``wd_reg``/``uwd_reg_m``
    (keyword parameters of `compute_metrics`) are informative.
    ``compute(inputs, i, j)``: {column template: (K,) array} at p̂ index ``i``, d_r index
    ``j`` (None outside its scope), from a `MetricInputs`.
    ``diagnostics``: further integer columns its compute function returns (not metrics)."""

    name: str
    columns: tuple[str, ...]
    higher_is_better: bool
    worst: Callable[[int, float], float] | None
    compute: Callable[[MetricInputs, int | None, int | None], dict]
    needs: frozenset = frozenset()
    cuboid_set: str = "occ"
    default: bool = True
    diagnostics: tuple[str, ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        scopes = {_scope(t) for t in self.columns}
        if len(scopes) != 1 or self.cuboid_set not in CUBOID_SETS or not set(self.needs) <= set(NEEDS):
            raise MetricsError(f"metric {self.name!r}: inconsistent spec {self!r}")

    @property
    def scope(self) -> str:
        """``"pd"`` (per p̂ and d_r), ``"p"`` (per p̂) or ``""`` (one column set per cuboid)."""
        return _scope(self.columns[0])

    def column_names(self, p: float | None = None, d: float | None = None) -> list[str]:
        return [column_name(t, p, d) for t in self.columns]


def _scope(template: str) -> str:
    return ("p" if "{p}" in template else "") + ("d" if "{d}" in template else "")


def column_name(template: str, p: float | None = None, d: float | None = None) -> str:
    """A column template filled in: ``column_name("cov@{p}@{d}", 0.8, 0.05)`` → ``cov@0.8@0.05``."""
    return template.format(p=fmt(p) if p is not None else "", d=fmt(d) if d is not None else "")


METRICS: dict[str, MetricSpec] = {
    s.name: s
    for s in (
        MetricSpec(
            "cov",
            columns=("cov@{p}@{d}",),
            higher_is_better=True,
            worst=_zero,
            compute=_cov,
            needs=frozenset({"surface"}),
            description="COV: fraction of U_gt with a U_rec voxel within d_r",
        ),
        MetricSpec(
            "acc",
            columns=("acc@{p}@{d}",),
            higher_is_better=True,
            worst=_zero,
            compute=_acc,
            needs=frozenset({"surface"}),
            description="ACC: fraction of U_rec with a U_gt voxel within d_r",
        ),
        MetricSpec(
            "ahd",
            columns=("ahd@{p}",),
            higher_is_better=False,
            worst=cuboid_diagonal,
            compute=_ahd,
            needs=frozenset({"distances"}),
            description="AHD: average Hausdorff distance (m)",
        ),
        MetricSpec(
            "kap",
            columns=("kap@{p}",),
            higher_is_better=True,
            worst=_minus_one,
            compute=_kap,
            description="KAP: Cohen's kappa of rec > p̂ against gt",
        ),
        MetricSpec(
            "dkl",
            columns=("dkl",),
            higher_is_better=False,
            worst=None,
            compute=_dkl,
            needs=frozenset({"dkl"}),
            description="DKL: summed Bernoulli Kullback-Leibler divergence",
        ),
        MetricSpec(
            "wd",
            columns=("wd_occ", "wd_free"),
            higher_is_better=False,
            worst=_wd_worst,
            compute=_wd,
            needs=frozenset({"sinkhorn", "wd_reg"}),
            diagnostics=("wd_occ_iter", "wd_free_iter"),
            description="WD: entropic Wasserstein distance of the occupied / free histograms",
        ),
        MetricSpec(
            "l1",
            columns=("l1",),
            higher_is_better=False,
            worst=_half_n,
            compute=_l1,
            cuboid_set="empty",
            description="L1: summed occupancy on U_empty",
        ),
        MetricSpec(
            "fscore",
            columns=("fscore@{p}@{d}",),
            higher_is_better=True,
            worst=_zero,
            compute=_fscore,
            needs=frozenset({"surface"}),
            default=False,
            description="F-score 2·COV·ACC/(COV+ACC) (Tanks and Temples)",
        ),
        MetricSpec(
            "ahd_dkl",
            columns=("ahd_dkl@{p}",),
            higher_is_better=False,
            worst=None,
            compute=_ahd_dkl,
            needs=frozenset({"distances", "dkl"}),
            default=False,
            description="½·AHD/(RES√3) + ½·DKL/(N·log((1−m)/m)), each in [0, 1]",
        ),
        MetricSpec(
            "uwd",
            columns=("uwd_occ", "uwd_free"),
            higher_is_better=False,
            worst=None,
            compute=_uwd,
            needs=frozenset({"sinkhorn", "wd_reg", "uwd_reg_m"}),
            default=False,
            description="UWD: unbalanced entropic optimal transport of the unnormalised masses",
        ),
    )
}

DEFAULT_METRICS = tuple(m for m, s in METRICS.items() if s.default)  # eval-metrics' default selection
EXTRA_METRICS = tuple(m for m, s in METRICS.items() if not s.default)
ALL_METRICS = DEFAULT_METRICS + EXTRA_METRICS


# ------------------------------------------------------------------------- lookups
def check_metrics(metrics) -> tuple[str, ...]:
    """A metric selection (comma string or names; ``"all"``) as a tuple of registry names."""
    if isinstance(metrics, str):
        metrics = [s.strip() for s in metrics.split(",") if s.strip()]
    metrics = tuple(metrics)
    if metrics == ("all",):  # defaults first, then the extras (read now: the registry may have grown)
        return tuple(sorted(METRICS, key=lambda m: not METRICS[m].default))
    bad = [m for m in metrics if m not in METRICS]
    if bad or not metrics:
        known = ", ".join(check_metrics("all"))
        raise MetricsError(f"unknown metric(s) {bad or metrics!r}; expected a subset of {known} (or 'all')")
    return metrics


def ordered_specs(metrics) -> list[MetricSpec]:
    """The specs of a selection in column order: registry order, ``U_empty`` metrics last."""
    ms = set(check_metrics(metrics))
    specs = [s for s in METRICS.values() if s.name in ms]
    return sorted(specs, key=lambda s: s.cuboid_set == "empty")


def metric_columns(metrics=DEFAULT_METRICS, occ_thresholds=(0.8,), reg_dists=(0.05,)) -> list[str]:
    """The output column names for a metric selection, in table order."""
    specs = ordered_specs(metrics)
    cols: list[str] = []
    for p in occ_thresholds:
        for d in reg_dists:
            cols += [c for s in specs if s.scope == "pd" for c in s.column_names(p, d)]
        cols += [c for s in specs if s.scope == "p" for c in s.column_names(p)]
    cols += [c for s in specs if s.scope == "" for c in s.column_names()]
    return cols


def metric_of_column(column: str) -> MetricSpec | None:
    """The spec whose column ``column`` is (``ahd@0.8`` → ahd, ``uwd_occ`` → uwd); None for
    anything else (counts, diagnostics such as ``wd_occ_iter``, other tables' columns)."""
    head = str(column).split("@")[0].lower()
    return next((s for s in METRICS.values() for t in s.columns if t.split("@")[0] == head), None)


def worst_case(n: int, res: float) -> dict[str, float]:
    """Worst-case values that do not depend on the cuboid's content, per column head
    (``cov``, ``ahd``, ``wd_occ``, ...)."""
    return {
        t.split("@")[0]: s.worst(n, res) for s in METRICS.values() if s.worst is not None for t in s.columns
    }


def error_metric_names() -> str:
    """The lower-is-better metrics as text, for messages: ``ahd, dkl, wd_occ, ...; l1 for U_empty``."""
    heads = [t.split("@")[0] for s in METRICS.values() if not s.higher_is_better for t in s.columns]
    empty = [h for h in heads if getattr(metric_of_column(h), "cuboid_set", None) == "empty"]
    occ = [h for h in heads if h not in empty]
    return ", ".join(occ) + (f"; {', '.join(empty)} for U_empty" if empty else "")
