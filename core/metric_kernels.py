"""Compiled kernels behind `mapqual.core.metrics`, batched over (K, n³) float32 cuboids.

- `screen`: one pass per cuboid for the input check (NaN / outside [0, 1]), the observed
  test (SPEC §5) and the confusion counts (TP, n_rec per threshold, n_gt) behind KAP and,
  for ``d_r < res``, COV/ACC.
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
from numba import get_num_threads, njit, prange

from mapqual.core.errors import MetricsError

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
def _screen_kernel(gv, rv, gbits, rbits, thr, lo, hi, want_obs, ghalf, gzero, gone, check_bin, want_dkl,
                   keys, key_p, key_h, m, logs, block, tp, nrec, ngt, nbad, nobs, dkl):
    """`_screen_one` per cuboid and, with ``want_dkl``, `_dkl_one` on the same (now cached)
    cuboid for those without invalid entries."""
    nb, N = gv.shape
    nblk = (nb + block - 1) // block
    L = _LOG_CACHE if want_dkl else 1
    M = N if want_dkl else 1
    for bi in prange(nblk):
        o = np.empty(M, np.float32)
        o2 = np.empty(M, np.float32)
        pk = np.full(L, -1, np.int32)
        ph = np.empty(L)
        gk = np.full(L, -1, np.int32)
        gl = np.empty(L)
        gl1 = np.empty(L)
        for c in range(bi * block, min(nb, (bi + 1) * block)):
            s_g, s_bad, s_obs = _screen_one(gv[c], rv[c], thr, lo, hi, want_obs, ghalf, tp, nrec, c, o, want_dkl)
            ngt[c] = np.int64(s_g)
            nbad[c] = np.int64(s_bad)
            nobs[c] = np.int64(s_obs)
            if want_dkl and s_bad == 0:
                nonbin = _non_binary(gv[c], gzero, gone) if check_bin else 0.0
                dkl[c] = _dkl_one(gv[c], rv[c], gbits[c], rbits[c], o, s_g, nonbin, keys, key_p, key_h, m,
                                  logs, o2, pk, ph, gk, gl, gl1)


_INVALID_REC = "rec cuboids must hold probabilities in [0, 1] (unknown = 0.5, no NaN)"


def refuse_invalid(scr: "Screen") -> "Screen":
    """MetricsError if the screen found rec entries NaN or outside [0, 1]; else ``scr``."""
    if scr.n_bad.any():
        raise MetricsError(_INVALID_REC)
    return scr


class Screen:
    """What `screen` found: ``tp``/``n_rec`` (K, P) per threshold, ``n_gt``, ``n_bad``
    (entries NaN or outside [0, 1]), ``observed`` (SPEC §5) and, if asked, ``dkl`` per cuboid."""

    __slots__ = ("tp", "n_rec", "n_gt", "n_bad", "observed", "dkl")

    def __init__(self, tp, n_rec, n_gt, n_bad, observed, dkl=None):
        self.tp, self.n_rec, self.n_gt, self.n_bad, self.observed, self.dkl = tp, n_rec, n_gt, n_bad, observed, dkl


def screen(g2: np.ndarray, r2: np.ndarray, thresholds, obs_low: float | None, obs_high: float | None,
           dkl_saturation: float | None = None, dkl_keys: np.ndarray | None = None) -> Screen:
    """One pass over (K, N) gt (`as_gt`) / float32 rec: see `_screen_one`. The observed test
    is ``r <= obs_low or r >= obs_high`` (float64 bounds, evaluated exactly); skipped when
    they are None (the caller knows; ``observed`` is then all False). With
    ``dkl_saturation`` also the DKL of every valid cuboid (``Screen.dkl``, see `dkl_sums`;
    ``dkl_keys``: its dictionary, default `common_values`) while the cuboid is in cache."""
    _check_size(g2.shape[1])
    k = len(g2)
    thr = _f32_thresholds(tuple(float(p) for p in thresholds))
    P = len(thr)
    counts = np.zeros((2 * P + 3, k), np.int64)
    tp, nrec = counts[:P].T, counts[P : 2 * P].T
    ngt, nbad, nobs = counts[2 * P], counts[2 * P + 1], counts[2 * P + 2]
    want = dkl_saturation is not None
    dkl = np.zeros(k if want else 0)
    if k:
        keys, key_p, key_h = _dictionary(r2, dkl_saturation, dkl_keys) if want else _NO_KEYS
        m = float(dkl_saturation) if want else 0.5
        _screen_kernel(g2, r2, _gbits(g2, r2), r2.view(np.int32), thr, *_obs_bounds(obs_low, obs_high), *_gt_consts(g2),
                       g2.dtype != np.uint8, want, keys, key_p, key_h, m, _cross_logs(m), _block(k),
                       tp, nrec, ngt, nbad, nobs, dkl)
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
    _kappa_kernel(np.ascontiguousarray(tp, np.int64), np.ascontiguousarray(n_rec, np.int64),
                  np.ascontiguousarray(n_gt, np.int64), int(N), np.ascontiguousarray(obs, np.bool_), out)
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
def _directed(qx, qy, qz, qa, mq, tx, ty, tz, mt, tmask, n, offsets, off_d2, n_scan, sqrt_tab, thr_d2, counts, c, want_dist):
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
def _nearest_kernel(gv, rv, t_rec, ghalf, n, offsets, off_d2, n_scan, sqrt_tab, thr_d2, want_dist, block,
                    cnt_sp, cnt_ps, d_sp, d_ps):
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
            d_sp[c] = _directed(gx, gy, gz, ga, mg, rx, ry, rz, mr, rm, n, offsets, off_d2, n_scan, sqrt_tab, thr_d2,
                                cnt_sp, c, want_dist)
            d_ps[c] = _directed(rx, ry, rz, ra, mr, gx, gy, gz, mg, gm, n, offsets, off_d2, n_scan, sqrt_tab, thr_d2,
                                cnt_ps, c, want_dist)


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
        _nearest_kernel(g2, r2, f32_below(float(p)), _gt_consts(g2)[0], n, offsets, off_d2, n_scan, sqrt_tab, thr,
                        bool(want_dist), _block(k, 64), cnt_sp, cnt_ps, d_sp, d_ps)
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


def common_values(r2: np.ndarray) -> np.ndarray:
    """The few float32 values (as int32 bit patterns) that make up most of a batch, sampled
    from whole cuboids spread over the batch; empty when no small set covers 90 %."""
    k, N = r2.shape
    if not k or not N:
        return np.zeros(0, np.int32)
    rows = np.unique(np.linspace(0, k - 1, min(k, _KEY_ROWS)).astype(np.int64))
    bits = np.ascontiguousarray(r2[rows]).view(np.int32).ravel()
    table_k = np.zeros(4096, np.int32)
    table_n = np.zeros(4096, np.int64)
    seen = _count_values(bits, max(1, len(bits) // _KEY_SAMPLE), table_k, table_n)
    used = table_n > 0
    keys, counts = table_k[used], table_n[used]
    vals = keys.view(np.float32)
    ok = (vals >= 0.0) & (vals <= 1.0)  # invalid inputs are rejected elsewhere, never counted here
    keys, counts = keys[ok], counts[ok]
    order = np.argsort(-counts, kind="stable")[:_MAX_KEYS]
    keys, counts = keys[order], counts[order]
    if counts.sum() < _KEY_COVER * seen:
        return np.zeros(0, np.int32)
    return np.ascontiguousarray(keys, np.int32)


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
    """(keys, saturated values, entropy terms) of the DKL dictionary."""
    keys = common_values(r2) if keys is None else np.ascontiguousarray(keys, np.int32)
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
