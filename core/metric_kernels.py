"""Compiled kernels behind `mapqual.core.metrics`: nearest-voxel statistics (COV, ACC, AHD),
confusion counts (KAP, n_rec, n_gt) and the input check, batched over (K, n³) cuboids.

Distances are exact squared voxel-index distances (small integers): a brute-force scan of
the target list when it is short, else a scan of all offsets in increasing distance until
the first target voxel. Comparisons with thresholds are done in float64.
"""
from __future__ import annotations

import contextlib
import functools
import math

import numpy as np
from numba import get_num_threads, njit, prange

from mapqual.core.errors import MetricsError

_DIST_TOL = 1e-9  # d <= d_r tested as d² <= (d_r/res)²·(1 + 1e-9)
_BRUTE_MAX = 160  # scan target lists up to this size instead of offsets
_PARALLEL_MIN = 4096  # cuboids; below this the cheap kernels run on one thread


@njit(cache=True, parallel=True)
def _count_invalid(r2):
    """Entries outside [0, 1] or NaN, in one branch-free pass."""
    bad = np.zeros(r2.shape[0], np.int64)
    for c in prange(r2.shape[0]):
        nb = 0
        for k in range(r2.shape[1]):
            x = r2[c, k]
            nb += np.int64(not (x >= 0.0 and x <= 1.0))
        bad[c] = nb
    return bad.sum()


_LOG_CACHE = 4096  # entries of the per-thread value → log cache of the DKL kernel


@njit(cache=True)
def _slot(bits):
    return (bits ^ (bits >> 12) ^ (bits >> 24)) & (_LOG_CACHE - 1)


@njit(cache=True)
def _entropy_sum(row_bits, row, m, pk, ph):
    """Σ p log p + (1−p) log(1−p) over one cuboid, p saturated to [m, 1−m]; logs memoised by
    the float32 bit pattern."""
    total = 0.0
    for k in range(row_bits.shape[0]):
        rb = row_bits[k]
        sp = _slot(rb)
        if pk[sp] != rb:
            p = min(max(np.float64(row[k]), m), 1.0 - m)
            q = 1.0 - p
            pk[sp] = rb
            ph[sp] = p * math.log(p) + q * math.log(q)
        total += ph[sp]
    return total


@njit(cache=True, fastmath={"contract", "reassoc"})
def _binary_sums(g, r, m):
    """For a 0/1 reference row: (is binary, n_occ, Σ_{g=1} p, Σ p) with p saturated."""
    nonbin = 0
    n_occ = 0.0
    s_occ = 0.0
    s_all = 0.0
    for k in range(g.shape[0]):
        gk = g[k]
        nonbin += np.int64((gk != 0.0) & (gk != 1.0))
        o = 1.0 if gk > 0.5 else 0.0
        p = min(max(np.float64(r[k]), m), 1.0 - m)
        n_occ += o
        s_occ += o * p
        s_all += p
    return nonbin == 0, n_occ, s_occ, s_all


