"""Compiled kernels behind `mapqual.core.quality.metrics`, batched over (K, n³) float32 cuboids.

- `screen`: one pass per cuboid for the input check (NaN / outside [0, 1]), the observed
  test (thesis §4.2.1) and the confusion counts (TP, n_rec per threshold, n_gt) behind KAP and,
  for ``d_r < res``, COV/ACC. For uint8 references and cuboids of a multiple of 8 voxels
  (n even) the pass is explicit 8-wide vector code (`_count8`, `_keys8`: numba intrinsics
  emitting LLVM IR); otherwise, and to count invalid entries, numba's loop.
- `nearest_counts`: nearest-voxel statistics in both directions (COV, ACC, AHD): exact
  squared voxel-index distances (small integers) by a vectorised brute-force scan of the
  other set's voxel list, or for large sets a scan of all offsets in increasing distance.
- `dkl_sums`: DKL per cuboid, summed per distinct probability value where the batch holds
  few of them (maps: free/occupied clamping, unknown 0.5), per voxel otherwise.

Comparisons of float32 probabilities with float64 thresholds are exact: ``r > p`` is
evaluated as ``r > t`` with ``t`` the largest float32 ``<= p`` (see `f32_below`).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from llvmlite import ir
from numba import get_num_threads, njit, prange, types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

from mapqual.core.base.errors import MetricsError

_DIST_TOL = 1e-9  # d <= d_r tested as d² <= (d_r/res)²·(1 + 1e-9)
_BRUTE_MAX = 256  # targets scanned as a list up to this size, else offsets in distance order
_MAX_VOXELS = 1 << 24  # counts are accumulated in float32 lanes (exact below 2**24)


@functools.lru_cache(maxsize=256)
def f32_below(x: float) -> np.float32:
    """The largest float32 ``<= x``: for float32 ``r``, ``r > x ⟺ r > t`` and ``r <= x ⟺ r <= t``."""
    t = np.float32(x)
    if float(t) > x:
        t = np.nextafter(t, np.float32(-np.inf))
    return np.float32(t)


@functools.lru_cache(maxsize=256)
def f32_above(x: float) -> np.float32:
    """The smallest float32 ``>= x``: for float32 ``r``, ``r >= x ⟺ r >= t``."""
    t = np.float32(x)
    if float(t) < x:
        t = np.nextafter(t, np.float32(np.inf))
    return np.float32(t)


def _check_size(n_vox: int) -> None:
    if n_vox >= _MAX_VOXELS:
        raise MetricsError(f"cuboids of {n_vox} voxels: at most 2**24 - 1 voxels per cuboid are supported")


def as_gt(g2: np.ndarray) -> np.ndarray:
    """gt cuboids as the kernels take them: bool/uint8 as C-contiguous uint8 (1 byte per
    voxel instead of 4), anything else as float32. uint8 gt is binary for every metric:
    a non-zero voxel is occupied (``g > 0.5`` for integers) and, saturated to
    ``[m, 1−m]`` as DKL does, every non-zero value is ``1 − m``; WD takes the raw values
    either way."""
    g2 = np.asarray(g2)
    if g2.dtype == np.bool_:
        return np.ascontiguousarray(g2).view(np.uint8)
    if g2.dtype == np.uint8:
        return np.ascontiguousarray(g2)
    return np.ascontiguousarray(g2, dtype=np.float32)


def _gt_consts(g2: np.ndarray):
    """(threshold, 0, 1) in the dtype of ``g2``: a voxel is occupied when ``g > threshold``
    (uint8: ``g > 0``, float32: ``g > 0.5``). A voxel counts as binary for DKL unless
    ``0 < g < 1``: saturated to [m, 1−m], ``g <= 0`` is m and ``g >= 1`` is 1 − m exactly
    as 0 and 1 are (so uint8 gt is always binary)."""
    if g2.dtype == np.uint8:
        return np.uint8(0), np.uint8(0), np.uint8(1)
    return np.float32(0.5), np.float32(0.0), np.float32(1.0)


def _gbits(g2: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """float32 gt as int32 bit patterns (log-cache keys). uint8 gt is binary and needs none:
    the (same-shaped) rec bits stand in, never read."""
    if g2.dtype == np.float32:
        return g2.view(np.int32)
    return r2.view(np.int32)


# ------------------------------------------------------------------------- screen
_LANES = 8  # `_count8`: voxels per step
_ONE_BITS = 0x3F800000  # float32 1.0: for entries >= +0, bit patterns order as the values
_ONE_BITS_I32 = np.int32(_ONE_BITS)
_NEG_ZERO_I32 = np.int32(-(2**31))  # bits of −0.0


@intrinsic
def _count8(typingctx, g, r, t, lo, hi, out):
    """Counts of one cuboid for `screen`, written as explicit 8-wide vector code (LLVM IR):
    out[0] = n_gt (``g != 0``), out[1] = n_rec (``r > t``), out[2] = TP, out[3] = 1 unless
    every ``r`` lies in [+0, 1] (unsigned maximum of the bit patterns ``<= 1.0``'s: NaN, negative
    values and −0.0 fail), out[4] = 1 if some ``r <= lo`` or ``r >= hi`` (from the minimum and
    maximum). Per step: one 8-wide load of ``r``, one of ``g``, two compares to masks,
    three masked vector increments and an unsigned min/max — about half the instructions of
    numba's own vectorisation of `_screen_one`, whose float32 lane sums it replaces.

    ``g``: uint8, ``r``: float32, ``out``: int64, 1-D C-contiguous (checked when compiled);
    float32 ``g`` compiles to ``out[3] = 1`` (not handled: the caller's exact loop runs).
    Sizes are not checked: ``r.size`` must be a multiple of 8, ``g.size >= r.size``, ``out.size >= 5``."""
    for name, a, dt in (("g", g, None), ("r", r, types.float32), ("out", out, types.int64)):
        if not (
            isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C" and (dt is None or a.dtype == dt)
        ):
            raise TypingError(
                f"_count8: {name} must be a 1-D C-contiguous array{'' if dt is None else f' of {dt}'}, got "
                f"{a}"
            )
    for name, x in (("t", t), ("lo", lo), ("hi", hi)):
        if x != types.float32:
            raise TypingError(f"_count8: {name} must be float32, got {x}")
    handled = g.dtype == types.uint8

    def codegen(context, builder, sig, args):
        ga, ra, oa = (context.make_array(sig.args[k])(context, builder, args[k]) for k in (0, 1, 5))
        i64, i32, i8 = ir.IntType(64), ir.IntType(32), ir.IntType(8)
        W = _LANES
        vf, vi, vb = ir.VectorType(ir.FloatType(), W), ir.VectorType(i32, W), ir.VectorType(i8, W)

        def put(k, v):
            builder.store(v, builder.gep(oa.data, [ir.Constant(i64, k)]))

        if not handled:
            put(3, ir.Constant(i64, 1))
            return context.get_dummy_value()

        def splat(x):
            v = builder.insert_element(ir.Constant(vf, ir.Undefined), x, ir.Constant(i32, 0))
            return builder.shuffle_vector(v, ir.Constant(vf, ir.Undefined), ir.Constant(vi, [0] * W))

        tv = splat(args[2])
        zero_b, one_i = ir.Constant(vb, [0] * W), ir.Constant(vi, [1] * W)
        accs = [cgutils.alloca_once_value(builder, ir.Constant(vi, [0] * W)) for _ in range(3)]
        vmax = cgutils.alloca_once_value(builder, ir.Constant(vi, [0] * W))
        vmin = cgutils.alloca_once_value(builder, ir.Constant(vi, [-1] * W))
        steps = builder.udiv(builder.extract_value(ra.shape, 0), ir.Constant(i64, W))
        with cgutils.for_range(builder, steps) as loop:
            off = builder.mul(loop.index, ir.Constant(i64, W))
            rv = builder.load(builder.bitcast(builder.gep(ra.data, [off]), vf.as_pointer()), align=4)
            gv = builder.load(builder.bitcast(builder.gep(ga.data, [off]), vb.as_pointer()), align=1)
            mg = builder.icmp_unsigned("!=", gv, zero_b)
            mr = builder.fcmp_ordered(">", rv, tv)
            for acc, m in zip(accs, (mg, mr, builder.and_(mg, mr))):  # masked increments
                x = builder.load(acc)
                builder.store(builder.select(m, builder.add(x, one_i), x), acc)
            bits = builder.bitcast(rv, vi)
            mx, mn = builder.load(vmax), builder.load(vmin)
            builder.store(builder.select(builder.icmp_unsigned(">", bits, mx), bits, mx), vmax)
            builder.store(builder.select(builder.icmp_unsigned("<", bits, mn), bits, mn), vmin)

        def reduce(v, op):
            out_ = builder.extract_element(v, ir.Constant(i32, 0))
            for k in range(1, W):
                e = builder.extract_element(v, ir.Constant(i32, k))
                out_ = (
                    builder.add(out_, e)
                    if op == "+"
                    else builder.select(builder.icmp_unsigned(op, e, out_), e, out_)
                )
            return out_

        for k, acc in enumerate(accs):
            put(k, builder.zext(reduce(builder.load(acc), "+"), i64))
        umax, umin = reduce(builder.load(vmax), ">"), reduce(builder.load(vmin), "<")
        put(3, builder.zext(builder.icmp_unsigned(">", umax, ir.Constant(i32, _ONE_BITS)), i64))
        f32 = ir.FloatType()
        obs = builder.or_(
            builder.fcmp_ordered("<=", builder.bitcast(umin, f32), args[3]),
            builder.fcmp_ordered(">=", builder.bitcast(umax, f32), args[4]),
        )
        put(4, builder.zext(obs, i64))
        return context.get_dummy_value()

    return types.void(g, r, t, lo, hi, out), codegen


@intrinsic
def _keys8(typingctx, g, rb, keys, out):
    """DKL's dictionary counts of one cuboid, as explicit 8-wide vector code (LLVM IR): for
    each of the ``D = keys.size`` (1 to `_MAX_KEYS`, distinct) int32 bit patterns, out[2j] =
    entries of ``rb`` equal to ``keys[j]`` and out[2j+1] = those with ``g != 0`` (for the
    last key: the voxels with ``g != 0`` not counted at the others — exact when out[2D], the
    entries equal to no key, is 0). Per step one compare per key on all entries and one on
    those with ``g != 0`` (the others replaced by a NaN pattern, which no key has), summed as
    −1/0 lanes; one specialised loop per D. ``g``: uint8 (other dtypes compile to out[2D] =
    ``rb.size``), ``rb``, ``keys``: int32, ``out``: int64, 1-D C-contiguous (checked when
    compiled); sizes are not checked (``rb.size`` a
    multiple of 8, ``g.size >= rb.size``, ``out.size >= 2D + 1``)."""
    for name, a, dt in (
        ("g", g, None),
        ("rb", rb, types.int32),
        ("keys", keys, types.int32),
        ("out", out, types.int64),
    ):
        if not (
            isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C" and (dt is None or a.dtype == dt)
        ):
            raise TypingError(
                f"_keys8: {name} must be a 1-D C-contiguous array{'' if dt is None else f' of {dt}'}, got {a}"
            )
    handled = g.dtype == types.uint8

    def codegen(context, builder, sig, args):
        ga, ra, ka, oa = (context.make_array(t)(context, builder, a) for t, a in zip(sig.args, args))
        i64, i32, i8 = ir.IntType(64), ir.IntType(32), ir.IntType(8)
        W = _LANES
        vi, vb = ir.VectorType(i32, W), ir.VectorType(i8, W)
        n = builder.extract_value(ra.shape, 0)
        n_keys = builder.extract_value(ka.shape, 0)
        if (
            not handled
        ):  # float32 g: "no entry matched" (`_screen_kernel` never gets here: `_count8` declines first)
            builder.store(n, builder.gep(oa.data, [builder.mul(n_keys, ir.Constant(i64, 2))]))
            return context.get_dummy_value()
        steps = builder.udiv(n, ir.Constant(i64, W))
        zero_b, zero_i, all_i = ir.Constant(vb, [0] * W), ir.Constant(vi, [0] * W), ir.Constant(vi, [-1] * W)

        def put(k, v):
            builder.store(v, builder.gep(oa.data, [ir.Constant(i64, k)]))

        def reduce(v):
            tot = builder.extract_element(v, ir.Constant(i32, 0))
            for k in range(1, W):
                tot = builder.add(tot, builder.extract_element(v, ir.Constant(i32, k)))
            return builder.neg(builder.sext(tot, i64))

        for d in range(1, _MAX_KEYS + 1):
            with builder.if_then(builder.icmp_unsigned("==", n_keys, ir.Constant(i64, d))):
                kv = []
                for j in range(d):
                    x = builder.load(builder.gep(ka.data, [ir.Constant(i64, j)]))
                    v = builder.insert_element(ir.Constant(vi, ir.Undefined), x, ir.Constant(i32, 0))
                    kv.append(
                        builder.shuffle_vector(v, ir.Constant(vi, ir.Undefined), ir.Constant(vi, [0] * W))
                    )
                acc = [
                    cgutils.alloca_once_value(builder, zero_i) for _ in range(2 * d)
                ]  # [2d - 1]: all g != 0
                with cgutils.for_range(builder, steps) as loop:
                    off = builder.mul(loop.index, ir.Constant(i64, W))
                    bits = builder.load(
                        builder.bitcast(builder.gep(ra.data, [off]), vi.as_pointer()), align=4
                    )
                    gm = builder.sext(
                        builder.icmp_unsigned(
                            "!=",
                            builder.load(
                                builder.bitcast(builder.gep(ga.data, [off]), vb.as_pointer()), align=1
                            ),
                            zero_b,
                        ),
                        vi,
                    )
                    bits_g = builder.or_(
                        bits, builder.xor(gm, all_i)
                    )  # the bits where g != 0, else a NaN pattern
                    pairs = [(acc[2 * j], bits, kv[j]) for j in range(d)] + [
                        (acc[2 * j + 1], bits_g, kv[j]) for j in range(d - 1)
                    ]
                    for a, x, key in pairs:
                        builder.store(
                            builder.add(builder.load(a), builder.sext(builder.icmp_signed("==", x, key), vi)),
                            a,
                        )
                    builder.store(builder.add(builder.load(acc[2 * d - 1]), gm), acc[2 * d - 1])
                matched = ir.Constant(i64, 0)
                occ_rest = reduce(builder.load(acc[2 * d - 1]))
                for j in range(d):
                    v = reduce(builder.load(acc[2 * j]))
                    put(2 * j, v)
                    matched = builder.add(matched, v)
                    if j < d - 1:
                        w = reduce(builder.load(acc[2 * j + 1]))
                        put(2 * j + 1, w)
                        occ_rest = builder.sub(occ_rest, w)
                put(2 * d - 1, occ_rest)
                put(2 * d, builder.sub(n, matched))  # the keys are distinct
        return context.get_dummy_value()

    return types.void(g, rb, keys, out), codegen


@njit(cache=True, fastmath={"reassoc", "contract"})
def _screen_one(g, r, thr, lo, hi, want_obs, ghalf, tp, nrec, c, o, store_o):
    """One cuboid, one pass (float32 lanes, exact counts; no NaN assumptions): TP/n_rec at
    ``thr[0]`` (row ``c`` of ``tp``/``nrec``), and returned: n_gt, entries NaN or outside
    [0, 1], entries ``<= lo`` or ``>= hi`` (only ``want_obs``). With ``store_o`` the 0/1 gt occupancy goes to
    ``o`` (for DKL). Further thresholds take one more pass each over the (cached) cuboid."""
    one = np.float32(1.0)
    zero = np.float32(0.0)
    t0 = thr[0]
    s_g = zero
    s_r = zero
    s_tp = zero
    s_bad = zero
    s_obs = zero
    for k in range(g.shape[0]):
        gk = g[k]
        rk = r[k]
        ok = one if gk > ghalf else zero
        x = one if rk > t0 else zero
        if store_o:
            o[k] = ok
        s_g += ok
        s_r += x
        s_tp += ok * x
        s_bad += zero if (rk >= zero) & (rk <= one) else one
        if want_obs:
            s_obs += one if (rk <= lo) | (rk >= hi) else zero
    nrec[c, 0] = np.int64(s_r)
    tp[c, 0] = np.int64(s_tp)
    for j in range(1, thr.shape[0]):
        tj = thr[j]
        s_r = zero
        s_tp = zero
        for k in range(g.shape[0]):
            ok = one if g[k] > ghalf else zero
            x = one if r[k] > tj else zero
            s_r += x
            s_tp += ok * x
        nrec[c, j] = np.int64(s_r)
        tp[c, j] = np.int64(s_tp)
    return s_g, s_bad, s_obs


@njit(cache=True, parallel=True)
def _screen_kernel(
    gv,
    rv,
    gbits,
    rbits,
    thr,
    lo,
    hi,
    want_obs,
    ghalf,
    gzero,
    gone,
    check_bin,
    want_dkl,
    keys,
    key_p,
    key_h,
    m,
    logs,
    block,
    tp,
    nrec,
    ngt,
    nbad,
    nobs,
    dkl,
):
    """`_screen_one` per cuboid and, with ``want_dkl``, `_dkl_one` on the same (now cached)
    cuboid for those without invalid entries."""
    nb, N = gv.shape
    nblk = (nb + block - 1) // block
    L = _LOG_CACHE if want_dkl else 1
    M = N if want_dkl else 1
    fast = N % _LANES == 0  # float32 gt: `_count8` declines (cnt[3] = 1)
    D = keys.shape[0]
    key_f = keys.view(np.float32)
    P = thr.shape[0]
    for bi in prange(nblk):
        o = np.empty(M, np.float32)
        o2 = np.empty(M, np.float32)
        pk = np.full(L, -1, np.int32)
        ph = np.empty(L)
        gk = np.full(L, -1, np.int32)
        gl = np.empty(L)
        gl1 = np.empty(L)
        cnt = np.zeros(5, np.int64)
        kc = np.zeros(2 * D + 1, np.int64)
        for c in range(bi * block, min(nb, (bi + 1) * block)):
            if fast and want_dkl and D > 0 and not check_bin:  # uint8 gt (float32: `_keys8` declines)
                _keys8(gv[c], rbits[c], keys, kc)  # type: ignore[call-arg]  # numba stubs: typingctx
                if kc[2 * D] == 0:  # every voxel holds a dictionary value: all counts follow from the keys'
                    _from_key_counts(kc, D, key_f, thr, lo, hi, want_obs, c, tp, nrec, ngt, nbad, nobs)
                    dkl[c] = _dkl_counted(kc, D, N, np.float32(ngt[c]), key_p, key_h, logs)
                    continue
            if fast:
                _count8(gv[c], rv[c], thr[0], lo, hi, cnt)  # type: ignore[call-arg]  # numba stubs: typingctx
                if cnt[3] == 0:  # every entry in [+0, 1]; else the exact loop below counts them
                    ngt[c] = cnt[0]
                    nrec[c, 0] = cnt[1]
                    tp[c, 0] = cnt[2]
                    nbad[c] = 0
                    nobs[c] = cnt[4] if want_obs else 0
                    for j in range(1, P):
                        _count8(gv[c], rv[c], thr[j], lo, hi, cnt)
                        nrec[c, j] = cnt[1]
                        tp[c, j] = cnt[2]
                    if not want_dkl:
                        continue
                    for k in range(N):  # else the voxel loop of `_dkl_one` (uint8 gt: binary)
                        o[k] = np.float32(1.0) if gv[c, k] != 0 else np.float32(0.0)
                    dkl[c] = _dkl_one(
                        gv[c],
                        rv[c],
                        gbits[c],
                        rbits[c],
                        o,
                        np.float32(cnt[0]),
                        0.0,
                        keys,
                        key_p,
                        key_h,
                        m,
                        logs,
                        o2,
                        pk,
                        ph,
                        gk,
                        gl,
                        gl1,
                    )
                    continue
            s_g, s_bad, s_obs = _screen_one(
                gv[c], rv[c], thr, lo, hi, want_obs, ghalf, tp, nrec, c, o, want_dkl
            )
            ngt[c] = np.int64(s_g)
            nbad[c] = np.int64(s_bad)
            nobs[c] = np.int64(s_obs)
            if want_dkl and s_bad == 0:
                nonbin = _non_binary(gv[c], gzero, gone) if check_bin else 0.0
                dkl[c] = _dkl_one(
                    gv[c],
                    rv[c],
                    gbits[c],
                    rbits[c],
                    o,
                    s_g,
                    nonbin,
                    keys,
                    key_p,
                    key_h,
                    m,
                    logs,
                    o2,
                    pk,
                    ph,
                    gk,
                    gl,
                    gl1,
                )


_INVALID_REC = "rec cuboids must hold probabilities in [0, 1] (unknown = 0.5, no NaN)"


def refuse_invalid(scr: Screen) -> Screen:
    """MetricsError if the screen found rec entries NaN or outside [0, 1]; else ``scr``."""
    if scr.n_bad.any():
        raise MetricsError(_INVALID_REC)
    return scr


class Screen:
    """What `screen` found: ``tp``/``n_rec`` (K, P) per threshold, ``n_gt``, ``n_bad``
    (entries NaN or outside [0, 1]), ``observed`` (thesis §4.2.1) and, if asked, ``dkl`` per cuboid."""

    __slots__ = ("tp", "n_rec", "n_gt", "n_bad", "observed", "dkl")

    def __init__(self, tp, n_rec, n_gt, n_bad, observed, dkl=None):
        self.tp, self.n_rec, self.n_gt, self.n_bad, self.observed, self.dkl = (
            tp,
            n_rec,
            n_gt,
            n_bad,
            observed,
            dkl,
        )


def screen(
    g2: np.ndarray,
    r2: np.ndarray,
    thresholds,
    obs_low: float | None,
    obs_high: float | None,
    dkl_saturation: float | None = None,
    dkl_keys: np.ndarray | None = None,
) -> Screen:
    """One pass over (K, N) gt (`as_gt`) / float32 rec: see `_screen_one`. The observed test
    is ``r <= obs_low or r >= obs_high`` (float64 bounds, evaluated exactly); skipped when
    they are None (the caller knows; ``observed`` is then all False). With
    ``dkl_saturation`` also the DKL of every valid cuboid (``Screen.dkl``, see `dkl_sums`;
    ``dkl_keys``: its dictionary, default `common_values`) while the cuboid is in cache."""
    _check_size(g2.shape[1])
    g2, r2 = as_gt(g2), np.ascontiguousarray(r2, dtype=np.float32)  # the kernels take C-contiguous rows
    k = len(g2)
    thr = _f32_thresholds(tuple(float(p) for p in thresholds))
    P = len(thr)
    if not P:  # the kernels count at thr[0]
        raise MetricsError("screen needs at least one occupancy threshold")
    counts = np.zeros((2 * P + 3, k), np.int64)
    tp, nrec = counts[:P].T, counts[P : 2 * P].T
    ngt, nbad, nobs = counts[2 * P], counts[2 * P + 1], counts[2 * P + 2]
    want = dkl_saturation is not None
    dkl = np.zeros(k if want else 0)
    if k:
        keys, key_p, key_h = (
            _dictionary(r2, dkl_saturation, dkl_keys) if dkl_saturation is not None else _NO_KEYS
        )
        m = float(dkl_saturation) if dkl_saturation is not None else 0.5
        # numba's stubs type the dispatcher's call from a signature that miscounts the arguments
        _screen_kernel(  # type: ignore[call-arg]
            g2,
            r2,
            _gbits(g2, r2),
            r2.view(np.int32),
            thr,
            *_obs_bounds(obs_low, obs_high),
            *_gt_consts(g2),
            g2.dtype != np.uint8,
            want,
            keys,
            key_p,
            key_h,
            m,
            _cross_logs(m),
            _block(k),
            tp,
            nrec,
            ngt,
            nbad,
            nobs,
            dkl,
        )
    return Screen(tp, nrec, ngt, nbad, nobs > 0, dkl if want else None)


@functools.lru_cache(maxsize=64)
def _f32_thresholds(ps: tuple[float, ...]) -> np.ndarray:
    t = np.array([f32_below(p) for p in ps], np.float32)
    t.flags.writeable = False
    return t


def _obs_bounds(lo, hi):
    if lo is None or hi is None:
        return np.float32(0.0), np.float32(0.0), False
    return f32_below(float(lo)), f32_above(float(hi)), True


def _block(k: int, cap: int = 256) -> int:
    """Cuboids per parallel task: at most ``cap``, at least 4 tasks per thread."""
    return max(1, min(cap, -(-k // (4 * get_num_threads()))))


@njit(cache=True)
def _kappa_kernel(tp, n_rec, n_gt, N, obs, out):
    for c in range(tp.shape[0]):
        if not obs[c]:
            out[c] = -1.0
            continue
        t = tp[c]
        fp = n_rec[c] - t
        fn = n_gt[c] - t
        tn = N - t - fp - fn
        chance_n = (tn + fn) * (tn + fp) + (fp + t) * (fn + t)  # f_c·N, exact integers
        if chance_n == N * N:
            out[c] = 1.0
        else:
            f_c = chance_n / N
            out[c] = (t + tn - f_c) / (N - f_c)


def kappa_from_counts(tp, n_rec, n_gt, N: int, obs) -> np.ndarray:
    """Cohen's kappa (eq. 4.8–4.9) from confusion counts; 1 when ``N = f_c``, −1 where not observed."""
    out = np.empty(len(tp))
    _kappa_kernel(
        np.ascontiguousarray(tp, np.int64),
        np.ascontiguousarray(n_rec, np.int64),
        np.ascontiguousarray(n_gt, np.int64),
        int(N),
        np.ascontiguousarray(obs, np.bool_),
        out,
    )
    return out


# ------------------------------------------------------------------------- nearest voxels
@functools.lru_cache(maxsize=8)
def _offsets(n: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-(n - 1), n)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3).astype(np.int64)
    d2 = (off**2).sum(1)
    order = np.argsort(d2, kind="stable")
    return np.ascontiguousarray(off[order]), np.ascontiguousarray(d2[order])


