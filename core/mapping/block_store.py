"""Sparse voxel storage for the mapper: 8×8×8 blocks, partitioned between threads.

A voxel with OctoMap key ``(kx, ky, kz)`` lives in block ``(kx >> 3, ky >> 3, kz >> 3)`` at
the local Morton index of ``(kx & 7, ky & 7, kz & 7)`` (x in bit 0, y in bit 1, z in bit 2
of each octal digit — OctoMap's child order), so a 64-byte cache line holds a 4×2×2 brick
whatever the ray's direction, and blocks sorted by Morton code give OctoMap's file order.
Each block holds float32 log-odds (NaN = unknown) and a 512-bit "updated in this scan" mask
(zero between scans). Only touched blocks exist: memory follows the observed volume.

Blocks belong to partition ``(bx + by + bz) mod P`` (P a power of two, one per thread);
each partition has its own open-addressing hash table, block pool, per-scan lookup window
and list of blocks to reset. Scans are queued and applied in batches: in one parallel
region per batch, each partition's thread applies every scan of the batch, in order, to
its own voxels — the hits (end voxels of points within range) first, then the misses
along every ray, walked with the shared OctoMap DDA
(`mapqual.core.base.raytrace.octomap_ray_start`/`octomap_ray_next`); the mask makes each voxel
change at most once per scan, hits before misses (occupied wins). Each thread walks every ray
(the DDA is a quarter of the time per key; walking each ray once into a buffer of keys that
the partitions then apply measured 5-15 % more CPU: the buffer's traffic cost what the shared
walk saved; docs/benchmarks.md). Every voxel has one
writer, there are no locks and no barrier per scan, so the map is identical for any thread
count and threads drift freely across the batch (robust on a busy machine). When a pool
runs out, that partition stops at its scan, the pools grow and it resumes there
(already-updated voxels of that scan are skipped, so the resume is idempotent).
`BlockStore.restrict_columns` limits the updates to an x–y box of blocks (a tile of a tiled map,
`mapqual.core.mapping.tiles`): the same walk, keys outside the box skipped.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from mapqual.core.base.raytrace import octomap_key, octomap_point_end, octomap_ray_next, octomap_ray_start

SHIFT = 3
EDGE = 1 << SHIFT
VOXELS = EDGE**3
WORDS = VOXELS // 64
BLOCK_BYTES = VOXELS * 4 + WORDS * 8 + 3 * 8  # one block in the pools: float32 values, known mask, coordinate
_M = EDGE - 1
WINDOW_MAX = 96  # blocks per axis of the per-scan lookup window (77 m at 0.1 m)
BATCH_SCANS = 16  # scans applied per parallel region
BATCH_POINTS = 400_000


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
def _find_or_add(p, bx, by, bz, hkeys, hslot, nblk, bcoord, cap):
    """Slot of block (bx, by, bz) in partition p, inserting it; -1 when the pool is full."""
    mask = hkeys.shape[1] - 1
    code = bx | (by << 13) | (bz << 26)
    h = ((bx * 73856093) ^ (by * 19349663) ^ (bz * 83492791)) & mask
    slot = np.int64(-1)
    while True:
        k = hkeys[p, h]
        if k == code:
            slot = hslot[p, h]
            break
        if k == -1:
            n = nblk[p]
            if n < cap:
                hkeys[p, h] = code
                hslot[p, h] = n
                bcoord[p, n, 0] = bx
                bcoord[p, n, 1] = by
                bcoord[p, n, 2] = bz
                nblk[p] = n + 1
                slot = n
            break
        h = (h + 1) & mask
    return slot


@njit(cache=True)
def _apply_scan(
    p,
    P,
    s,
    o,
    pts,
    res,
    max_range,
    stamp,
    hit,
    miss,
    cmin,
    cmax,
    hkeys,
    hslot,
    nblk,
    bcoord,
    vals,
    masks,
    wlo,
    wdim,
    wslot,
    wstamp,
    touched,
    ntouched,
    cols,
):
    """Scan s on partition p: hits, then misses, on the voxels p owns. 0 done, 1 pool full.

    One flat loop on purpose: in numba, calls taking arrays cost reference-count updates
    per call — per key they made this loop 3x slower; scalar helpers such as the DDA walk
    are free. Masks are left set; the caller resets them from ``touched`` when done.
    """
    pm = P - 1
    cap = vals.shape[1]
    rf = 1.0 / res
    for phase in range(2):
        upd = hit if phase == 0 else miss
        upd_pos = upd >= 0
        upd_neg = upd <= 0
        for i in range(pts.shape[0]):
            e0, e1, e2, is_hit = octomap_point_end(
                o[0], o[1], o[2], pts[i, 0], pts[i, 1], pts[i, 2], max_range
            )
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
                own = ((bx + by + bz) & pm) == p  # this partition's block, inside the column box
                if own and cols[0] <= bx < cols[1] and cols[2] <= by < cols[3]:
                    code = bx | (by << 13) | (bz << 26)
                    if code != last:  # block slot: window, else hash table
                        ix = bx - wlo[s, 0]
                        iy = by - wlo[s, 1]
                        iz = bz - wlo[s, 2]
                        inwin = 0 <= ix < wdim[s, 0] and 0 <= iy < wdim[s, 1] and 0 <= iz < wdim[s, 2]
                        wi = (ix * wdim[s, 1] + iy) * wdim[s, 2] + iz
                        if inwin and wstamp[p, wi] == stamp:
                            slot = np.int64(wslot[p, wi])
                        else:
                            slot = _find_or_add(p, bx, by, bz, hkeys, hslot, nblk, bcoord, cap)
                            if slot < 0:
                                return 1
                            if inwin:
                                wslot[p, wi] = slot
                                wstamp[p, wi] = stamp
                            n = ntouched[p]
                            if n < touched.shape[1]:
                                touched[p, n] = slot
                            ntouched[p] = n + 1  # beyond capacity: reset the whole partition
                        last = code
                    li = _MX[kx & _M] | _MY[ky & _M] | _MZ[kz & _M]
                    w = li >> 6
                    bit = np.uint64(1) << np.uint64(li & 63)
                    m = masks[p, slot, w]
                    masks[p, slot, w] = m | bit
                    v = vals[p, slot, li]
                    # OctoMap's update without branches (selects; 10-15 % faster than ifs): an
                    # unknown voxel starts at 0; updateNodeLogOdds adds, then clamps; skipped when
                    # already updated in this scan or at the clamp (updateNode's early return)
                    nv = (v if v == v else np.float32(0.0)) + upd
                    nv = cmin if nv < cmin else nv
                    nv = cmax if nv > cmax else nv
                    keep = ((m & bit) != 0) | (upd_pos & (v >= cmax)) | (upd_neg & (v <= cmin))
                    vals[p, slot, li] = v if keep else nv
                if phase == 0:
                    more = False
                else:
                    more, ray = octomap_ray_next(ray)
    return 0


@njit(cache=True)
def _reset_masks(p, masks, nblk, touched, ntouched):
    if ntouched[p] > touched.shape[1]:
        for s in range(nblk[p]):
            for w in range(WORDS):
                masks[p, s, w] = 0
    else:
        for j in range(ntouched[p]):
            for w in range(WORDS):
                masks[p, touched[p, j], w] = 0
    ntouched[p] = 0


@njit(cache=True)
def _run_partition(
    p,
    P,
    first,
    origins,
    pts,
    offs,
    stamps,
    res,
    max_range,
    hit,
    miss,
    cmin,
    cmax,
    hkeys,
    hslot,
    nblk,
    bcoord,
    vals,
    masks,
    wlo,
    wdim,
    wslot,
    wstamp,
    touched,
    ntouched,
    cols,
):
    """Scans first..K-1 of the batch on partition p; returns the scan it stopped at (K when done)."""
    K = origins.shape[0]
    for s in range(first, K):
        if _apply_scan(
            p,
            P,
            s,
            origins[s],
            pts[offs[s] : offs[s + 1]],
            res,
            max_range,
            stamps[s],
            hit,
            miss,
            cmin,
            cmax,
            hkeys,
            hslot,
            nblk,
            bcoord,
            vals,
            masks,
            wlo,
            wdim,
            wslot,
            wstamp,
            touched,
            ntouched,
            cols,
        ):
            return s
        _reset_masks(p, masks, nblk, touched, ntouched)
    return K


@njit(cache=True, parallel=True)
def _run_batch(
    P,
    first,
    origins,
    pts,
    offs,
    stamps,
    res,
    max_range,
    hit,
    miss,
    cmin,
    cmax,
    hkeys,
    hslot,
    nblk,
    bcoord,
    vals,
    masks,
    wlo,
    wdim,
    wslot,
    wstamp,
    touched,
    ntouched,
    cols,
):
    for p in prange(P):
        first[p] = _run_partition(
            p,
            P,
            first[p],
            origins,
            pts,
            offs,
            stamps,
            res,
            max_range,
            hit,
            miss,
            cmin,
            cmax,
            hkeys,
            hslot,
            nblk,
            bcoord,
            vals,
            masks,
            wlo,
            wdim,
            wslot,
            wstamp,
            touched,
            ntouched,
            cols,
        )


@njit(cache=True)
def _rehash(nblk, bcoord, hkeys, hslot):
    mask = hkeys.shape[1] - 1
    for p in range(nblk.shape[0]):
        for s in range(nblk[p]):
            bx, by, bz = bcoord[p, s, 0], bcoord[p, s, 1], bcoord[p, s, 2]
            h = ((bx * 73856093) ^ (by * 19349663) ^ (bz * 83492791)) & mask
            while hkeys[p, h] != -1:
                h = (h + 1) & mask
            hkeys[p, h] = bx | (by << 13) | (bz << 26)
            hslot[p, h] = s


@njit(cache=True)
def _known_bbox(vals, nblk, bcoord):
    lo = np.full(3, np.int64(1) << 40)
    hi = np.full(3, -(np.int64(1) << 40))
    for p in range(vals.shape[0]):
        for s in range(nblk[p]):
            for li in range(VOXELS):
                if vals[p, s, li] == vals[p, s, li]:
                    x, y, z = _local_xyz(li)
                    k = (bcoord[p, s, 0] * EDGE + x, bcoord[p, s, 1] * EDGE + y, bcoord[p, s, 2] * EDGE + z)
                    for a in range(3):
                        lo[a] = min(lo[a], k[a])
                        hi[a] = max(hi[a], k[a] + 1)
    return lo, hi


@njit(cache=True, parallel=True)
def _fill_dense(vals, blocks, bcoord, lo, out):
    nx, ny, nz = out.shape
    for b in prange(blocks.shape[0]):
        p, s = blocks[b, 0], blocks[b, 1]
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
def _gather(vals, bcoord, blocks, keys, values):
    """Known voxels of ``blocks`` ((partition, slot) rows) in that order, local Morton order inside."""
    n = 0
    for b in range(blocks.shape[0]):
        p, s = blocks[b, 0], blocks[b, 1]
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


def _available_bytes() -> int | None:
    """Memory this process may still take: MemAvailable of /proc/meminfo, capped by a cgroup v2
    limit (a container's or a job's memory.max minus memory.current); None where neither exists."""
    avail = None
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as fh:
            limit = fh.read().strip()
        if limit != "max":
            with open("/sys/fs/cgroup/memory.current", encoding="ascii") as fh:
                left = int(limit) - int(fh.read().strip())
            avail = left if avail is None else min(avail, left)
    except (OSError, ValueError):
        pass
    return avail


def _grown_capacity(cap: int, need: int, partitions: int) -> int:
    """The pools' next capacity (blocks per partition): doubled when that fits in the memory
    left, else 1.25x, else exactly what is needed. The new pools are allocated while the old
    ones still hold their memory, so when not even ``need`` fits: MemoryError, before
    allocating (the kernel would kill the process instead, with no message) — a resolution
    too fine for the recording."""
    avail = _available_bytes()
    for c in (max(need, 2 * cap), max(need, cap + cap // 4), need):
        if avail is None or partitions * c * BLOCK_BYTES <= avail:
            return c
    assert avail is not None  # with nothing known the first size is taken
    nbytes = partitions * need * BLOCK_BYTES
    raise MemoryError(
        f"the map would grow to {partitions * need:,} blocks of 8x8x8 voxels, {nbytes / 2**30:.1f} GiB, "
        f"and the machine has {avail / 2**30:.1f} GiB available"
    )


class BlockStore:
    """Sparse log-odds voxels in 8³ blocks, one partition per thread (module docstring).

    Scans are queued by `insert_scan` and applied by `flush` (automatically when the queue
    is full and before every read-out).
    """

    def __init__(self, threads: int = 1, blocks: int = 256, table: int = 1024) -> None:
        self.threads = max(1, int(threads))
        P = self.partitions = 1 << (self.threads.bit_length() - 1)
        self._H = max(16, 1 << (int(table) - 1).bit_length())
        self._cap = max(1, int(blocks))
        self._hkeys = np.full((P, self._H), -1, np.int64)
        self._hslot = np.zeros((P, self._H), np.int64)
        self._nblk = np.zeros(P, np.int64)
        self._bcoord = np.zeros((P, self._cap, 3), np.int64)
        self._vals = np.full((P, self._cap, VOXELS), np.nan, np.float32)
        self._masks = np.zeros((P, self._cap, WORDS), np.uint64)
        self._wslot = np.zeros((P, 0), np.int32)  # per-partition block windows, valid when stamped
        self._wstamp = np.zeros((P, 0), np.int64)
        self._touched = np.zeros((P, 32768), np.int64)  # blocks whose masks to reset after a scan
        self._ntouched = np.zeros(P, np.int64)
        self._stamp = 0
        self._queue: list = []  # (origin, points, window lo, window dim)
        self._queued_points = 0
        self._params: tuple | None = None  # (res, max_range, hit, miss, cmin, cmax) of the queued scans
        self.replays = 0  # times a partition stopped on a full pool and resumed (diagnostics)
        self._new_blocks = 1024  # blocks the last batch added (reservation estimate)
        self.prereserve = True  # reserve blocks before each batch (tests turn it off to exercise recovery)
        self._columns = np.array([0, 1 << 13, 0, 1 << 13], np.int64)  # x, y block box updated: all

    # ---------------------------------------------------------------- storage
    @property
    def num_blocks(self) -> int:
        self.flush()
        return int(self._nblk.sum())

    def nbytes(self) -> int:
        arrays = (
            self._vals,
            self._masks,
            self._bcoord,
            self._hkeys,
            self._hslot,
            self._wslot,
            self._wstamp,
            self._touched,
        )
        return int(sum(a.nbytes for a in arrays))

    def reserve(self, free_blocks: int) -> None:
        """Room for ``free_blocks`` more blocks in every partition (hash tables at most half full)."""
        P = self.partitions
        need = int(self._nblk.max()) + int(free_blocks)
        if need > self._cap:
            cap = _grown_capacity(self._cap, need, P)
            for name, fill, dt, tail in (
                ("_vals", np.nan, np.float32, (VOXELS,)),
                ("_masks", 0, np.uint64, (WORDS,)),
                ("_bcoord", 0, np.int64, (3,)),
            ):
                new = np.full((P, cap) + tail, fill, dt)
                new[:, : self._cap] = getattr(self, name)
                setattr(self, name, new)
            self._cap = cap
        if 2 * self._cap > self._H:
            H = self._H
            while 2 * self._cap > H:
                H *= 2
            self._hkeys = np.full((P, H), -1, np.int64)
            self._hslot = np.zeros((P, H), np.int64)
            _rehash(self._nblk, self._bcoord, self._hkeys, self._hslot)
            self._H = H

    # ---------------------------------------------------------------- insertion
    def insert_scan(
        self, origin, points, res: float, max_range: float | None, hit, miss, cmin, cmax, bounds=None
    ) -> None:
        """Queue one scan (float32 origin (3,), float32 points (N, 3)); OctoMap's update rule.

        ``max_range`` None is OctoMap's -1 (unlimited). Log-odds constants are float32 and
        must stay the same for every scan of a store. ``bounds``: the points' (min, max) per
        axis if the caller has them (else computed here).
        """
        o = np.array(origin, np.float32).reshape(3)
        pts = np.array(points, np.float32, order="C")  # a copy: the scan waits in the queue
        if pts.shape[0] == 0:
            return
        params = (
            float(res),
            -1.0 if max_range is None else float(max_range),
            *(np.float32(x) for x in (hit, miss, cmin, cmax)),
        )
        if self._params is not None and params != self._params:
            self.flush()
        self._params = params
        self._queue.append((o, pts, *self._window(o, pts, params[0], bounds)))
        self._queued_points += pts.shape[0]
        if len(self._queue) >= BATCH_SCANS or self._queued_points >= BATCH_POINTS:
            self.flush()

    @staticmethod
    def _window(o, pts, res, bounds=None):
        """Block box of the scan (origin and points), at most WINDOW_MAX blocks per axis around the origin."""
        rf = 1.0 / res
        pmin, pmax = bounds if bounds is not None else (pts.min(axis=0), pts.max(axis=0))

        def block(x):  # clipped first: a far point (1e30 m) must not overflow the integer cast
            return (
                np.floor(np.clip(np.asarray(x).astype(np.float64) * rf, -(2.0**40), 2.0**40)).astype(np.int64)
                + 32768
            ) >> SHIFT

        ko, lo, hi = block(o), block(pmin), block(pmax)
        half = WINDOW_MAX // 2
        lo = np.maximum(np.minimum(lo, ko) - 1, ko - half)
        hi = np.minimum(np.maximum(hi, ko) + 1, ko + half)
        return lo, hi - lo + 1

    def flush(self) -> None:
        """Apply every queued scan (one parallel region over the partitions)."""
        if not self._queue:
            return
        queue, self._queue, self._queued_points = self._queue, [], 0
        K = len(queue)
        origins = np.stack([q[0] for q in queue])
        pts = np.concatenate([q[1] for q in queue])
        offs = np.zeros(K + 1, np.int64)
        np.cumsum([len(q[1]) for q in queue], out=offs[1:])
        wlo = np.stack([q[2] for q in queue]).astype(np.int64)
        wdim = np.stack([q[3] for q in queue]).astype(np.int64)
        size = int(np.prod(wdim, axis=1).max())
        if self._wslot.shape[1] < size:
            self._wslot = np.zeros((self.partitions, size), np.int32)
            self._wstamp = np.zeros((self.partitions, size), np.int64)
        stamps = np.arange(self._stamp + 1, self._stamp + 1 + K, dtype=np.int64)
        self._stamp += K
        assert self._params is not None  # set with the first queued scan
        res, mr, hit, miss, cmin, cmax = self._params
        before = int(self._nblk.sum())
        if self.prereserve:
            self.reserve(max(1024, 2 * self._new_blocks))
        first = np.zeros(self.partitions, np.int64)
        while True:
            args = (
                first,
                origins,
                pts,
                offs,
                stamps,
                res,
                mr,
                hit,
                miss,
                cmin,
                cmax,
                self._hkeys,
                self._hslot,
                self._nblk,
                self._bcoord,
                self._vals,
                self._masks,
                wlo,
                wdim,
                self._wslot,
                self._wstamp,
                self._touched,
                self._ntouched,
                self._columns,
            )
            if self.partitions == 1:
                first[0] = _run_partition(0, 1, first[0], *args[1:])
            else:
                threads_before = numba.get_num_threads()
                # numba.config sets NUMBA_NUM_THREADS from the environment at import; undeclared
                n_threads = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
                numba.set_num_threads(min(self.partitions, n_threads))
                try:
                    _run_batch(self.partitions, *args)
                finally:
                    numba.set_num_threads(threads_before)
            if np.all(first == K):
                self._new_blocks = int(self._nblk.sum()) - before
                return
            self.replays += 1  # a partition ran out of blocks at scan first[p]: grow, resume there
            self.reserve(max(1024, self._cap))

    # ---------------------------------------------------------------- read-out
    def counts(self) -> dict:
        """Known voxels, occupied (log-odds > 0, p > 0.5) and free."""
        self.flush()
        known = occ = 0
        for p in range(self.partitions):
            v = self._vals[p, : self._nblk[p]]
            known += int(np.count_nonzero(~np.isnan(v)))
            with np.errstate(invalid="ignore"):
                occ += int(np.count_nonzero(v > 0))
        return {"known": known, "occupied": occ, "free": known - occ}

    def key_bbox(self) -> tuple[np.ndarray, np.ndarray] | None:
        self.flush()
        lo, hi = _known_bbox(self._vals, self._nblk, self._bcoord)
        return None if np.any(lo >= hi) else (lo, hi)

    def _blocks(self, morton: bool = False) -> np.ndarray:
        """(partition, slot) of every block, optionally in Morton order of the block coordinates."""
        rows = [np.stack([np.full(int(n), p), np.arange(int(n))], axis=1) for p, n in enumerate(self._nblk)]
        blocks = np.concatenate(rows).astype(np.int64) if rows else np.zeros((0, 2), np.int64)
        if morton and len(blocks):
            bc = self._bcoord[blocks[:, 0], blocks[:, 1]]
            code = np.zeros(len(bc), np.uint64)
            for bit in range(16 - SHIFT):  # Morton code of the block coordinates (x lowest)
                for a in range(3):
                    code |= ((bc[:, a] >> bit) & 1).astype(np.uint64) << np.uint64(3 * bit + a)
            blocks = blocks[np.argsort(code, kind="stable")]
        return np.ascontiguousarray(blocks)

    def fill_dense(self, lo: np.ndarray, out: np.ndarray) -> None:
        self.flush()
        _fill_dense(self._vals, self._blocks(), self._bcoord, np.asarray(lo, np.int64), out)

    def leaves(self) -> tuple[np.ndarray, np.ndarray]:
        """Known voxels (keys (M, 3) int64, log-odds (M,) float32) in OctoMap's depth-first order.

        Blocks sorted by the Morton code of their coordinates, voxels inside a block in
        local Morton order: together the Morton order of the keys, the order OctoMap
        serialises its tree in, without sorting every voxel.
        """
        total = self.counts()["known"]
        keys = np.empty((total, 3), np.int64)
        values = np.empty(total, np.float32)
        m = _gather(self._vals, self._bcoord, self._blocks(morton=True), keys, values)
        return keys[:m], values[:m]

    def restrict_columns(self, key_lo, key_hi) -> None:
        """Update only the voxels of the x–y key box [key_lo, key_hi) (bounds multiples of the
        block edge: a tile of `mapqual.core.mapping.tiles`); rays are walked as before, keys
        outside are skipped, so the store holds the box's blocks only."""
        self.flush()
        lo, hi = np.asarray(key_lo, np.int64) >> SHIFT, np.asarray(key_hi, np.int64) >> SHIFT
        self._columns = np.array([lo[0], hi[0], lo[1], hi[1]], np.int64)

    def leaves_in_columns(self, key_lo, key_hi) -> tuple[np.ndarray, np.ndarray]:
        """`leaves` of the blocks inside the x–y key box [key_lo, key_hi) (bounds multiples of
        the block edge: a tile of `mapqual.core.mapping.tiles`), in the same order."""
        self.flush()
        blo, bhi = np.asarray(key_lo, np.int64) >> SHIFT, np.asarray(key_hi, np.int64) >> SHIFT
        blocks = self._blocks(morton=True)
        bc = self._bcoord[blocks[:, 0], blocks[:, 1]]
        blocks = np.ascontiguousarray(blocks[np.all((bc[:, :2] >= blo) & (bc[:, :2] < bhi), axis=1)])
        total = int(np.count_nonzero(~np.isnan(self._vals[blocks[:, 0], blocks[:, 1]])))
        keys = np.empty((total, 3), np.int64)
        values = np.empty(total, np.float32)
        m = _gather(self._vals, self._bcoord, blocks, keys, values)
        return keys[:m], values[:m]
