"""Sparse voxel storage for the mapper: 8×8×8 blocks in a lock-free hash table.

A voxel with OctoMap key ``(kx, ky, kz)`` lives in block ``(kx >> 3, ky >> 3, kz >> 3)`` at
the local Morton index of ``(kx & 7, ky & 7, kz & 7)`` (x in bit 0, y in bit 1, z in bit 2
of each octal digit — OctoMap's child order), so a 64-byte cache line holds a 4×2×2 brick
whatever the ray's direction, and blocks sorted by Morton code give OctoMap's file order.
Each block holds float32 log-odds (NaN = unknown) and a 512-bit "updated in this scan" mask
(zero between scans). Only touched blocks exist: memory follows the observed volume.

`BlockStore.insert_scan` applies OctoMap's per-scan update: first, serially, the hits (end
voxels of the points within range); then, in parallel over rays (dynamic chunks), the
misses along every ray walked with the shared OctoMap DDA
(`mapqual.core.raytrace.octomap_ray_start`/`octomap_ray_next`). A voxel is updated by the
thread that sets its mask bit first (atomic or) and at most once per scan, hits before
misses, so occupied wins and the result does not depend on the thread count or timing.
Blocks are inserted with compare-and-swap into an open-addressing table; each thread
caches block slots in a dense per-scan window around the sensor. Pools are reserved
before a scan; if one still runs out, the scan stops, the pool grows and the misses are
replayed (already-updated voxels are skipped, so the replay is idempotent).
"""
from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from mapqual.core.atomics import atomic_add, atomic_cas, atomic_load, atomic_or, atomic_store
from mapqual.core.raytrace import octomap_key, octomap_point_end, octomap_ray_next, octomap_ray_start

SHIFT = 3
EDGE = 1 << SHIFT
VOXELS = EDGE**3
WORDS = VOXELS // 64
_M = EDGE - 1
WINDOW_MAX = 96  # blocks per axis of the per-scan lookup window (77 m at 0.1 m)
CHUNK = 64  # rays per dynamically scheduled chunk


@njit(cache=True, inline="always")
def _spread3(v):
    return (v & 1) | ((v & 2) << 2) | ((v & 4) << 4)


_MX = np.array([_spread3.py_func(v) for v in range(EDGE)], np.int64)  # Morton bits of local x
_MY = _MX << 1
_MZ = _MX << 2


@njit(cache=True, inline="always")
def _local_xyz(li):
    x = (li & 1) | ((li >> 2) & 2) | ((li >> 4) & 4)
    y = ((li >> 1) & 1) | ((li >> 3) & 2) | ((li >> 5) & 4)
    z = ((li >> 2) & 1) | ((li >> 4) & 2) | ((li >> 6) & 4)
    return x, y, z


@njit(cache=True, inline="always")
def _slot_of(bx, by, bz, hkeys, hslot, nblk, bcoord, cap):
    """Slot of block (bx, by, bz), inserting it lock-free; -1 when the pool is full."""
    mask = hkeys.shape[0] - 1
    code = bx | (by << 13) | (bz << 26)
    h = ((bx * 73856093) ^ (by * 19349663) ^ (bz * 83492791)) & mask
    while True:
        k = atomic_load(hkeys, (h,))
        if k == code:
            break
        if k == -1:
            old = atomic_cas(hkeys, (h,), -1, code)
            if old == -1:  # this thread owns the entry: allocate and publish the slot
                s = atomic_add(nblk, (0,), 1)
                if s >= cap:
                    atomic_store(hslot, (h,), -2)
                    return -1
                bcoord[s, 0] = bx
                bcoord[s, 1] = by
                bcoord[s, 2] = bz
                atomic_store(hslot, (h,), s)
                return s
            if old == code:
                break
        h = (h + 1) & mask
    while True:  # another thread inserted it: wait until its slot is published
        s = atomic_load(hslot, (h,))
        if s >= 0:
            return s
        if s == -2:
            return -1