@njit(cache=True, fastmath=True)
def _brute_min(tx, ty, tz, m, x, y, z):
    """Smallest squared distance from (x, y, z) to the first ``m`` listed voxels; float32
    lanes hold the exact small integers (no NaN, no rounding), so the scan vectorises."""
    best = np.float32(3.0e7)
    for s in range(m):
        dx = tx[s] - x
        dy = ty[s] - y
        dz = tz[s] - z
        best = min(best, dx * dx + dy * dy + dz * dz)
    return best


@njit(cache=True)
def _directed(
    qx,
    qy,
    qz,
    qa,
    mq,
    tx,
    ty,
    tz,
    mt,
    tmask,
    n,
    offsets,
    off_d2,
    n_scan,
    sqrt_tab,
    thr_d2,
    counts,
    c,
    want_dist,
):
    """For each query voxel, the squared distance to the nearest target: 0 when the voxel
    itself is a target, else a list scan (``mt <= _BRUTE_MAX``) or an offset scan (first
    ``n_scan`` offsets). Adds the counts within each threshold; returns the distance sum."""
    nn = n * n
    R = thr_d2.shape[0]
    cap = off_d2[n_scan - 1]
    total = 0.0
    brute = mt <= _BRUTE_MAX
    for i in range(mq):
        a = qa[i]
        if tmask[a]:
            best = 0
        elif brute:
            best = int(_brute_min(tx, ty, tz, mt, qx[i], qy[i], qz[i]))
            if best > cap:
                best = -1
        else:
            x = int(qx[i])
            y = int(qy[i])
            z = int(qz[i])
            best = -1
            for s in range(1, n_scan):
                xx = x + offsets[s, 0]
                yy = y + offsets[s, 1]
                zz = z + offsets[s, 2]
                if 0 <= xx < n and 0 <= yy < n and 0 <= zz < n and tmask[xx * nn + yy * n + zz]:
                    best = off_d2[s]
                    break
        if best >= 0:
            if want_dist:
                total += sqrt_tab[best]
            for r in range(R):
                if best <= thr_d2[r]:
                    counts[c, r] += 1
    return total