@njit(cache=True, parallel=True)
def _dkl_kernel(gv, rv, gbits, rbits, m, out, block):
    """Σ_k (1−p) log((1−p)/(1−g)) + p log(p/g) per cuboid, p and g saturated to [m, 1−m].

    Maps and studies hold few distinct probabilities (0, 1, 0.5, OctoMap's clamped log-odds
    steps), so the entropy part ``p·log p + (1−p)·log(1−p)`` is memoised per thread in a
    direct-mapped cache keyed by the float32 bit pattern (``gbits``/``rbits``: the inputs
    viewed as int32). With a 0/1 reference the cross part ``p·log g + (1−p)·log(1−g)`` is
    linear in p per class (one vectorised pass); otherwise it is summed per voxel with the
    logs of g memoised the same way. Every value is computed in float64 from the same
    formula whatever the cache does."""
    nb, N = gv.shape
    g_hi = 1.0 - m
    l_hi = math.log(g_hi)
    l_1hi = math.log(1.0 - g_hi)  # as the reference code: 1 − (1 − m), not m
    l_lo = math.log(m)
    l_1lo = math.log(1.0 - m)
    nblk = (nb + block - 1) // block
    for bi in prange(nblk):
        pk = np.full(_LOG_CACHE, -1, np.int32)
        ph = np.empty(_LOG_CACHE)
        gk = np.full(_LOG_CACHE, -1, np.int32)
        gl = np.empty(_LOG_CACHE)
        gl1 = np.empty(_LOG_CACHE)
        for c in range(bi * block, min(nb, (bi + 1) * block)):
            ent = _entropy_sum(rbits[c], rv[c], m, pk, ph)
            binary, n_occ, s_occ, s_all = _binary_sums(gv[c], rv[c], m)
            if binary:
                q_occ = n_occ - s_occ
                q_all = N - s_all
                cross = s_occ * l_hi + q_occ * l_1hi + (s_all - s_occ) * l_lo + (q_all - q_occ) * l_1lo
            else:
                cross = 0.0
                for k in range(N):
                    gb = gbits[c, k]
                    sg = _slot(gb)
                    if gk[sg] != gb:
                        g = min(max(np.float64(gv[c, k]), m), 1.0 - m)
                        gk[sg] = gb
                        gl[sg] = math.log(g)
                        gl1[sg] = math.log(1.0 - g)
                    p = min(max(np.float64(rv[c, k]), m), 1.0 - m)
                    cross += p * gl[sg] + (1.0 - p) * gl1[sg]
            out[c] = ent - cross