@njit(cache=True)  # not inlined into the parfor: numba's parfor analysis trips over the DDA tuples
def _update_rays(phase, atomic, t, i0, i1, o, pts, res, max_range, hkeys, hslot, nblk, bcoord, vals, masks, stamp, upd, cmin, cmax,
                 wlo, wdim, wslot, wstamp, touched, ntouched, fail):
    """Points i0..i1-1 on thread t: phase 0 gives their end voxels a hit (points within
    range), phase 1 gives every voxel of their rays a miss. A voxel is updated by the
    thread that sets its mask bit (once per scan; run phase 0 for the whole scan first);
    ``atomic`` False is the single-thread variant (plain bit updates, no atomics).

    One flat loop on purpose: in numba, calls taking arrays cost reference-count updates
    (atomic, shared between threads) per call — per key they made this loop 3x slower;
    scalar helpers such as the DDA walk are free.
    """
    cap = vals.shape[0]
    rf = 1.0 / res
    for i in range(i0, i1):
        if fail[0] if not atomic else atomic_load(fail, (0,)):
            return
        e0, e1, e2, is_hit = octomap_point_end(o[0], o[1], o[2], pts[i, 0], pts[i, 1], pts[i, 2], max_range)
        status, ray = octomap_ray_start(o[0], o[1], o[2], e0, e1, e2, res)
        more = status > 0
        if phase == 0:  # only the end key
            kx = octomap_key(e0, rf)
            ky = octomap_key(e1, rf)
            kz = octomap_key(e2, rf)
            more = is_hit and 0 <= kx < 65536 and 0 <= ky < 65536 and 0 <= kz < 65536
            ray = (kx, ky, kz) + ray[3:]
        last = np.int64(-1)
        slot = np.int64(-1)
        while more:
            kx = ray[0]
            ky = ray[1]
            kz = ray[2]
            bx = kx >> SHIFT
            by = ky >> SHIFT
            bz = kz >> SHIFT
            code = bx | (by << 13) | (bz << 26)
            if code != last:  # --- _block
                ix = bx - wlo[0]
                iy = by - wlo[1]
                iz = bz - wlo[2]
                inwin = 0 <= ix < wdim[0] and 0 <= iy < wdim[1] and 0 <= iz < wdim[2]
                wi = (ix * wdim[1] + iy) * wdim[2] + iz
                if inwin and wstamp[t, wi] == stamp:
                    slot = np.int64(wslot[t, wi])
                else:
                    slot = _slot_of(bx, by, bz, hkeys, hslot, nblk, bcoord, cap)
                    if slot < 0:
                        atomic_store(fail, (0,), 1)
                        return
                    if inwin:
                        wslot[t, wi] = slot
                        wstamp[t, wi] = stamp
                    n = ntouched[t]
                    if n < touched.shape[1]:
                        touched[t, n] = slot
                    ntouched[t] = n + 1
                last = code
            li = _MX[kx & _M] | _MY[ky & _M] | _MZ[kz & _M]  # --- _update
            w = li >> 6
            bit = np.uint64(1) << np.uint64(li & 63)
            m = masks[slot, w]
            if not (m & bit):
                if atomic:
                    claimed = not (atomic_or(masks, (slot, w), bit) & bit)  # else another thread has it
                else:
                    masks[slot, w] = m | bit
                    claimed = True
                if claimed:
                    v = vals[slot, li]
                    if v != v:  # unknown: OctoMap creates the leaf with log-odds 0
                        nv = np.float32(0.0) + upd
                    elif (upd >= 0 and v >= cmax) or (upd <= 0 and v <= cmin):
                        nv = v  # updateNode's early return at the clamping bounds
                    else:
                        nv = v + upd  # updateNodeLogOdds: add, then clamp
                    if nv < cmin:
                        nv = cmin
                    elif nv > cmax:
                        nv = cmax
                    vals[slot, li] = nv
            if phase == 0:
                more = False
            else:
                more, ray = octomap_ray_next(ray)