@njit(cache=True, parallel=True)
def _nearest_kernel(
    gv,
    rv,
    t_rec,
    ghalf,
    n,
    offsets,
    off_d2,
    n_scan,
    sqrt_tab,
    thr_d2,
    want_dist,
    block,
    cnt_sp,
    cnt_ps,
    d_sp,
    d_ps,
):
    """Per cuboid: U_gt = ``gt > 0.5``, U_rec = ``rec > t_rec``; for every voxel of each set
    the nearest voxel of the other (``sp``: gt → rec, ``ps``: rec → gt)."""
    nb, N = gv.shape
    nblk = (nb + block - 1) // block
    for bi in prange(nblk):
        gx = np.empty(N, np.float32)
        gy = np.empty(N, np.float32)
        gz = np.empty(N, np.float32)
        ga = np.empty(N, np.int64)
        rx = np.empty(N, np.float32)
        ry = np.empty(N, np.float32)
        rz = np.empty(N, np.float32)
        ra = np.empty(N, np.int64)
        gm = np.empty(N, np.bool_)
        rm = np.empty(N, np.bool_)
        for c in range(bi * block, min(nb, (bi + 1) * block)):
            g = gv[c]
            r = rv[c]
            mg = 0
            mr = 0
            a = 0
            for x in range(n):
                for y in range(n):
                    for z in range(n):
                        og = g[a] > ghalf
                        orr = r[a] > t_rec
                        gm[a] = og
                        rm[a] = orr
                        gx[mg] = x
                        gy[mg] = y
                        gz[mg] = z
                        ga[mg] = a
                        rx[mr] = x
                        ry[mr] = y
                        rz[mr] = z
                        ra[mr] = a
                        mg += og
                        mr += orr
                        a += 1
            if mg == 0 or mr == 0:
                continue
            d_sp[c] = _directed(
                gx,
                gy,
                gz,
                ga,
                mg,
                rx,
                ry,
                rz,
                mr,
                rm,
                n,
                offsets,
                off_d2,
                n_scan,
                sqrt_tab,
                thr_d2,
                cnt_sp,
                c,
                want_dist,
            )
            d_ps[c] = _directed(
                rx,
                ry,
                rz,
                ra,
                mr,
                gx,
                gy,
                gz,
                mg,
                gm,
                n,
                offsets,
                off_d2,
                n_scan,
                sqrt_tab,
                thr_d2,
                cnt_ps,
                c,
                want_dist,
            )