def dkl_sums(g2: np.ndarray, r2: np.ndarray, saturation: float) -> np.ndarray:
    """DKL per cuboid of (K, N) float32 probability arrays (see `_dkl_kernel`)."""
    g2 = np.ascontiguousarray(g2, dtype=np.float32)
    r2 = np.ascontiguousarray(r2, dtype=np.float32)
    k = len(g2)
    out = np.zeros(k)
    if k:
        with _threads_for(k):
            block = max(1, min(256, -(-k // (4 * get_num_threads()))))
            _dkl_kernel(g2, r2, g2.view(np.int32), r2.view(np.int32), float(saturation), out, block)
    return out


@functools.lru_cache(maxsize=8)
def _offsets(n: int) -> tuple[np.ndarray, np.ndarray]:
    r = np.arange(-(n - 1), n)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3).astype(np.int64)
    d2 = (off**2).sum(1)
    order = np.argsort(d2, kind="stable")
    return np.ascontiguousarray(off[order]), np.ascontiguousarray(d2[order])


@njit(cache=True, fastmath=True)
def _brute_min(tx, ty, tz, x, y, z, start):
    """Smallest squared distance from (x, y, z) to the listed voxels (exact small integers)."""
    best = start
    for s in range(tx.shape[0]):
        dx = tx[s] - x
        dy = ty[s] - y
        dz = tz[s] - z
        best = min(best, dx * dx + dy * dy + dz * dz)
    return best


@njit(cache=True, parallel=True)
def _nearest_stats(qv, q_thr, tv, t_thr, n, offsets, off_d2, n_scan, thr_d2, counts, dsum, nq_out, nt_out):
    """Per cuboid: query voxels ``qv > q_thr``, target voxels ``tv > t_thr`` (float64
    comparisons). For each query voxel the squared index distance to the nearest target
    (only the first ``n_scan`` offsets when capped); counts within each threshold and the
    sum of distances (voxel units). Voxel a = x·n² + y·n + z, walked by nested loops."""
    nb, N = qv.shape
    nn = n * n
    R = thr_d2.shape[0]
    cap = off_d2[n_scan - 1]
    for c in prange(nb):
        q = qv[c]
        t = tv[c]
        if n_scan == 1:  # d_r < res: a query voxel registers only on a target voxel itself
            nq = 0
            nt = 0
            hit = 0
            for a in range(N):
                qa = q[a] > q_thr
                ta = t[a] > t_thr
                nq += qa
                nt += ta
                hit += qa and ta
            for r in range(R):
                counts[c, r] = hit if thr_d2[r] >= 0 else 0
            dsum[c] = 0.0
            nq_out[c] = nq
            nt_out[c] = nt
            continue
        nt = 0
        for a in range(N):
            if t[a] > t_thr:
                nt += 1
        brute = nt <= _BRUTE_MAX and nt < n_scan
        m = nt if brute else 0
        tx = np.empty(m)
        ty = np.empty(m)
        tz = np.empty(m)
        if brute:
            m = 0
            a = 0
            for x in range(n):
                for y in range(n):
                    for z in range(n):
                        if t[a] > t_thr:
                            tx[m] = x
                            ty[m] = y
                            tz[m] = z
                            m += 1
                        a += 1
        total = 0.0
        nq = 0
        a = -1
        for x in range(n):
            for y in range(n):
                for z in range(n):
                    a += 1
                    if not q[a] > q_thr:
                        continue
                    nq += 1
                    if nt == 0:
                        continue
                    best = -1
                    if brute:
                        best = int(_brute_min(tx, ty, tz, float(x), float(y), float(z), 3.0 * nn))
                        if best > cap:
                            best = -1
                    else:
                        for s in range(n_scan):
                            xx = x + offsets[s, 0]
                            yy = y + offsets[s, 1]
                            zz = z + offsets[s, 2]
                            if 0 <= xx < n and 0 <= yy < n and 0 <= zz < n and t[xx * nn + yy * n + zz] > t_thr:
                                best = off_d2[s]
                                break
                    if best >= 0:
                        total += math.sqrt(best)
                        for r in range(R):
                            if best <= thr_d2[r]:
                                counts[c, r] += 1
        dsum[c] = total
        nq_out[c] = nq
        nt_out[c] = nt


@njit(cache=True, parallel=True, fastmath=True)
def _confusion(gv, rv, p, tp_out, nrec_out, ngt_out):
    """Per cuboid: TP = |gt > 0.5 ∧ rec > p|, n_rec = |rec > p|, n_gt = |gt > 0.5|.

    Counted in float32 lanes (exact below 2²⁴ voxels per cuboid, checked by the caller)
    so that the loop vectorises."""
    nb, N = gv.shape
    for c in prange(nb):
        g = gv[c]
        r = rv[c]
        tp = np.float32(0.0)
        nr = np.float32(0.0)
        ng = np.float32(0.0)
        for k in range(N):
            o = np.float32(1.0) if g[k] > np.float32(0.5) else np.float32(0.0)
            x = np.float32(1.0) if np.float64(r[k]) > p else np.float32(0.0)
            ng += o
            nr += x
            tp += o * x
        tp_out[c] = np.int64(tp)
        nrec_out[c] = np.int64(nr)
        ngt_out[c] = np.int64(ng)


@contextlib.contextmanager
def _threads_for(k: int):
    """One thread for small batches of the cheap kernels: a parallel region costs a thread
    wake-up (milliseconds on a busy machine) that a few microseconds per cuboid do not repay."""
    import numba

    if k >= _PARALLEL_MIN or numba.get_num_threads() == 1:
        yield
        return
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(old)


def _confusion_counts(g2, r2, p):
    if g2.shape[1] >= 1 << 24:
        raise MetricsError(f"cuboids of {g2.shape[1]} voxels: at most 2**24 - 1 voxels per cuboid are supported")
    k = len(g2)
    tp, nr, ng = np.zeros(k, np.int64), np.zeros(k, np.int64), np.zeros(k, np.int64)
    if k:
        with _threads_for(k):
            _confusion(g2, r2, float(p), tp, nr, ng)
    return tp, nr, ng


def _surface(qv, q_thr, tv, t_thr, n, reg_vox2, capped: bool):
    offsets, off_d2 = _offsets(n)
    thr = np.asarray(reg_vox2, dtype=np.float64) * (1.0 + _DIST_TOL)
    n_scan = len(offsets)
    if capped:
        n_scan = max(1, int(np.searchsorted(off_d2, thr.max(), side="right")))
    k = len(qv)
    counts = np.zeros((k, len(thr)), np.int64)
    dsum = np.zeros(k)
    nq = np.zeros(k, np.int64)
    nt = np.zeros(k, np.int64)
    if k:
        with _threads_for(k):
            _nearest_stats(qv, float(q_thr), tv, float(t_thr), n, offsets, off_d2, n_scan, thr, counts, dsum, nq, nt)
    return counts, dsum, nq, nt