@njit(cache=True, parallel=True)
def _misses_parallel(o, pts, res, max_range, hkeys, hslot, nblk, bcoord, vals, masks, stamp, miss, cmin, cmax,
                     wlo, wdim, wslot, wstamp, touched, ntouched, fail):
    """Pass 2 over all rays, chunks of CHUNK rays scheduled dynamically (set parallel_chunksize(1))."""
    n = pts.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        _update_rays(1, True, numba.get_thread_id(), c * CHUNK, min(n, (c + 1) * CHUNK), o, pts, res, max_range, hkeys, hslot,
                     nblk, bcoord, vals, masks, stamp, miss, cmin, cmax, wlo, wdim, wslot, wstamp, touched, ntouched, fail)


@njit(cache=True)
def _clear_masks(masks, touched, ntouched):
    for t in range(touched.shape[0]):
        for j in range(min(ntouched[t], touched.shape[1])):
            for w in range(WORDS):
                masks[touched[t, j], w] = 0
        ntouched[t] = 0


@njit(cache=True)
def _rehash(bcoord, n, hkeys, hslot):
    mask = hkeys.shape[0] - 1
    for s in range(n):
        bx, by, bz = bcoord[s, 0], bcoord[s, 1], bcoord[s, 2]
        h = ((bx * 73856093) ^ (by * 19349663) ^ (bz * 83492791)) & mask
        while hkeys[h] != -1:
            h = (h + 1) & mask
        hkeys[h] = bx | (by << 13) | (bz << 26)
        hslot[h] = s


@njit(cache=True)
def _fix_failed(hkeys, hslot, nblk, bcoord):
    """After a pool overflow: give the entries whose allocation failed a slot (serial)."""
    for h in range(hkeys.shape[0]):
        if hslot[h] == -2:
            s = nblk[0]
            code = hkeys[h]
            bcoord[s, 0] = code & 8191
            bcoord[s, 1] = (code >> 13) & 8191
            bcoord[s, 2] = (code >> 26) & 8191
            hslot[h] = s
            nblk[0] = s + 1


@njit(cache=True)
def _known_bbox(vals, n, bcoord):
    lo = np.full(3, np.int64(1) << 40)
    hi = np.full(3, -(np.int64(1) << 40))
    for s in range(n):
        for li in range(VOXELS):
            if vals[s, li] == vals[s, li]:
                x, y, z = _local_xyz(li)
                k = (bcoord[s, 0] * EDGE + x, bcoord[s, 1] * EDGE + y, bcoord[s, 2] * EDGE + z)
                for a in range(3):
                    lo[a] = min(lo[a], k[a])
                    hi[a] = max(hi[a], k[a] + 1)
    return lo, hi


@njit(cache=True, parallel=True)
def _fill_dense(vals, n, bcoord, lo, out):
    nx, ny, nz = out.shape
    for s in prange(n):
        for li in range(VOXELS):
            v = vals[s, li]
            if v != v:
                continue
            x, y, z = _local_xyz(li)
            i = bcoord[s, 0] * EDGE + x - lo[0]
            j = bcoord[s, 1] * EDGE + y - lo[1]
            k = bcoord[s, 2] * EDGE + z - lo[2]
            if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                out[i, j, k] = v


@njit(cache=True)
def _gather(vals, bcoord, order, keys, values):
    """Known voxels of the blocks in ``order``, local Morton order inside each block."""
    n = 0
    for b in range(order.shape[0]):
        s = order[b]
        for li in range(VOXELS):
            v = vals[s, li]
            if v != v:
                continue
            x, y, z = _local_xyz(li)
            keys[n, 0] = bcoord[s, 0] * EDGE + x
            keys[n, 1] = bcoord[s, 1] * EDGE + y
            keys[n, 2] = bcoord[s, 2] * EDGE + z
            values[n] = v
            n += 1
    return n