def nearest_counts(g2, r2, p: float, n: int, reg_vox2, want_dist: bool):
    """Both directed nearest-voxel statistics per cuboid: counts of U_gt voxels with a U_rec
    voxel within each ``sqrt(reg_vox2)`` (voxel units) and vice versa, and the sums of the
    nearest distances (voxel units; only with ``want_dist``, else the search stops at the
    largest threshold). Cuboids with an empty U_gt or U_rec get zeros."""
    offsets, off_d2 = _offsets(n)
    thr = np.asarray(reg_vox2, dtype=np.float64) * (1.0 + _DIST_TOL)
    n_scan = len(offsets)
    if not want_dist:
        n_scan = max(1, int(np.searchsorted(off_d2, thr.max(), side="right")))
    sqrt_tab = np.sqrt(np.arange(3 * (n - 1) ** 2 + 1, dtype=np.float64))
    k = len(g2)
    cnt_sp = np.zeros((k, len(thr)), np.int64)
    cnt_ps = np.zeros((k, len(thr)), np.int64)
    d_sp, d_ps = np.zeros(k), np.zeros(k)
    if k:
        _nearest_kernel(
            g2,
            r2,
            f32_below(float(p)),
            _gt_consts(g2)[0],
            n,
            offsets,
            off_d2,
            n_scan,
            sqrt_tab,
            thr,
            bool(want_dist),
            _block(k, 64),
            cnt_sp,
            cnt_ps,
            d_sp,
            d_ps,
        )
    return cnt_sp, cnt_ps, d_sp, d_ps


