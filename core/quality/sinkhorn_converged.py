"""Entropic OT between cuboids solved to convergence: log-domain Sinkhorn with ε-scaling, batched.

The ``converged`` Wasserstein solver (``--wd-solver converged``; docs/quality.md). POT's
``sinkhorn2`` (and `sinkhorn_cuboids`, which reproduces it) stops after 1000 iterations
whether converged or not; on maps close to their reference many cuboids need more. This
solver runs the same Sinkhorn fixed point (same ``a``, ``b``, cost ``M`` = squared voxel-index
distance, ``reg``, value ``⟨γ, M⟩``) until the marginal error ``‖γᵀ1 − b‖₂`` is below
`CONVERGED_TOL`, with only a safety cap (`SAFETY_MAX_ITER`, far above need) that the caller
reports when hit.

Stabilised (log domain): the iterates are the dual potentials ``x = f/ε``, ``y = g/ε``, never
the scalings ``e^x``, ``e^y``; a half-step is ``y = log b − LSE_a(x_a − M_ab/ε)``. The
log-sum-exp runs through the separable kernel of `sinkhorn` (three ``n×n`` passes, the
hand-vectorised one for n = 10) on ``e^(x − max x)``: one exp and one log per entry per
half-step on top of POT's multiply-adds. Exact as long as the shifted sums do not underflow,
i.e. ``3(n−1)²/ε`` well inside float64's exponent range (checked: at most 600; n = 10, reg 1
gives 243).

ε-scaling (``stages`` > 0): stages ``ε = reg·2^s, …, 2·reg, reg``, potentials carried from
stage to stage, each coarse stage stopped at `STAGE_TOL`. Off by default (`EPS_STAGES` = 0):
at reg 1 on 1 m cuboids of 0.1 m voxels (costs 0–243) the iteration is not in the small-ε
regime where ε-scaling pays, and on 200 branch cuboids 2, 4 and 6 stages took 10–15 % more
iterations than none (docs/quality.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mapqual.core.base.errors import MetricsError
from mapqual.core.quality.sinkhorn import (
    _apply3,
    _axis_kernels,
    _check_batch,
    _dynamic_schedule,
    _transport_cost,
)

CONVERGED_TOL = 1e-9  # marginal error ‖γᵀ1 − b‖₂ to stop at: POT's sinkhorn2 stopThr
SAFETY_MAX_ITER = 100_000  # 100× POT's cap; reported when hit (docs/quality.md)
EPS_STAGES = 0  # ε-scaling stages before the target ε (measured not to pay at reg 1)
STAGE_TOL = 1e-6  # marginal error at which a coarse stage hands over to the next
MAX_SPREAD = 600.0  # largest 3(n−1)²/reg for which the shifted sums cannot underflow


@njit(cache=True, fastmath={"contract", "reassoc"}, error_model="numpy")
def _log_apply(x, out, k1, e, kx, t1, t2, acc, n):
    """out = log(K e^x) for the separable kernel ``k1⊗k1⊗k1``, shifted by max x."""
    m = x[0]
    for q in range(x.size):
        m = max(m, x[q])
    for q in range(x.size):
        e[q] = np.exp(x[q] - m)
    _apply3(e, kx, k1, k1, k1, t1, t2, acc, n)
    for q in range(x.size):
        out[q] = m + np.log(kx[q])


@njit(cache=True, fastmath={"contract", "reassoc"}, error_model="numpy")
def _error(y, z, b):
    """‖e^y ∘ (Kᵀe^x) − b‖₂ with z = log(Kᵀe^x): POT's marginal error."""
    s = 0.0
    for q in range(b.size):
        d = np.exp(y[q] + z[q]) - b[q]
        s += d * d
    return np.sqrt(s)