class BlockStore:
    """Sparse log-odds voxels in 8³ blocks, updated by up to ``threads`` threads (module docstring)."""

    def __init__(self, threads: int = 1, blocks: int = 256, table: int = 1024) -> None:
        self.threads = max(1, int(threads))
        self._H = max(16, 1 << (int(table) - 1).bit_length())
        self._cap = max(1, int(blocks))
        self._hkeys = np.full(self._H, -1, np.int64)
        self._hslot = np.full(self._H, -1, np.int64)
        self._nblk = np.zeros(1, np.int64)
        self._bcoord = np.zeros((self._cap, 3), np.int64)
        self._vals = np.full((self._cap, VOXELS), np.nan, np.float32)
        self._masks = np.zeros((self._cap, WORDS), np.uint64)
        self._stamp = 0
        self._fail = np.zeros(1, np.int64)
        self._wslot = np.zeros((self.threads, 0), np.int32)  # per-thread block windows, valid when stamped
        self._wstamp = np.zeros((self.threads, 0), np.int64)
        self._touched = np.zeros((self.threads, 4096), np.int64)  # blocks whose masks to reset
        self._ntouched = np.zeros(self.threads, np.int64)
        self.replays = 0  # scans whose misses were replayed after a pool ran out (diagnostics)
        self._new_blocks = 256  # blocks the last scan added (reservation estimate)
        self.prereserve = True  # reserve blocks before each scan (tests turn it off to exercise recovery)

    @property
    def num_blocks(self) -> int:
        return int(self._nblk[0])

    def nbytes(self) -> int:
        arrays = (self._vals, self._masks, self._bcoord, self._hkeys, self._hslot, self._wslot, self._wstamp, self._touched)
        return int(sum(a.nbytes for a in arrays))

    def reserve(self, free_blocks: int) -> None:
        """Room for ``free_blocks`` more blocks (pool and a hash table at most half full)."""
        n = self.num_blocks
        need = n + int(free_blocks)
        if need > self._cap:
            cap = max(need, 2 * self._cap)
            for name, fill, dt, tail in (("_vals", np.nan, np.float32, (VOXELS,)), ("_masks", 0, np.uint64, (WORDS,)),
                                         ("_bcoord", 0, np.int64, (3,))):
                new = np.full((cap,) + tail, fill, dt)
                new[: self._cap] = getattr(self, name)
                setattr(self, name, new)
            self._cap = cap
        if 2 * (self._cap + self.threads) > self._H:
            H = self._H
            while 2 * (self._cap + self.threads) > H:
                H *= 2
            self._hkeys = np.full(H, -1, np.int64)
            self._hslot = np.full(H, -1, np.int64)
            _rehash(self._bcoord, n, self._hkeys, self._hslot)
            self._H = H

    def _window(self, o, pts, res):
        """Block box of the scan (origin and points), at most WINDOW_MAX blocks per axis around the origin."""
        rf = 1.0 / float(res)
        ko = (np.floor(o.astype(np.float64) * rf).astype(np.int64) + 32768) >> SHIFT
        lo = (np.floor(pts.min(axis=0).astype(np.float64) * rf).astype(np.int64) + 32768) >> SHIFT
        hi = (np.floor(pts.max(axis=0).astype(np.float64) * rf).astype(np.int64) + 32768) >> SHIFT
        half = WINDOW_MAX // 2
        lo = np.maximum(np.minimum(lo, ko) - 1, ko - half)
        hi = np.minimum(np.maximum(hi, ko) + 1, ko + half)
        dim = (hi - lo + 1).astype(np.int64)
        size = int(np.prod(dim))
        if self._wslot.shape[1] < size:
            self._wslot = np.zeros((self.threads, size), np.int32)
            self._wstamp = np.zeros((self.threads, size), np.int64)
        return lo.astype(np.int64), dim, self._wslot, self._wstamp, self._touched, self._ntouched

    def insert_scan(self, origin, points, res: float, max_range: float | None, hit, miss, cmin, cmax) -> None:
        """One scan (float32 origin (3,), float32 points (N, 3)) with OctoMap's update rule.

        ``max_range`` None is OctoMap's -1 (unlimited). Log-odds constants are float32.
        """
        o = np.ascontiguousarray(origin, np.float32).reshape(3)
        pts = np.ascontiguousarray(points, np.float32)
        if pts.shape[0] == 0:
            return
        mr = -1.0 if max_range is None else float(max_range)
        hit, miss, cmin, cmax = (np.float32(x) for x in (hit, miss, cmin, cmax))
        self._stamp += 1
        stamp = np.int64(self._stamp)
        before = self.num_blocks
        if self.prereserve:
            self.reserve(max(1024, 2 * self._new_blocks))
        win = self._window(o, pts, res)
        self._pass(0, o, pts, res, mr, stamp, hit, cmin, cmax, win, False)  # hits first, serially
        threads_before = numba.get_num_threads()
        parallel = self.threads > 1 and threads_before > 1
        if threads_before > self.threads:  # thread ids must index our per-thread windows
            numba.set_num_threads(self.threads)
        try:
            self._pass(1, o, pts, res, mr, stamp, miss, cmin, cmax, win, parallel)
        finally:
            if numba.get_num_threads() != threads_before:
                numba.set_num_threads(threads_before)
        if self._ntouched.max() > self._touched.shape[1]:  # list overflowed: reset every mask, grow the list
            self._masks[: self.num_blocks] = 0
            self._ntouched[:] = 0
            self._touched = np.zeros((self.threads, 2 * self._touched.shape[1]), np.int64)
        else:
            _clear_masks(self._masks, self._touched, self._ntouched)
        self._new_blocks = self.num_blocks - before

    def _pass(self, phase, o, pts, res, mr, stamp, upd, cmin, cmax, win, parallel) -> None:
        """Run one update pass to completion, growing the pool and replaying if it runs out."""
        while True:
            self._fail[0] = 0
            args = (o, pts, float(res), mr, self._hkeys, self._hslot, self._nblk, self._bcoord, self._vals, self._masks,
                    stamp, upd, cmin, cmax, *win, self._fail)
            if parallel:
                with numba.parallel_chunksize(1):
                    _misses_parallel(*args)
            else:
                _update_rays(phase, False, 0, 0, pts.shape[0], *args)
            if not self._fail[0]:
                return
            self._recover()

    def _recover(self) -> None:
        """A pool ran out mid-scan: fix the counter, grow, give failed entries their slots."""
        self.replays += 1
        self._nblk[0] = min(int(self._nblk[0]), self._cap)
        failed = int(np.count_nonzero(self._hslot == -2))
        self.reserve(max(1024, self._cap, failed))
        _fix_failed(self._hkeys, self._hslot, self._nblk, self._bcoord)

    # ---------------------------------------------------------------- read-out
    def counts(self) -> dict:
        """Known voxels, occupied (log-odds > 0, p > 0.5) and free."""
        v = self._vals[: self.num_blocks]
        known = int(np.count_nonzero(~np.isnan(v)))
        with np.errstate(invalid="ignore"):
            occ = int(np.count_nonzero(v > 0))
        return {"known": known, "occupied": occ, "free": known - occ}

    def key_bbox(self) -> tuple[np.ndarray, np.ndarray] | None:
        lo, hi = _known_bbox(self._vals, self.num_blocks, self._bcoord)
        return None if np.any(lo >= hi) else (lo, hi)

    def fill_dense(self, lo: np.ndarray, out: np.ndarray) -> None:
        _fill_dense(self._vals, self.num_blocks, self._bcoord, np.asarray(lo, np.int64), out)

    def leaves(self) -> tuple[np.ndarray, np.ndarray]:
        """Known voxels (keys (M, 3) int64, log-odds (M,) float32) in OctoMap's depth-first order.

        Blocks sorted by the Morton code of their coordinates, voxels inside a block in
        local Morton order: together the Morton order of the keys, the order OctoMap
        serialises its tree in, without sorting every voxel.
        """
        n = self.num_blocks
        bc = self._bcoord[:n]
        code = np.zeros(n, np.uint64)
        for bit in range(16 - SHIFT):  # Morton code of the block coordinates (x lowest)
            for a in range(3):
                code |= ((bc[:, a] >> bit) & 1).astype(np.uint64) << np.uint64(3 * bit + a)
        order = np.argsort(code, kind="stable").astype(np.int64)
        total = self.counts()["known"]
        keys = np.empty((total, 3), np.int64)
        values = np.empty(total, np.float32)
        m = _gather(self._vals, self._bcoord, order, keys, values)
        return keys[:m], values[:m]
