"""Sparse voxel storage for the mapper: 8×8×8 blocks in per-partition hash tables.

A voxel with OctoMap key ``(kx, ky, kz)`` lives in block ``(kx >> 3, ky >> 3, kz >> 3)`` at
the local Morton index of ``(kx & 7, ky & 7, kz & 7)`` (x in bit 0, y in bit 1, z in bit 2
of each octal digit), so a 64-byte cache line holds a 4×2×2 brick whatever the ray's
direction. Each block holds float32 log-odds (NaN = unknown), a 512-bit "updated in this
scan" mask and the scan number the mask belongs to (one cache line per block, reset lazily
on the block's first touch in a scan). Blocks are owned by partition
``(bx + by + bz) mod P`` (P a power of two); each partition has its own open-addressing
hash table (block code -> slot) and block pool, so P threads update disjoint memory.
Only touched blocks exist: memory follows the observed volume.

`BlockStore.insert_scan` applies OctoMap's per-scan update (hits first, then misses, each
voxel once per scan thanks to the masks, occupied wins) in one parallel region per scan:
every partition's thread walks all rays with the shared OctoMap DDA
(`mapqual.core.raytrace.octomap_ray_start`/`octomap_ray_next`) and updates only the
voxels it owns — no key buffers, no locks, one thread-pool round trip per scan. When a
partition runs out of blocks it stops, the pools grow and the scan is replayed: voxels
already updated in this scan are skipped, so the replay is idempotent.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from mapqual.core.raytrace import octomap_key, octomap_point_end, octomap_ray_next, octomap_ray_start

SHIFT = 3
EDGE = 1 << SHIFT
VOXELS = EDGE**3
_M = EDGE - 1


@njit(cache=True, inline="always")
def _hash(bx, by, bz, mask):
    return ((bx * 73856093) ^ (by * 19349663) ^ (bz * 83492791)) & mask


@njit(cache=True, inline="always")
def _find_or_add(p, bx, by, bz, hkeys, hslot, nblk, bcoord, nb_cap):
    """Slot of block (bx, by, bz) in partition p, inserting it; -1 when the pool is full."""
    H = hkeys.shape[1]
    mask = H - 1
    code = bx | (by << 13) | (bz << 26)
    h = _hash(bx, by, bz, mask)
    while True:
        k = hkeys[p, h]
        if k == code:
            return hslot[p, h]
        if k == -1:
            break
        h = (h + 1) & mask
    n = nblk[p]
    if n >= nb_cap or (n + 1) * 2 > H:
        return -1
    hkeys[p, h] = code
    hslot[p, h] = n
    bcoord[p, n, 0] = bx
    bcoord[p, n, 1] = by
    bcoord[p, n, 2] = bz
    nblk[p] = n + 1
    return n


@njit(cache=True, inline="always")
def _spread3(v):
    return (v & 1) | ((v & 2) << 2) | ((v & 4) << 4)


@njit(cache=True, inline="always")
def local_index(kx, ky, kz):
    """Morton index of a key inside its 8³ block."""
    return _spread3(kx & _M) | (_spread3(ky & _M) << 1) | (_spread3(kz & _M) << 2)


_MX = np.array([_spread3.py_func(v) for v in range(EDGE)], np.int64)  # Morton bits of local x
_MY = _MX << 1
_MZ = _MX << 2
WINDOW_MAX = 96  # blocks per axis of the per-scan lookup window (77 m at 0.1 m)


@njit(cache=True, inline="always")
def _local_xyz(li):
    x = (li & 1) | ((li >> 2) & 2) | ((li >> 4) & 4)
    y = ((li >> 1) & 1) | ((li >> 3) & 2) | ((li >> 5) & 4)
    z = ((li >> 2) & 1) | ((li >> 4) & 2) | ((li >> 6) & 4)
    return x, y, z


@njit(cache=True)
def _map_partition(p, P, o, pts, res, max_range, hkeys, hslot, nblk, bcoord, vals, masks, bstamp, stamp, hit, miss, cmin, cmax,
                   wlo, wdim, wslot, wstamp):
    """Insert one scan into the blocks partition p owns, as OctoMap's insertPointCloud.

    Pass 0 applies the hits (end keys of points within range), pass 1 walks every ray
    (`octomap_ray_start`/`octomap_ray_next`) and applies the misses; a voxel already
    updated in this scan is skipped, so each voxel changes once and occupied wins. Per
    voxel: OctoMap's updateNode early return at the clamps, then updateNodeLogOdds.
    Block slots are looked up through a per-scan window (a dense block box around the
    scan, entries valid when stamped with this scan) before the hash table.
    Returns 1 when the block pool is full (the caller grows it and replays), else 0.
    """
    pm = P - 1
    nb_cap = vals.shape[1]
    rf = 1.0 / res
    last = np.int64(-1)
    slot = np.int64(-1)
    for phase in range(2):
        upd = hit if phase == 0 else miss
        for i in range(pts.shape[0]):
            e0, e1, e2, is_hit = octomap_point_end(o[0], o[1], o[2], pts[i, 0], pts[i, 1], pts[i, 2], max_range)
            if phase == 0:
                if not is_hit:
                    continue
                kx = octomap_key(e0, rf)
                ky = octomap_key(e1, rf)
                kz = octomap_key(e2, rf)
                if not (0 <= kx < 65536 and 0 <= ky < 65536 and 0 <= kz < 65536):
                    continue
                ray = (kx, ky, kz, kx, ky, kz, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            else:
                status, ray = octomap_ray_start(o[0], o[1], o[2], e0, e1, e2, res)
                if status <= 0:
                    continue
            more = True
            while more:
                kx = ray[0]
                ky = ray[1]
                kz = ray[2]
                bx = kx >> SHIFT
                by = ky >> SHIFT
                bz = kz >> SHIFT
                if ((bx + by + bz) & pm) == p:
                    code = bx | (by << 13) | (bz << 26)
                    if code != last:
                        ix = bx - wlo[0]
                        iy = by - wlo[1]
                        iz = bz - wlo[2]
                        inwin = 0 <= ix < wdim[0] and 0 <= iy < wdim[1] and 0 <= iz < wdim[2]
                        wi = (ix * wdim[1] + iy) * wdim[2] + iz
                        if inwin and wstamp[p, wi] == stamp:
                            slot = np.int64(wslot[p, wi])
                        else:
                            slot = _find_or_add(p, bx, by, bz, hkeys, hslot, nblk, bcoord, nb_cap)
                            if slot < 0:
                                return 1
                            if inwin:
                                wslot[p, wi] = slot
                                wstamp[p, wi] = stamp
                            if bstamp[p, slot] != stamp:  # first touch of this block in this scan
                                bstamp[p, slot] = stamp
                                for w in range(VOXELS // 64):
                                    masks[p, slot, w] = 0
                        last = code
                    li = _MX[kx & _M] | _MY[ky & _M] | _MZ[kz & _M]
                    w = li >> 6
                    bit = np.uint64(1) << np.uint64(li & 63)
                    m = masks[p, slot, w]
                    if not (m & bit):  # not yet updated in this scan (hits came first)
                        masks[p, slot, w] = m | bit
                        v = vals[p, slot, li]
                        if v != v:  # unknown: OctoMap creates the leaf with log-odds 0
                            nv = np.float32(0.0) + upd
                        elif (upd >= 0 and v >= cmax) or (upd <= 0 and v <= cmin):
                            nv = v  # updateNode's early return at the clamping bounds
                        else:
                            nv = v + upd
                        if nv < cmin:
                            nv = cmin
                        elif nv > cmax:
                            nv = cmax
                        vals[p, slot, li] = nv
                if phase == 0:
                    more = False
                else:
                    more, ray = octomap_ray_next(ray)
    return 0


@njit(cache=True, parallel=True)
def _map_scan(P, o, pts, res, max_range, hkeys, hslot, nblk, bcoord, vals, masks, bstamp, stamp, hit, miss, cmin, cmax,
              wlo, wdim, wslot, wstamp, status):
    for p in prange(P):
        status[p] = _map_partition(p, P, o, pts, res, max_range, hkeys, hslot, nblk, bcoord, vals, masks, bstamp, stamp,
                                   hit, miss, cmin, cmax, wlo, wdim, wslot, wstamp)


@njit(cache=True)
def _reinsert(old_nblk, old_bcoord, hkeys, hslot, nblk, bcoord):
    for p in range(old_nblk.shape[0]):
        for s in range(old_nblk[p]):
            _find_or_add(p, old_bcoord[p, s, 0], old_bcoord[p, s, 1], old_bcoord[p, s, 2], hkeys, hslot, nblk, bcoord, bcoord.shape[1])


@njit(cache=True)
def _known_bbox(vals, nblk, bcoord):
    lo = np.full(3, np.int64(1) << 40)
    hi = np.full(3, -(np.int64(1) << 40))
    for p in range(vals.shape[0]):
        for s in range(nblk[p]):
            for li in range(VOXELS):
                if vals[p, s, li] == vals[p, s, li]:
                    x, y, z = _local_xyz(li)
                    k0 = bcoord[p, s, 0] * EDGE + x
                    k1 = bcoord[p, s, 1] * EDGE + y
                    k2 = bcoord[p, s, 2] * EDGE + z
                    lo[0] = min(lo[0], k0)
                    lo[1] = min(lo[1], k1)
                    lo[2] = min(lo[2], k2)
                    hi[0] = max(hi[0], k0 + 1)
                    hi[1] = max(hi[1], k1 + 1)
                    hi[2] = max(hi[2], k2 + 1)
    return lo, hi


@njit(cache=True, parallel=True)
def _fill_dense(vals, nblk, bcoord, lo, out):
    nx, ny, nz = out.shape
    for p in range(vals.shape[0]):
        for s in prange(nblk[p]):
            for li in range(VOXELS):
                v = vals[p, s, li]
                if v != v:
                    continue
                x, y, z = _local_xyz(li)
                i = bcoord[p, s, 0] * EDGE + x - lo[0]
                j = bcoord[p, s, 1] * EDGE + y - lo[1]
                k = bcoord[p, s, 2] * EDGE + z - lo[2]
                if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz:
                    out[i, j, k] = v


@njit(cache=True)
def _gather(vals, nblk, bcoord, order_p, order_s, keys, values):
    """Known voxels of the blocks (order_p[i], order_s[i]) in that order, li (Morton) inside each."""
    n = 0
    for b in range(order_p.shape[0]):
        p = order_p[b]
        s = order_s[b]
        for li in range(VOXELS):
            v = vals[p, s, li]
            if v != v:
                continue
            x, y, z = _local_xyz(li)
            keys[n, 0] = bcoord[p, s, 0] * EDGE + x
            keys[n, 1] = bcoord[p, s, 1] * EDGE + y
            keys[n, 2] = bcoord[p, s, 2] * EDGE + z
            values[n] = v
            n += 1
    return n


class BlockStore:
    """Sparse log-odds voxels in P partitions of 8³ blocks (see the module docstring)."""

    def __init__(self, partitions: int = 1, blocks: int = 256, table: int = 1024) -> None:
        if partitions < 1 or partitions & (partitions - 1):
            raise ValueError(f"partitions must be a power of two; got {partitions!r}")
        P = self.partitions = partitions
        self._H = table
        self._cap = blocks
        self._hkeys = np.full((P, table), -1, np.int64)
        self._hslot = np.zeros((P, table), np.int64)
        self._nblk = np.zeros(P, np.int64)
        self._bcoord = np.zeros((P, blocks, 3), np.int64)
        self._vals = np.full((P, blocks, VOXELS), np.nan, np.float32)
        self._masks = np.zeros((P, blocks, VOXELS // 64), np.uint64)
        self._bstamp = np.zeros((P, blocks), np.int64)
        self._stamp = 0
        self._status = np.zeros(P, np.int64)
        self.replays = 0  # scans replayed after a pool ran out (diagnostics)
        self._wslot = np.zeros((P, 0), np.int32)  # per-scan block windows (entries valid when stamped)
        self._wstamp = np.zeros((P, 0), np.int64)

    @property
    def num_blocks(self) -> int:
        return int(self._nblk.sum())

    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in (self._vals, self._masks, self._bstamp, self._bcoord, self._hkeys, self._hslot)))

    def reserve(self, free_blocks: int) -> None:
        """Make room for ``free_blocks`` more blocks in every partition."""
        P = self.partitions
        need = int(self._nblk.max()) + int(free_blocks)
        if need > self._cap:
            cap = max(need, 2 * self._cap)
            for name, fill, dt, tail in (("_vals", np.nan, np.float32, (VOXELS,)), ("_masks", 0, np.uint64, (VOXELS // 64,)),
                                         ("_bstamp", 0, np.int64, ()), ("_bcoord", 0, np.int64, (3,))):
                old = getattr(self, name)
                new = np.full((P, cap) + tail, fill, dt)
                new[:, : self._cap] = old
                setattr(self, name, new)
            self._cap = cap
        if 2 * need > self._H:
            H = self._H
            while 2 * need > H:
                H *= 2
            hkeys = np.full((P, H), -1, np.int64)
            hslot = np.zeros((P, H), np.int64)
            nblk = np.zeros(P, np.int64)
            _reinsert(self._nblk, self._bcoord, hkeys, hslot, nblk, np.zeros_like(self._bcoord))
            self._hkeys, self._hslot, self._H = hkeys, hslot, H

    def insert_scan(self, origin, points, res: float, max_range: float | None, hit, miss, cmin, cmax) -> None:
        """One scan (float32 origin (3,), float32 points (N, 3)) with OctoMap's update rule.

        ``max_range`` None is OctoMap's -1 (unlimited). Log-odds constants are float32.
        """
        o = np.ascontiguousarray(origin, np.float32).reshape(3)
        pts = np.ascontiguousarray(points, np.float32)
        mr = -1.0 if max_range is None else float(max_range)
        args = (o, pts, float(res), mr, self._hkeys, self._hslot, self._nblk, self._bcoord, self._vals, self._masks,
                self._bstamp, np.int64(0), np.float32(hit), np.float32(miss), np.float32(cmin), np.float32(cmax))
        self._stamp += 1
        self.reserve(max(64, int(self._nblk.max()) // 4))
        win = self._window(o, pts, res)
        while True:
            args = args[:4] + (self._hkeys, self._hslot, self._nblk, self._bcoord, self._vals, self._masks,
                               self._bstamp, np.int64(self._stamp)) + args[12:16] + win
            if self.partitions == 1:  # no thread-pool round trip for one partition
                self._status[0] = _map_partition(0, 1, *args)
            else:
                _map_scan(self.partitions, *args, self._status)
            if not self._status.any():
                return
            self.replays += 1
            self.reserve(max(1024, self._cap))  # a pool ran out: grow and replay (idempotent)

    def _window(self, o, pts, res):
        """Block box of the scan (origin and points), at most WINDOW_MAX blocks per axis around the origin."""
        rf = 1.0 / float(res)
        ko = (np.floor(o.astype(np.float64) * rf).astype(np.int64) + 32768) >> SHIFT
        if len(pts):
            lo = (np.floor(pts.min(axis=0).astype(np.float64) * rf).astype(np.int64) + 32768) >> SHIFT
            hi = (np.floor(pts.max(axis=0).astype(np.float64) * rf).astype(np.int64) + 32768) >> SHIFT
            lo, hi = np.minimum(lo, ko), np.maximum(hi, ko)
        else:
            lo = hi = ko
        half = WINDOW_MAX // 2
        lo = np.maximum(lo - 1, ko - half)
        hi = np.minimum(hi + 1, ko + half)
        dim = (hi - lo + 1).astype(np.int64)
        n = int(np.prod(dim))
        if self._wslot.shape[1] < n:  # one window per partition: no false sharing between threads
            self._wslot = np.zeros((self.partitions, n), np.int32)
            self._wstamp = np.zeros((self.partitions, n), np.int64)
        return (lo.astype(np.int64), dim, self._wslot, self._wstamp)

    def counts(self) -> dict:
        """Known voxels, occupied (log-odds > 0, p > 0.5) and free."""
        known = occ = 0
        for p in range(self.partitions):
            v = self._vals[p, : self._nblk[p]]
            known += int(np.count_nonzero(~np.isnan(v)))
            with np.errstate(invalid="ignore"):
                occ += int(np.count_nonzero(v > 0))
        return {"known": known, "occupied": occ, "free": known - occ}

    def key_bbox(self) -> tuple[np.ndarray, np.ndarray] | None:
        lo, hi = _known_bbox(self._vals, self._nblk, self._bcoord)
        return None if np.any(lo >= hi) else (lo, hi)

    def fill_dense(self, lo: np.ndarray, out: np.ndarray) -> None:
        _fill_dense(self._vals, self._nblk, self._bcoord, np.asarray(lo, np.int64), out)

    def leaves(self) -> tuple[np.ndarray, np.ndarray]:
        """Known voxels (keys (M, 3) int64, log-odds (M,) float32) in OctoMap's depth-first order.

        Blocks are sorted by the Morton code of their coordinates and voxels inside a block
        follow the local Morton index, which together is the Morton order of the keys (the
        order OctoMap's tree is serialised in), without sorting every voxel.
        """
        parts = [np.full(int(n), p, np.int64) for p, n in enumerate(self._nblk)]
        order_p = np.concatenate(parts) if parts else np.zeros(0, np.int64)
        order_s = np.concatenate([np.arange(int(n), dtype=np.int64) for n in self._nblk]) if parts else np.zeros(0, np.int64)
        bc = self._bcoord[order_p, order_s] if len(order_p) else np.zeros((0, 3), np.int64)
        code = np.zeros(len(bc), np.uint64)
        for bit in range(16 - SHIFT):  # Morton code of the block coordinates (x lowest)
            for a in range(3):
                code |= ((bc[:, a] >> bit) & 1).astype(np.uint64) << np.uint64(3 * bit + a)
        o = np.argsort(code, kind="stable")
        total = self.counts()["known"]
        keys = np.empty((total, 3), np.int64)
        values = np.empty(total, np.float32)
        n = _gather(self._vals, self._nblk, self._bcoord, order_p[o], order_s[o], keys, values)
        return keys[:n], values[:n]