# ------------------------------------------------------------------------- DKL
_LOG_CACHE = 4096  # entries of the per-thread value → log cache (voxels outside the dictionary)
_MAX_KEYS = 8  # dictionary of common values counted per cuboid
_KEY_ROWS = 16  # cuboids spread over the batch whose voxels choose the dictionary ...
_KEY_SAMPLE = 4096  # ... about this many of them (a regular stride)
_KEY_COVER = 0.9  # ... and the dictionary is used only if it covers this share


@njit(cache=True)
def _slot(bits):
    return (bits ^ (bits >> 12) ^ (bits >> 24)) & (_LOG_CACHE - 1)


@njit(cache=True)
def _sat(x, m):
    return min(max(np.float64(x), m), 1.0 - m)


@njit(cache=True)
def _entropy(p):
    q = 1.0 - p
    return p * math.log(p) + q * math.log(q)


@njit(cache=True)
def _count_values(bits, step, table_k, table_n):
    """Counts of distinct bit patterns in ``bits[::step]`` (open addressing); returns the
    number of sampled entries."""
    size = table_k.shape[0]
    used = 0
    for i in range(0, bits.shape[0], step):
        b = bits[i]
        h = (b ^ (b >> 11) ^ (b >> 22)) & (size - 1)
        while True:
            if table_n[h] == 0:
                if used >= size // 2:  # table half full: stop sampling
                    return i // step
                table_k[h] = b
                table_n[h] = 1
                used += 1
                break
            if table_k[h] == b:
                table_n[h] += 1
                break
            h = (h + 1) & (size - 1)
    return (bits.shape[0] + step - 1) // step