@njit(cache=True)
def _solve_log(a, b, k1s, d1, n, tol, stage_tol, max_iter, ratio):
    """One cuboid: (value, iterations, converged). ``k1s[s]``: the axis kernel of stage s
    (last = target ε); ``ratio``: ε_s / ε_{s+1}."""
    N = a.shape[0]
    la = np.log(a)
    lb = np.log(b)
    x = np.full(N, -np.log(N))
    y = np.empty(N)
    z = np.empty(N)
    w = np.empty(N)
    e = np.empty(N)
    kx = np.empty(N)
    t1 = np.empty(N)
    t2 = np.empty(N)
    acc = np.empty(1)
    done = 0
    ok = False
    ns = k1s.shape[0]
    for s in range(ns):
        k1 = k1s[s]
        last = s == ns - 1
        thr = tol if last else stage_tol
        if s > 0:
            for q in range(N):  # f = ε x kept: x at the new ε
                x[q] *= ratio
        _log_apply(x, z, k1, e, kx, t1, t2, acc, n)
        ok = False
        while done < max_iter:
            done += 1
            for q in range(N):
                y[q] = lb[q] - z[q]
            _log_apply(y, w, k1, e, kx, t1, t2, acc, n)
            for q in range(N):
                x[q] = la[q] - w[q]
            _log_apply(x, z, k1, e, kx, t1, t2, acc, n)
            if (done - 1) % 10 == 0 or not last:  # POT checks at iterations 1, 11, 21, ...
                err = _error(y, z, b)
                if not np.isfinite(err):
                    break
                if err < thr:
                    ok = True
                    break
        if done >= max_iter:  # the safety cap, in a coarse stage or the last
            ok = ok and last
            break
    # value ⟨γ, M⟩, γ = diag(e^x) K diag(e^y), computed on shifted scalings
    mx = x.max()
    my = y.max()
    u = np.exp(x - mx)
    v = np.exp(y - my)
    val = _transport_cost(u, v, k1s[ns - 1], d1, t1, t2, kx, acc, n) * np.exp(mx + my)
    return val, done, ok


@njit(cache=True, parallel=True)
def _converged_batch(A, B, k1s, d1, n, tol, stage_tol, max_iter, ratio, active, values, iters, conv):
    for c in prange(A.shape[0]):
        if active[c]:
            values[c], iters[c], conv[c] = _solve_log(A[c], B[c], k1s, d1, n, tol, stage_tol, max_iter, ratio)


def sinkhorn_converged_cuboids(
    a: np.ndarray,
    b: np.ndarray,
    reg: float = 1.0,
    tol: float = CONVERGED_TOL,
    max_iter: int = SAFETY_MAX_ITER,
    stages: int = EPS_STAGES,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Entropic OT cost per cuboid, converged: ``ot.sinkhorn2(a[i], b[i], M, reg)`` run until
    the marginal error is below ``tol`` (no 1000-iteration cap).

    ``a``, ``b``: (K, n³) histograms as `sinkhorn_cuboids`; ``stages``: ε-scaling stages
    before the target ε (0: none). Returns (values, iterations, converged): ``converged``
    False only where the safety cap ``max_iter`` was reached or a step was not finite
    (the caller warns). Inactive rows: value NaN, 0 iterations."""
    a, b, n = _check_batch(a, b)
    if not (np.isfinite(reg) and reg > 0):
        raise MetricsError(f"Sinkhorn regularisation must be > 0; got {reg!r}")
    if not (tol > 0) or int(max_iter) < 1 or int(stages) < 0:
        raise MetricsError(
            "converged Sinkhorn needs tol > 0, max_iter >= 1, stages >= 0; "
            f"got {tol!r}, {max_iter!r}, {stages!r}"
        )
    if 3.0 * (n - 1) ** 2 / reg > MAX_SPREAD:
        raise MetricsError(
            f"the converged Wasserstein solver handles cuboids up to 3(n−1)²/reg = {MAX_SPREAD:g}; "
            f"got n = {n}, reg {reg:g}: use a smaller cuboid or a larger regularisation"
        )
    k = a.shape[0]
    eps = [float(reg) * 2.0**s for s in range(int(stages), -1, -1)]
    k1s = np.ascontiguousarray(np.stack([_axis_kernels(n, e)[0] for e in eps]))
    d1 = _axis_kernels(n, float(reg))[1]
    act = np.ones(k, dtype=np.bool_) if active is None else np.ascontiguousarray(active, dtype=np.bool_)
    values = np.full(k, np.nan)
    iters = np.zeros(k, dtype=np.int64)
    conv = np.zeros(k, dtype=np.bool_)
    if k:
        with _dynamic_schedule():
            _converged_batch(
                a, b, k1s, d1, n, float(tol), STAGE_TOL, int(max_iter), 2.0, act, values, iters, conv
            )
    conv &= act
    return values, iters, conv
