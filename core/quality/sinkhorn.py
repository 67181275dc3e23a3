"""Entropic optimal transport between cuboids (WD_occ, WD_free; thesis §4.2.1, eq. 4.11), batched.

The cuboids' histograms live on an ``n×n×n`` voxel grid flattened as ``i·n² + j·n + k``
and the cost is the squared distance between voxel indices, so the Gibbs kernel
``K = exp(-M/reg)`` is the Kronecker product ``K1 ⊗ K1 ⊗ K1`` of one ``n×n`` matrix, and
``M∘K = D1⊗K1⊗K1 + K1⊗D1⊗K1 + K1⊗K1⊗D1`` with ``D1 = (i-i')²·K1``. One product with K
costs three ``n×n`` passes (3·n⁴ multiply-adds instead of n⁶).

`sinkhorn_cuboids` reproduces POT's ``ot.sinkhorn2(a, b, M, reg)`` (method
``sinkhorn_knopp``) step by step: start ``u = 1/N``, ``v = 1/N`` (or a warm start), per
iteration ``v = b / Kᵀu``, ``u = 1 / ((K/a) v)``, revert and stop on numerical errors,
every 10th iteration (0, 10, 20, ...) stop when ``‖v∘Kᵀu − b‖₂ < stopThr``; the value is
``⟨diag(u) K diag(v), M⟩``. Each cuboid of a batch stops at its own iteration, exactly as
one POT call per cuboid would.

`sinkhorn_unbalanced_cuboids` reproduces ``ot.unbalanced.sinkhorn_unbalanced2(a, b, M,
reg, reg_m)`` (``reg_type="kl"``, reference measure ``c = a bᵀ``, linear cost returned):
``u = (a / K v)^φ``, ``v = (b / Kᵀ u)^φ`` with ``φ = reg_m / (reg_m + reg)``, stop when the
mean relative change of u and v falls below ``stopThr`` (POT default 1e-6).

Warm starts: pass the `SinkhornState` of a previous call on the same batch (the
degradation study, where consecutive states differ by one voxel); the iteration then
starts from those scalings, as POT's ``warmstart=(log u, log v)``.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

from mapqual.core.base.errors import MetricsError

MASS_EPS = 1e-6  # added to every histogram element (reference code)
POT_MAX_ITER = 1000  # POT's sinkhorn2 default iteration cap
_TUNE_AT = 30  # accelerate: plain iterations before the contraction rate is measured
_GIVE_UP_AT = 150  # give_up: earliest iteration at which a stagnating solve is abandoned


@dataclass
class SinkhornState:
    """Scalings after a Sinkhorn run on a batch: ``u``, ``v`` (K, N) and iterations (K,)."""

    u: np.ndarray
    v: np.ndarray
    iterations: np.ndarray
    numerical_error: np.ndarray | None = None  # (K,) bool: stopped on NaN/inf
    stalled: np.ndarray | None = None  # (K,) bool: given up, projected not to converge

    def __len__(self) -> int:
        return int(self.u.shape[0])


def cost_matrix(n: int) -> np.ndarray:
    """Dense (n³, n³) squared voxel-index distance matrix (for peers and tests)."""
    idx = np.indices((n, n, n)).reshape(3, -1).T.astype(np.float64)
    return ((idx[:, None, :] - idx[None, :, :]) ** 2).sum(-1)


def _axis_kernels(n: int, reg: float) -> tuple[np.ndarray, np.ndarray]:
    g = np.arange(n, dtype=np.float64)
    d2 = (g[:, None] - g[None, :]) ** 2
    k1 = np.exp(d2 / (-reg))
    return np.ascontiguousarray(k1), np.ascontiguousarray(d2 * k1)  # symmetric, as `_pass10` needs


def transport_histograms(cuboids: np.ndarray, kind: str = "occ", normalise: bool = True) -> np.ndarray:
    """(K, N) float64 masses: ``max(2V−1, 0)`` (occ) or ``max(1−2V, 0)`` (free), + 1e-6, / sum."""
    c = np.asarray(cuboids, dtype=np.float64)
    v = c.reshape(len(c), int(np.prod(c.shape[1:], dtype=np.int64)))
    if kind == "occ":
        h = np.maximum(2.0 * v - 1.0, 0.0)
    elif kind == "free":
        h = np.maximum(1.0 - 2.0 * v, 0.0)
    else:
        raise MetricsError(f"Wasserstein kind {kind!r}; expected 'occ' or 'free'")
    h += MASS_EPS
    if normalise:
        h /= h.sum(axis=1, keepdims=True)
    return h


# --------------------------------------------------------------------------- kernels
@njit(cache=True, fastmath={"contract", "reassoc"})
def _pass(x, out, p, acc, n):
    """out[j, k, i] = Σ_i' p[i, i'] x[i', j, k]: one axis product, layout rotated.

    The reduction over i' runs in registers; three passes return to the original layout.
    ``acc`` is unused (kept for the call signature)."""
    nn = n * n
    for i in range(n):
        for jk in range(nn):
            s = 0.0
            for ip in range(n):
                s += p[i, ip] * x[ip * nn + jk]
            out[jk * n + i] = s


def _check_f64c(name, *arrays):
    for a in arrays:
        if not (isinstance(a, types.Array) and a.dtype == types.float64 and a.layout == "C"):
            raise TypingError(f"{name} takes C-contiguous float64 arrays, got {a}")


def _codegen_pass10(builder, xs, os_, ps, num=None, den=None, prev=None, alpha=None):
    """LLVM IR of `_pass10` (see there); with ``num``/``den`` the input is produced on the
    fly as `_scale` does — ``x = num / den``, or with ``prev``/``alpha`` the over-relaxed
    step — and stored to ``xs`` (the finiteness check is the caller's, see `_scale_apply`)."""
    f64 = ir.DoubleType()
    v4, v2 = ir.VectorType(f64, 4), ir.VectorType(f64, 2)
    i64, i32 = ir.IntType(64), ir.IntType(32)
    mad = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(v4, [v4, v4, v4]), "llvm.fmuladd.v4f64"
    )
    undef4, undef2 = ir.Constant(v4, ir.Undefined), ir.Constant(v2, ir.Undefined)

    def c64(v):
        return ir.Constant(i64, v)

    def mask(*lanes):
        return ir.Constant(ir.VectorType(i32, len(lanes)), list(lanes))

    def at(ptr, idx, ty):
        return builder.bitcast(builder.gep(ptr, [idx]), ty.as_pointer())

    cols = []
    for ip in range(10):
        tail = builder.load(at(ps, c64(ip * 10 + 8), v2), align=8)
        cols.append(
            (
                builder.load(at(ps, c64(ip * 10), v4), align=8),
                builder.load(at(ps, c64(ip * 10 + 4), v4), align=8),
                builder.shuffle_vector(tail, undef2, mask(0, 1, 0, 1)),
            )
        )
    zero = ir.Constant(v4, [0.0] * 4)
    if alpha is not None:  # w1 = 1 + α, w0 = 1 − α (`_scale`'s c1, c0) in both lanes
        one = ir.Constant(f64, 1.0)
        w1 = builder.shuffle_vector(
            builder.insert_element(undef2, builder.fadd(one, alpha), ir.Constant(i32, 0)), undef2, mask(0, 0)
        )
        w0 = builder.shuffle_vector(
            builder.insert_element(undef2, builder.fsub(one, alpha), ir.Constant(i32, 0)), undef2, mask(0, 0)
        )
    with cgutils.for_range(builder, c64(50)) as loop:
        jk = builder.mul(loop.index, c64(2))
        a0 = a1 = b0 = b1 = t = zero
        for ip in range(10):
            idx = builder.add(jk, c64(ip * 100))
            if num is None:
                xab = builder.load(at(xs, idx, v2), align=8)
            else:  # x = num / den (IEEE division, as `_scale`) or over-relaxed, two at a time
                h, kx = builder.load(at(num, idx, v2), align=8), builder.load(at(den, idx, v2), align=8)
                if alpha is None:
                    xab = builder.fdiv(h, kx)
                else:  # (h (w1 h + w0 d)) / (kx (w1 d + w0 h)), d = kx·prev
                    d = builder.fmul(kx, builder.load(at(prev, idx, v2), align=8))
                    top = builder.fmul(h, builder.fadd(builder.fmul(w1, h), builder.fmul(w0, d)))
                    xab = builder.fdiv(
                        top, builder.fmul(kx, builder.fadd(builder.fmul(w1, d), builder.fmul(w0, h)))
                    )
                builder.store(xab, at(xs, idx, v2), align=8)
            va = builder.shuffle_vector(xab, undef2, mask(0, 0, 0, 0))
            vb = builder.shuffle_vector(xab, undef2, mask(1, 1, 1, 1))
            vab = builder.shuffle_vector(xab, undef2, mask(0, 0, 1, 1))
            c0, c1, c2 = cols[ip]
            a0 = builder.call(mad, [c0, va, a0])
            a1 = builder.call(mad, [c1, va, a1])
            b0 = builder.call(mad, [c0, vb, b0])
            b1 = builder.call(mad, [c1, vb, b1])
            t = builder.call(mad, [c2, vab, t])
        base = builder.mul(jk, c64(10))
        builder.store(a0, at(os_, base, v4), align=8)
        builder.store(a1, at(os_, builder.add(base, c64(4)), v4), align=8)
        builder.store(
            builder.shuffle_vector(t, undef4, mask(0, 1)), at(os_, builder.add(base, c64(8)), v2), align=8
        )
        builder.store(b0, at(os_, builder.add(base, c64(10)), v4), align=8)
        builder.store(b1, at(os_, builder.add(base, c64(14)), v4), align=8)
        builder.store(
            builder.shuffle_vector(t, undef4, mask(2, 3)), at(os_, builder.add(base, c64(18)), v2), align=8
        )


@intrinsic
def _pass10(typingctx, x, out, p):
    """`_pass` for n = 10 (1 m cuboids of 0.1 m voxels), for SYMMETRIC ``p`` (K1 and D1
    are): ``out[jk·10 + i] = Σ_i' p[i', i]·x[i'·100 + jk]``, written as explicit 4-wide
    vector code (LLVM IR; numba's auto-vectoriser picks the jk axis and scatters the
    stores). Two jk per step: per i' one 2-wide load of x and five multiply-adds (outputs
    0–3 and 4–7 of each jk, and 8–9 of both jk in one vector) with the columns of ``p``
    (= its rows) held in registers; contiguous stores. Each output sums i' = 0..9 in
    order, as `_pass` does. Arrays: float64, C-contiguous (checked when compiled); sizes are
    not checked — x and out hold 1000 values, p is 10×10 (only `_apply3` and `_scale_apply`
    call it, for n = 10)."""
    _check_f64c("_pass10", x, out, p)

    def codegen(context, builder, signature, args):
        xs, os_, ps = (context.make_array(t)(context, builder, a).data for t, a in zip(signature.args, args))
        _codegen_pass10(builder, xs, os_, ps)
        return context.get_dummy_value()

    return types.void(x, out, p), codegen


@intrinsic
def _scale_pass10(typingctx, num, den, x, out, p):
    """``x = num / den`` (POT's plain half-step, `_scale` with α = 0) fused into the first
    `_pass10` of the product that follows: the divisions run while the multiply-adds do."""
    _check_f64c("_scale_pass10", num, den, x, out, p)

    def codegen(context, builder, signature, args):
        ns, ds, xs, os_, ps = (
            context.make_array(t)(context, builder, a).data for t, a in zip(signature.args, args)
        )
        _codegen_pass10(builder, xs, os_, ps, ns, ds)
        return context.get_dummy_value()

    return types.void(num, den, x, out, p), codegen


@njit(cache=True)
def _apply3(x, out, p0, p1, p2, t1, t2, acc, n):
    """out = (p0 ⊗ p1 ⊗ p2) x for x flattened i·n²+j·n+k (three rotating passes)."""
    if n == 10:  # the ignores: numba's stubs keep an intrinsic's typingctx parameter in its call
        _pass10(x, t1, p0)  # type: ignore[call-arg]
        _pass10(t1, t2, p1)
        _pass10(t2, out, p2)
    else:
        _pass(x, t1, p0, acc, n)
        _pass(t1, t2, p1, acc, n)
        _pass(t2, out, p2, acc, n)


@njit(cache=True)
def _transport_cost(u, v, k1, d1, t1, t2, t3, acc, n):
    """Σ_ab u_a (M∘K)_ab v_b with M∘K = D⊗K⊗K + K⊗D⊗K + K⊗K⊗D."""
    total = 0.0
    _apply3(v, t3, d1, k1, k1, t1, t2, acc, n)
    for q in range(u.size):
        total += u[q] * t3[q]
    _apply3(v, t3, k1, d1, k1, t1, t2, acc, n)
    for q in range(u.size):
        total += u[q] * t3[q]
    _apply3(v, t3, k1, k1, d1, t1, t2, acc, n)
    for q in range(u.size):
        total += u[q] * t3[q]
    return total


@njit(cache=True)
def _bad(x):
    for q in range(x.size):
        if not np.isfinite(x[q]):
            return True
    return False


@njit(cache=True, fastmath={"contract", "reassoc"}, error_model="numpy")
def _scale(num, kx, x, out, alpha):
    """One Sinkhorn half-step ``out = num / kx`` (alpha = 0: POT's step), or over-relaxed.

    Over-relaxed (alpha = ω − 1 > 0): with the plain ratio ``r = num / (kx·x)`` the new
    scaling is ``x·r·g(r)`` where ``g(r) = ((1+α) r + 1−α) / (1+α + (1−α) r)`` is the (1,1)
    Padé approximant of ``r^α`` at r = 1 — same fixed point, same linearisation (hence the
    same asymptotic rate as the geometric ``x·r^ω``), bounded steps far from it, and one
    division per entry like the plain step (no powers or roots).

    Returns Σ (out − out), which is 0 only when every entry is finite (vectorised check;
    reassociation alone cannot fold x − x). One branch per call, none per entry."""
    f = 0.0
    N = num.shape[0]
    if alpha == 0.0:
        for q in range(N):
            t = num[q] / kx[q]
            out[q] = t
            f += t - t
    else:
        c1 = 1.0 + alpha
        c0 = 1.0 - alpha
        for q in range(N):
            h = num[q]
            d = kx[q] * x[q]
            t = (h * (c1 * h + c0 * d)) / (kx[q] * (c1 * d + c0 * h))
            out[q] = t
            f += t - t
    return f


@intrinsic
def _relaxed_scale_pass10(typingctx, num, den, prev, x, out, p, alpha):
    """`_scale_pass10` for the over-relaxed step of `_scale` (α > 0, from ``prev``)."""
    _check_f64c("_relaxed_scale_pass10", num, den, prev, x, out, p)
    if alpha != types.float64:
        raise TypingError(f"_relaxed_scale_pass10: alpha must be float64, got {alpha}")

    def codegen(context, builder, signature, args):
        ns, ds, ps_, xs, os_, ps = (
            context.make_array(t)(context, builder, a).data for t, a in zip(signature.args[:6], args[:6])
        )
        _codegen_pass10(builder, xs, os_, ps, ns, ds, ps_, args[6])
        return context.get_dummy_value()

    return types.void(num, den, prev, x, out, p, alpha), codegen


@njit(cache=True)
def _scale_apply(num, den, x_prev, x, out, k1, t1, t2, acc, n, alpha):
    """``x`` = `_scale` (num / den, or over-relaxed from ``x_prev``), then ``out = K x``;
    returns 0.0 when every entry of ``x`` is finite, else NaN (`_scale`'s check). For n = 10
    the half-step is fused into the first pass (`_scale_pass10`, `_relaxed_scale_pass10`):
    the same formulas; the check is then ``out[0] − out[0]``: every entry of ``K x`` sums
    every entry of ``x`` (the three passes run over all of each line, without fast-math
    flags), so one infinite or NaN entry makes each of them infinite or NaN (inf · 0 is NaN
    too) — one subtraction instead of two operations per entry. (A finite ``x`` so large
    that ``K x`` overflows would count as not finite as well: POT's next step fails there.)"""
    if n == 10:
        if alpha == 0.0:  # the ignores: numba's stubs keep an intrinsic's typingctx parameter in its call
            _scale_pass10(num, den, x, t1, k1)  # type: ignore[call-arg]
        else:
            _relaxed_scale_pass10(num, den, x_prev, x, t1, k1, alpha)  # type: ignore[call-arg]
        _pass10(t1, t2, k1)
        _pass10(t2, out, k1)
        f = out[0]
        return f - f
    f = _scale(num, den, x_prev, x, alpha)
    _apply3(x, out, k1, k1, k1, t1, t2, acc, n)
    return f


@njit(cache=True, fastmath={"contract", "reassoc"})
def _marginal_error(v, ku, b):
    err = 0.0
    for q in range(v.shape[0]):
        e = v[q] * ku[q] - b[q]
        err += e * e
    return np.sqrt(err)


@njit(cache=True)
def _relaxation(eta, omega_max):
    """α = ω − 1 for Young's optimal relaxation ω = 2/(1+√(1−η)) at contraction rate η,
    capped at ``omega_max``."""
    om = 2.0 / (1.0 + np.sqrt(max(1.0 - eta, 0.0)))
    return max(0.0, min(om, omega_max) - 1.0)


@njit(cache=True)
def _back_off(alpha):
    """Less relaxation after an overshoot: halve α, down to the plain step."""
    return 0.0 if alpha < 0.2 else 0.5 * alpha


@njit(cache=True)
def _solve_one(
    u_io, v_io, a, b, k1, d1, n, max_iter, stop_thr, accelerate, omega_max, alpha_init=0.0, give_up=False
):
    """One cuboid from scalings (u_io, v_io), which receive the result. Double-buffered: a
    failed step keeps the last good iterate, as POT's revert. A zero of Kᵀu (POT's other stop)
    makes b/Kᵀu infinite, so the finiteness check covers it (b > 0). ``alpha_init`` > 0
    (accelerate only): start over-relaxed with α = ω − 1 as tuned on the previous state of a
    chain (no re-tuning).

    Accelerated, the stop test runs after every iteration (it costs 1/60 of one) and the
    relaxation is re-checked every 10. ``give_up`` (accelerate only): from iteration
    ``_GIVE_UP_AT`` on, stop when the error's decrease over the last 100 iterations,
    extrapolated, would not reach ``stop_thr`` within ``max_iter`` (some cuboids stagnate
    at an error floor above 1e-9 whatever the method; their caller solves them again as POT).
    Returns (cost, iterations, numerical error, α as tuned, gave up): the tuned α, not the
    one left after back-offs, is what the next state of a chain starts with (an overshoot
    on one state says little about the next; carrying the halved α made chains ~25 %
    slower)."""
    N = a.shape[0]
    u = u_io.copy()
    v = v_io.copy()
    un = np.empty(N)
    vn = np.empty(N)
    ku = np.empty(N)
    kv = np.empty(N)
    t1 = np.empty(N)
    t2 = np.empty(N)
    acc = np.empty(1)
    su = u.copy()
    sv = v.copy()
    numerr = False
    alpha = 0.0  # relaxation ω = 1 + α (0: plain Sinkhorn, POT's iteration)
    tuned = False
    alpha_tuned = 0.0
    if accelerate and alpha_init > 0.0:
        alpha = alpha_init
        alpha_tuned = alpha_init
        tuned = True
    prev_err = -1.0
    hist = np.empty(11)  # errors at the last 11 checkpoints (100 iterations apart, ends)
    nh = 0
    stalled = False
    _apply3(u, ku, k1, k1, k1, t1, t2, acc, n)
    done = 0
    for ii in range(max_iter):
        done = ii + 1
        fv = _scale_apply(b, ku, v, vn, kv, k1, t1, t2, acc, n, alpha)  # vn = b / Kᵀu; kv = K vn
        # un = a / kv (POT: 1 / ((K/a) v); one division instead of two); ku = K un (Kᵀ = K)
        fu = _scale_apply(a, kv, u, un, ku, k1, t1, t2, acc, n, alpha)
        if not (fu == 0.0 and fv == 0.0):
            if alpha == 0.0:  # POT: keep the previous iterate and stop
                numerr = True
                break
            u[:] = su  # over-relaxation overshot: back to the last checkpoint
            v[:] = sv
            alpha = _back_off(alpha)
            _apply3(u, ku, k1, k1, k1, t1, t2, acc, n)
            continue
        u, un = un, u
        v, vn = vn, v
        if ii % 10 == 0:
            err = _marginal_error(v, ku, b)
            if err < stop_thr:
                break
            if accelerate:
                if prev_err >= 0.0 and err > prev_err and alpha > 0.0:
                    u[:] = su
                    v[:] = sv
                    alpha = _back_off(alpha)
                    _apply3(u, ku, k1, k1, k1, t1, t2, acc, n)
                    err = prev_err
                elif not tuned and ii >= _TUNE_AT and 0.0 < err < prev_err:
                    alpha = _relaxation((err / prev_err) ** 0.1, omega_max)
                    alpha_tuned = alpha
                    tuned = True
                su[:] = u
                sv[:] = v
                prev_err = err
                if give_up:
                    hist[nh % 11] = err
                    nh += 1
                    if nh >= 11 and ii >= _GIVE_UP_AT:
                        rate = err / hist[nh % 11]  # over the last 100 iterations
                        if rate >= 1.0 or ii + 100.0 * np.log(err / stop_thr) / np.log(1.0 / rate) > max_iter:
                            stalled = True
                            break
        elif accelerate and _marginal_error(v, ku, b) < stop_thr:
            break
    u_io[:] = u
    v_io[:] = v
    return _transport_cost(u, v, k1, d1, t1, t2, kv, acc, n), done, numerr, alpha_tuned, stalled


@njit(cache=True, parallel=True)
def _sinkhorn_batch(
    A,
    B,
    U,
    V,
    k1,
    d1,
    n,
    max_iter,
    stop_thr,
    active,
    values,
    iters,
    numerr,
    accelerate,
    omega_max,
    give_up,
    stalled,
):
    for c in prange(A.shape[0]):
        if active[c]:
            values[c], iters[c], numerr[c], _, stalled[c] = _solve_one(
                U[c], V[c], A[c], B[c], k1, d1, n, max_iter, stop_thr, accelerate, omega_max, 0.0, give_up
            )


@njit(cache=True, parallel=True)
def _sinkhorn_chain(
    A,
    B,
    U,
    V,
    k1,
    d1,
    n,
    max_iter,
    stop_thr,
    active,
    values,
    iters,
    numerr,
    accelerate,
    omega_max,
    seg,
    give_up,
    stalled,
):
    """Rows seg[s]..seg[s+1]-1 form a chain: each row starts from the previous row's scalings
    (and, accelerated, from the relaxation tuned on the previous rows)."""
    for s in prange(seg.shape[0] - 1):
        alpha = 0.0
        for c in range(seg[s], seg[s + 1]):
            if c > seg[s]:
                U[c] = U[c - 1]
                V[c] = V[c - 1]
            if active[c]:
                values[c], iters[c], numerr[c], alpha, stalled[c] = _solve_one(
                    U[c],
                    V[c],
                    A[c],
                    B[c],
                    k1,
                    d1,
                    n,
                    max_iter,
                    stop_thr,
                    accelerate,
                    omega_max,
                    alpha,
                    give_up,
                )


@njit(cache=True, parallel=True)
def _sinkhorn_unbalanced_batch(A, B, U, V, k1, d1, n, fi, max_iter, stop_thr, active, values, iters, numerr):
    nb, N = A.shape
    for c in prange(nb):
        if not active[c]:
            continue
        a = A[c]
        b = B[c]
        u = U[c]
        v = V[c]
        w = np.empty(N)
        kw = np.empty(N)
        t1 = np.empty(N)
        t2 = np.empty(N)
        acc = np.empty(n * n)
        uprev = np.empty(N)
        vprev = np.empty(N)
        done = 0
        for ii in range(max_iter):
            done = ii + 1
            uprev[:] = u
            vprev[:] = v
            # K = K0 ∘ (a bᵀ):  (K v)_i = a_i (K0 (b∘v))_i
            for q in range(N):
                w[q] = b[q] * v[q]
            _apply3(w, kw, k1, k1, k1, t1, t2, acc, n)
            for q in range(N):
                u[q] = (a[q] / (a[q] * kw[q])) ** fi
            for q in range(N):
                w[q] = a[q] * u[q]
            _apply3(w, kw, k1, k1, k1, t1, t2, acc, n)
            zero = False
            for q in range(N):
                ktu = b[q] * kw[q]
                if ktu == 0.0:
                    zero = True
                v[q] = (b[q] / ktu) ** fi
            if zero or _bad(u) or _bad(v):
                u[:] = uprev
                v[:] = vprev
                numerr[c] = True
                break
            du = 0.0
            mu = 1.0
            dv = 0.0
            mv = 1.0
            for q in range(N):
                du = max(du, abs(u[q] - uprev[q]))
                mu = max(mu, abs(u[q]), abs(uprev[q]))
                dv = max(dv, abs(v[q] - vprev[q]))
                mv = max(mv, abs(v[q]), abs(vprev[q]))
            if 0.5 * (du / mu + dv / mv) < stop_thr:
                break
        iters[c] = done
        au = np.empty(N)
        for q in range(N):
            w[q] = b[q] * v[q]
            au[q] = a[q] * u[q]
        values[c] = _transport_cost(au, w, k1, d1, t1, t2, kw, acc, n)


# --------------------------------------------------------------------------- wrappers
def _check_batch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if a.ndim != 2 or a.shape != b.shape:
        raise MetricsError(
            f"Sinkhorn histograms must be two (K, n³) arrays of one shape; got {a.shape} and {b.shape}"
        )
    n = int(round(a.shape[1] ** (1.0 / 3.0)))
    if n**3 != a.shape[1] or n < 1:
        raise MetricsError(f"Sinkhorn histograms of length {a.shape[1]} are not n³ cuboids")
    if not (np.isfinite(a).all() and np.isfinite(b).all()) or (a <= 0).any() or (b <= 0).any():
        raise MetricsError("Sinkhorn histograms must be finite and strictly positive")
    return a, b, n


def _start(warm: SinkhornState | None, shape: tuple[int, int], init: float) -> tuple[np.ndarray, np.ndarray]:
    if warm is None:
        return np.full(shape, init), np.full(shape, init)
    if warm.u.shape != shape or warm.v.shape != shape:
        raise MetricsError(f"warm start of shape {warm.u.shape} does not match the batch {shape}")
    return np.array(warm.u, dtype=np.float64, order="C"), np.array(warm.v, dtype=np.float64, order="C")


@contextlib.contextmanager
def _dynamic_schedule():
    """Hand cuboids to threads one at a time: their iteration counts differ widely."""
    old = numba.set_parallel_chunksize(1)
    try:
        yield
    finally:
        numba.set_parallel_chunksize(old)


def _check_params(reg: float, max_iter: int, stop_thr: float) -> None:
    if not (np.isfinite(reg) and reg > 0):
        raise MetricsError(f"Sinkhorn regularisation must be > 0; got {reg!r}")
    if int(max_iter) < 1 or not (stop_thr > 0):
        raise MetricsError(f"Sinkhorn needs max_iter >= 1 and stop_thr > 0; got {max_iter!r}, {stop_thr!r}")


def sinkhorn_cuboids(
    a: np.ndarray,
    b: np.ndarray,
    reg: float = 1.0,
    max_iter: int = POT_MAX_ITER,
    stop_thr: float = 1e-9,
    warm: SinkhornState | None = None,
    active: np.ndarray | None = None,
    accelerate: bool = False,
    omega_max: float = 1.75,
    chain: bool | int = False,
    give_up: bool = False,
) -> tuple[np.ndarray, SinkhornState]:
    """Entropic OT cost per cuboid, as ``ot.sinkhorn2(a[i], b[i], cost_matrix(n), reg)``.

    ``a``, ``b``: (K, n³) histograms (each row sums to 1, strictly positive). ``active``:
    optional (K,) mask; inactive rows are skipped (value NaN, state copied from ``warm``).

    ``accelerate=False`` (default) is POT's iteration exactly. ``accelerate=True`` measures
    the contraction rate η of the plain iteration between the error checks at iterations
    20 and 30 (after the fast initial transient) and then over-relaxes both scalings,
    ``u ← u_prev·r·g(r)`` with ``r = u_plain/u_prev`` and ``g`` the (1,1) Padé form of
    ``r^(ω−1)`` (one division per entry, same rate as ``u_prev·r^ω``), with Young's
    ``ω = 2/(1+√(1−η))`` capped at ``omega_max``, backing off (halving ω − 1) to the last
    checkpoint whenever the marginal error grows or a step is not finite. In a chain
    the next state starts with the relaxation the previous one was tuned with. It
    stops on the same marginal error, so where POT converges values agree with it to ~1e-7
    relative (1.2e-7 at most on bench_metrics' tree cuboids) with fewer iterations — several
    times fewer on warm-started sequences (degradation study).

    ``chain``: the rows are consecutive states of one sequence (each differs from the
    previous one by a voxel or so). Each row then starts from the previous row's final
    scalings; the rows are cut into contiguous segments solved in parallel — ``True``
    means two segments, an int the segment length. Fixed segments keep the results
    independent of the number of threads.

    ``give_up`` (with ``accelerate``): stop a solve early when its error, extrapolated
    from the last 100 iterations, would not reach ``stop_thr`` within ``max_iter``; such
    rows are marked in ``state.stalled`` (their value is the unconverged iterate's) for the
    caller to solve again as POT does.
    """
    a, b, n = _check_batch(a, b)
    _check_params(reg, max_iter, stop_thr)
    k = a.shape[0]
    u, v = _start(warm, a.shape, 1.0 / a.shape[1])
    act = np.ones(k, dtype=np.bool_) if active is None else np.ascontiguousarray(active, dtype=np.bool_)
    values = np.full(k, np.nan)
    iters = np.zeros(k, dtype=np.int64)
    numerr = np.zeros(k, dtype=np.bool_)
    stalled = np.zeros(k, dtype=np.bool_)
    k1, d1 = _axis_kernels(n, float(reg))
    if k and chain:
        length = -(-k // 2) if chain is True else int(chain)
        if length < 1:
            raise MetricsError(f"chain segment length must be >= 1; got {chain!r}")
        seg = np.append(np.arange(0, k, length, dtype=np.int64), k)
        with _dynamic_schedule():
            _sinkhorn_chain(
                a,
                b,
                u,
                v,
                k1,
                d1,
                n,
                int(max_iter),
                float(stop_thr),
                act,
                values,
                iters,
                numerr,
                bool(accelerate),
                float(omega_max),
                seg,
                bool(give_up and accelerate),
                stalled,
            )
    elif k:
        with _dynamic_schedule():
            _sinkhorn_batch(
                a,
                b,
                u,
                v,
                k1,
                d1,
                n,
                int(max_iter),
                float(stop_thr),
                act,
                values,
                iters,
                numerr,
                bool(accelerate),
                float(omega_max),
                bool(give_up and accelerate),
                stalled,
            )
    return values, SinkhornState(u, v, iters, numerr, stalled)


def redo_unconverged_as_pot(
    a: np.ndarray,
    b: np.ndarray,
    values: np.ndarray,
    state: SinkhornState,
    reg: float = 1.0,
    active: np.ndarray | None = None,
) -> np.ndarray:
    """After an accelerated solve: the rows that did not converge (`POT_MAX_ITER` iterations,
    a failed step, or abandoned as stagnating) solved again as POT does (cold start, plain
    iteration), ``values`` and ``state`` updated in place, so an unconverged value is always
    POT's. ``active``: only these rows (default all). Returns the rows solved again."""
    assert state.numerical_error is not None and state.stalled is not None  # an accelerated solve's
    bad = (state.iterations >= POT_MAX_ITER) | state.numerical_error | state.stalled
    if active is not None:
        bad &= np.asarray(active, bool)
    again = np.flatnonzero(bad)
    if len(again):
        v2, s2 = sinkhorn_cuboids(a[again], b[again], reg=reg, max_iter=POT_MAX_ITER)
        values[again] = v2
        state.u[again], state.v[again], state.iterations[again] = s2.u, s2.v, s2.iterations
        state.numerical_error[again], state.stalled[again] = s2.numerical_error, False
    return again


def sinkhorn_unbalanced_cuboids(
    a: np.ndarray,
    b: np.ndarray,
    reg: float = 1.0,
    reg_m: float = 1.0,
    max_iter: int = 1000,
    stop_thr: float = 1e-6,
    warm: SinkhornState | None = None,
    active: np.ndarray | None = None,
) -> tuple[np.ndarray, SinkhornState]:
    """Unbalanced entropic OT linear cost, as ``ot.unbalanced.sinkhorn_unbalanced2(a, b, M, reg, reg_m)``."""
    a, b, n = _check_batch(a, b)
    _check_params(reg, max_iter, stop_thr)
    if not (np.isfinite(reg_m) and reg_m > 0):
        raise MetricsError(f"unbalanced OT marginal penalty reg_m must be > 0; got {reg_m!r}")
    k = a.shape[0]
    u, v = _start(warm, a.shape, 1.0)
    act = np.ones(k, dtype=np.bool_) if active is None else np.ascontiguousarray(active, dtype=np.bool_)
    values = np.full(k, np.nan)
    iters = np.zeros(k, dtype=np.int64)
    numerr = np.zeros(k, dtype=np.bool_)
    k1, d1 = _axis_kernels(n, float(reg))
    fi = float(reg_m) / (float(reg_m) + float(reg))
    if k:
        with _dynamic_schedule():
            _sinkhorn_unbalanced_batch(
                a, b, u, v, k1, d1, n, fi, int(max_iter), float(stop_thr), act, values, iters, numerr
            )
    return values, SinkhornState(u, v, iters, numerr)