@njit(cache=True)
def _common_values_kernel(rb, table_k, table_n, max_keys, cover):
    """`common_values` on ``rb`` (int32 bits): sample `_KEY_ROWS` rows spread evenly (as
    ``linspace(0, K − 1)``), count, keep the ``max_keys`` most frequent values in [0, 1] (ties:
    table order), or none if they cover less than ``cover`` of the sample."""
    K, N = rb.shape
    R = min(K, _KEY_ROWS)
    step = (K - 1) / (R - 1) if R > 1 else 0.0
    bits = np.empty(R * N, np.int32)
    for i in range(R):
        row = K - 1 if i == R - 1 else int(i * step)
        bits[i * N : (i + 1) * N] = rb[row]
    seen = _count_values(bits, max(1, bits.shape[0] // _KEY_SAMPLE), table_k, table_n)
    slots = np.flatnonzero(table_n > 0)
    valid = np.zeros(slots.shape[0], np.bool_)
    for i in range(slots.shape[0]):
        v = np.int32(table_k[slots[i]])
        valid[i] = (0 <= v <= _ONE_BITS_I32) or v == _NEG_ZERO_I32  # −0.0, +0.0 .. 1.0 (as floats in [0, 1])
    keys = np.empty(max_keys, np.int32)
    n_keys = 0
    total = 0
    taken = np.zeros(slots.shape[0], np.bool_)
    for _ in range(max_keys):
        best = -1
        for i in range(slots.shape[0]):
            if valid[i] and not taken[i] and (best < 0 or table_n[slots[i]] > table_n[slots[best]]):
                best = i
        if best < 0:
            break
        taken[best] = True
        keys[n_keys] = table_k[slots[best]]
        total += table_n[slots[best]]
        n_keys += 1
    if total < cover * seen:
        return keys[:0].copy()
    return keys[:n_keys].copy()


def common_values(r2: np.ndarray) -> np.ndarray:
    """The few float32 values (as int32 bit patterns) that make up most of a batch, sampled
    from whole cuboids spread over the batch; empty when no small set covers 90 %."""
    k, N = r2.shape
    if not k or not N:
        return np.zeros(0, np.int32)
    table_k = np.zeros(4096, np.int32)
    table_n = np.zeros(4096, np.int64)
    return _common_values_kernel(
        np.ascontiguousarray(r2).view(np.int32), table_k, table_n, _MAX_KEYS, _KEY_COVER
    )


@njit(cache=True)
def _dkl_general(g, r, gb, rb, m, pk, ph, gk, gl, gl1):
    """Σ_k (1−p) log((1−p)/(1−g)) + p log(p/g) voxel by voxel, logs memoised per thread by
    float32 bit pattern (direct-mapped caches ``pk/ph`` for p, ``gk/gl/gl1`` for g)."""
    total = 0.0
    for k in range(g.shape[0]):
        b = rb[k]
        sp = _slot(b)
        if pk[sp] != b:
            pk[sp] = b
            ph[sp] = _entropy(_sat(r[k], m))
        bg = gb[k]
        sg = _slot(bg)
        if gk[sg] != bg:
            x = _sat(g[k], m)
            gk[sg] = bg
            gl[sg] = math.log(x)
            gl1[sg] = math.log(1.0 - x)
        p = _sat(r[k], m)
        total += ph[sp] - (p * gl[sg] + (1.0 - p) * gl1[sg])
    return total


@njit(cache=True, fastmath={"reassoc", "contract"})
def _dkl_one(g, r, gb, rb, o, n_occ, nonbin, keys, key_p, key_h, m, logs, o2, pk, ph, gk, gl, gl1):
    """DKL of one cuboid (see `dkl_sums`); ``o`` = 0/1 occupancy of ``g``, ``n_occ`` its sum,
    ``nonbin`` the count of gt entries strictly between 0 and 1; ``logs`` = `_cross_logs`;
    ``o2`` scratch; log caches."""
    if nonbin > 0:
        return _dkl_general(g, r, gb, rb, m, pk, ph, gk, gl, gl1)
    N = g.shape[0]
    D = keys.shape[0]
    one = np.float32(1.0)
    zero = np.float32(0.0)
    ent = 0.0
    s_all = 0.0
    s_occ = 0.0
    matched = 0.0
    for j in range(0, D - 1, 2):  # one vectorised pass per two dictionary values
        k0 = keys[j]
        k1 = keys[j + 1]
        a0 = zero
        b0 = zero
        a1 = zero
        b1 = zero
        for k in range(N):
            x = rb[k]
            ok = o[k]
            e0 = one if x == k0 else zero
            e1 = one if x == k1 else zero
            a0 += e0
            b0 += e0 * ok
            a1 += e1
            b1 += e1 * ok
        matched += a0 + a1
        ent += a0 * key_h[j] + a1 * key_h[j + 1]
        s_all += a0 * key_p[j] + a1 * key_p[j + 1]
        s_occ += b0 * key_p[j] + b1 * key_p[j + 1]
    if D % 2:  # the last value alone
        k0 = keys[D - 1]
        a0 = zero
        b0 = zero
        for k in range(N):
            e0 = one if rb[k] == k0 else zero
            a0 += e0
            b0 += e0 * o[k]
        matched += a0
        ent += a0 * key_h[D - 1]
        s_all += a0 * key_p[D - 1]
        s_occ += b0 * key_p[D - 1]
    if matched < N:  # voxels outside the dictionary, one by one
        for k in range(N):
            o2[k] = zero
        for j in range(D):
            key = keys[j]
            for k in range(N):
                o2[k] += one if rb[k] == key else zero
        for k in range(N):
            if o2[k] == zero:
                b = rb[k]
                sp = _slot(b)
                if pk[sp] != b:
                    pk[sp] = b
                    ph[sp] = _entropy(_sat(r[k], m))
                p = _sat(r[k], m)
                ent += ph[sp]
                s_all += p
                s_occ += o[k] * p
    l_hi, l_1hi, l_lo, l_1lo = logs[0], logs[1], logs[2], logs[3]
    q_occ = n_occ - s_occ
    q_all = N - s_all
    cross = s_occ * l_hi + q_occ * l_1hi + (s_all - s_occ) * l_lo + (q_all - q_occ) * l_1lo
    return ent - cross


@njit(cache=True)
def _from_key_counts(kc, D, key_f, thr, lo, hi, want_obs, c, tp, nrec, ngt, nbad, nobs):
    """`screen`'s counts of cuboid ``c`` from its `_keys8` counts, when every voxel holds one
    of the keys (values in [0, 1], checked when the dictionary was made): per threshold the
    keys above it, the observed test from the keys present."""
    n_occ = 0
    for j in range(D):
        n_occ += kc[2 * j + 1]
    ngt[c] = n_occ
    nbad[c] = 0
    seen = 0
    for j in range(D):
        if kc[2 * j] > 0 and (key_f[j] <= lo or key_f[j] >= hi):
            seen = 1
    nobs[c] = seen if want_obs else 0
    for i in range(thr.shape[0]):
        a = 0
        b = 0
        for j in range(D):
            if key_f[j] > thr[i]:
                a += kc[2 * j]
                b += kc[2 * j + 1]
        nrec[c, i] = a
        tp[c, i] = b


@njit(cache=True, fastmath={"reassoc", "contract"})
def _dkl_counted(kc, D, N, n_occ, key_p, key_h, logs):
    """`_dkl_one`'s result from `_keys8` counts, when every voxel holds a dictionary value
    (binary gt): the same sums in the same order (float32 counts, two values at a time), so
    uint8 and float32 references give identical values."""
    ent = 0.0
    s_all = 0.0
    s_occ = 0.0
    for j in range(0, D - 1, 2):
        a0 = np.float32(kc[2 * j])
        b0 = np.float32(kc[2 * j + 1])
        a1 = np.float32(kc[2 * j + 2])
        b1 = np.float32(kc[2 * j + 3])
        ent += a0 * key_h[j] + a1 * key_h[j + 1]
        s_all += a0 * key_p[j] + a1 * key_p[j + 1]
        s_occ += b0 * key_p[j] + b1 * key_p[j + 1]
    if D % 2:
        a0 = np.float32(kc[2 * D - 2])
        b0 = np.float32(kc[2 * D - 1])
        ent += a0 * key_h[D - 1]
        s_all += a0 * key_p[D - 1]
        s_occ += b0 * key_p[D - 1]
    l_hi, l_1hi, l_lo, l_1lo = logs[0], logs[1], logs[2], logs[3]
    q_occ = n_occ - s_occ
    q_all = N - s_all
    cross = s_occ * l_hi + q_occ * l_1hi + (s_all - s_occ) * l_lo + (q_all - q_occ) * l_1lo
    return ent - cross


@njit(cache=True, fastmath={"reassoc"})
def _non_binary(g, gzero, gone):
    """Entries strictly between 0 and 1 (they need the per-voxel DKL)."""
    one = np.float32(1.0)
    zero = np.float32(0.0)
    nonbin = zero
    for k in range(g.shape[0]):
        gk_ = g[k]
        nonbin += one if (gk_ > gzero) & (gk_ < gone) else zero
    return nonbin


@functools.lru_cache(maxsize=16)
def _cross_logs(m: float) -> np.ndarray:
    """log(1−m), log(1−(1−m)) (as the reference code: 1 − (1 − m), not m), log m, log(1−m)."""
    t = np.array([math.log(1.0 - m), math.log(1.0 - (1.0 - m)), math.log(m), math.log(1.0 - m)])
    t.flags.writeable = False
    return t


def _dictionary(r2: np.ndarray, saturation: float, keys: np.ndarray | None = None):
    """(keys, saturated values, entropy terms) of the DKL dictionary. Keys given by the caller
    keep only distinct values in [0, 1] (first occurrences, at most `_MAX_KEYS`): a cuboid made
    only of keys skips the input check, and the key counting assumes distinct keys."""
    if keys is None:
        keys = common_values(r2)
    else:
        keys = np.asarray(keys, np.int32).reshape(-1)
        vals = keys.view(np.float32)
        keys = keys[(vals >= 0.0) & (vals <= 1.0)]
        keys = np.ascontiguousarray(keys[np.sort(np.unique(keys, return_index=True)[1])][:_MAX_KEYS])
    key_p = np.clip(keys.view(np.float32).astype(np.float64), saturation, 1.0 - saturation)
    key_h = key_p * np.log(key_p) + (1.0 - key_p) * np.log(1.0 - key_p)
    return keys, key_p, key_h


_NO_KEYS = (np.zeros(0, np.int32), np.zeros(0), np.zeros(0))


def dkl_sums(g2: np.ndarray, r2: np.ndarray, saturation: float, keys: np.ndarray | None = None) -> np.ndarray:
    """DKL per cuboid of (K, N) float32 probability arrays, ``p`` (rec) and ``g`` (gt)
    saturated to [m, 1−m]: Σ_k p log(p/g) + (1−p) log((1−p)/(1−g)).

    With a 0/1 reference the cross part ``p·log g + (1−p)·log(1−g)`` is linear in p per
    class, so a cuboid needs only ``Σ p``, ``Σ_{g=1} p`` and the entropy part
    ``Σ p log p + (1−p) log(1−p)``. Maps and studies hold few distinct probabilities
    (0, 1, 0.5, OctoMap's clamped values): the entropy part is counted per value of a small
    dictionary (``keys``, int32 bit patterns; by default `common_values` of the batch), two
    values per vectorised pass, the remaining voxels one by one with memoised logs.
    Non-binary references are summed voxel by voxel. Same formula, float64, either way.
    Runs as `screen` with DKL (the counts it also makes are cheap); invalid rec is refused."""
    g2 = as_gt(g2)
    r2 = np.ascontiguousarray(r2, dtype=np.float32)
    return refuse_invalid(screen(g2, r2, (0.5,), None, None, float(saturation), keys)).dkl
