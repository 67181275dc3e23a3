"""The shared 3D ray-traversal kernel (DDA, Amanatides & Woo): mapping, statistics, visibility.

Two traversals live here, written once and tested once:

**OctoMap-exact** — the voxel keys of OctoMap's ``computeRayKeys(origin, end, ray)``,
bit for bit. Inputs are float32 points (OctoMap's ``point3d``), the arithmetic mirrors
OctoMap: the direction, its float32 norm and normalisation in float32, ``coordToKey`` as
``floor((1/res) * c) + 32768`` in double, voxel borders and ``tMax``/``tDelta`` in double,
ties between axes going to the later axis (z, then y) as OctoMap's comparisons do,
the end key excluded, the origin key included, no keys at all when origin and end share a voxel, and
the safety break when the travelled distance exceeds the ray length (rounding drift).
A ray with origin or end outside the key range (±32768 voxels) yields nothing, like
OctoMap's ``false`` return.

- ``octomap_ray_keys(origin, end, res) -> (K, 3) int32`` keys of one ray
  (``None`` when out of the key range).
- ``octomap_scan_rays(origin, points, res, max_range=None) -> ScanRays`` the per-point
  part of OctoMap's ``computeUpdate`` (insertPointCloud, ``discretize=false``) for a whole
  scan, in parallel, *before* de-duplication: for every point within ``max_range`` the free
  keys of its ray and its occupied end key; beyond ``max_range`` the free keys of the ray
  cut at ``origin + dir * float32(max_range)`` (float32, as OctoMap) and no end key.
  ``max_range=None`` (OctoMap's ``-1``) means unlimited.
- njit kernels for other numba code: ``octomap_key(c, res_factor)``,
  ``octomap_ray_capacity(o..., e..., res)`` (an upper bound of the key count) and
  ``octomap_ray_keys_into(ox, oy, oz, ex, ey, ez, res, out, start) -> n`` (writes keys into
  ``out[start:start+n]``; returns -1 when out of range). Coordinates are float32 scalars.

**General cells** — every cell of edge ``cell_size`` crossed by the segment, *including*
the end cell, e.g. the 1 m viewpoint-statistics grid or a visibility line of sight. Cell
index ``floor(c * (1/cell_size))`` per axis (the map's key convention without the 32768
offset, so cells at ``RES`` align with cuboids). Double precision; the walk takes exactly
``|Δi| + |Δj| + |Δk|`` steps so it always ends in the end cell (6-connected; at an exact
corner crossing x steps before y before z).

- ``traverse_cells(origin, end, cell_size, include_end=True, max_range=None)
  -> (K, 3) int64`` cells of one segment, the origin cell first. With ``max_range`` the
  segment is cut at ``origin + max_range * dir`` when longer.
- ``traverse_cells_batch(origin, ends, cell_size, include_end=True, max_range=None)
  -> CellRays(cells (M, 3) int64, offsets (N+1,) int64, reached (N,) bool)``: ray ``i``
  owns ``cells[offsets[i]:offsets[i+1]]``; ``reached[i]`` is False when the ray was cut.
- njit kernels: ``cell_ray_count(o..., e..., inv_cell)`` and
  ``cell_ray_into(ox, oy, oz, ex, ey, ez, inv_cell, cell_size, out, start, include_end) -> n``.
- ``cell_index(coords, cell_size) -> int64`` the cell containing coordinates.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from mapqual.core.errors import MappingError

KEY_OFFSET = 32768  # OctoMap tree_max_val (depth 16)
KEY_RANGE = 65536
_DBL_MAX = np.finfo(np.float64).max


# --------------------------------------------------------------------------------------
# OctoMap-exact traversal
# --------------------------------------------------------------------------------------
@njit(cache=True)
def octomap_key(c, res_factor):
    """OctoMap ``coordToKey`` (unchecked): ``floor(res_factor * double(c)) + 32768``."""
    return np.int64(math.floor(res_factor * np.float64(c))) + KEY_OFFSET


@njit(cache=True)
def _key_ok(k):
    return k >= 0 and k < KEY_RANGE


@njit(cache=True)
def octomap_ray_capacity(ox, oy, oz, ex, ey, ez, res):
    """Upper bound of the number of keys ``octomap_ray_keys_into`` writes for this ray."""
    rf = 1.0 / res
    n = (
        abs(octomap_key(ex, rf) - octomap_key(ox, rf))
        + abs(octomap_key(ey, rf) - octomap_key(oy, rf))
        + abs(octomap_key(ez, rf) - octomap_key(oz, rf))
    )
    return n + 4


@njit(cache=True)
def octomap_ray_keys_into(ox, oy, oz, ex, ey, ez, res, out, start):
    """OctoMap ``computeRayKeys``: write the ray's keys to ``out[start:]`` (int32 (M, 3)).

    ``ox..ez`` are float32 scalars, ``res`` a float64. Returns the number of keys written,
    or -1 when origin or end is outside the key range (OctoMap returns false). Never
    writes beyond ``start + octomap_ray_capacity(...)`` nor beyond ``len(out)``.
    """
    rf = 1.0 / res
    o = (np.float32(ox), np.float32(oy), np.float32(oz))
    e = (np.float32(ex), np.float32(ey), np.float32(ez))
    k0 = octomap_key(o[0], rf)
    k1 = octomap_key(o[1], rf)
    k2 = octomap_key(o[2], rf)
    e0 = octomap_key(e[0], rf)
    e1 = octomap_key(e[1], rf)
    e2 = octomap_key(e[2], rf)
    if not (_key_ok(k0) and _key_ok(k1) and _key_ok(k2) and _key_ok(e0) and _key_ok(e1) and _key_ok(e2)):
        return -1
    if k0 == e0 and k1 == e1 and k2 == e2:
        return 0
    cap = min(out.shape[0], start + abs(e0 - k0) + abs(e1 - k1) + abs(e2 - k2) + 4)
    n = start
    out[n, 0] = k0
    out[n, 1] = k1
    out[n, 2] = k2
    n += 1

    # float32 direction, float32 norm_sq, double sqrt cast to float, float32 normalisation
    d0 = np.float32(e[0] - o[0])
    d1 = np.float32(e[1] - o[1])
    d2 = np.float32(e[2] - o[2])
    nsq = np.float32(np.float32(np.float32(d0 * d0) + np.float32(d1 * d1)) + np.float32(d2 * d2))
    length = np.float32(math.sqrt(np.float64(nsq)))
    d0 = np.float32(d0 / length)
    d1 = np.float32(d1 / length)
    d2 = np.float32(d2 / length)

    cur0, cur1, cur2 = k0, k1, k2
    s0 = 1 if d0 > 0.0 else (-1 if d0 < 0.0 else 0)
    s1 = 1 if d1 > 0.0 else (-1 if d1 < 0.0 else 0)
    s2 = 1 if d2 > 0.0 else (-1 if d2 < 0.0 else 0)
    tm0 = tm1 = tm2 = _DBL_MAX
    td0 = td1 = td2 = _DBL_MAX
    if s0 != 0:
        vb = (np.float64(cur0 - KEY_OFFSET) + 0.5) * res
        vb += np.float64(np.float32(s0 * res * 0.5))
        tm0 = (vb - np.float64(o[0])) / np.float64(d0)
        td0 = res / abs(np.float64(d0))
    if s1 != 0:
        vb = (np.float64(cur1 - KEY_OFFSET) + 0.5) * res
        vb += np.float64(np.float32(s1 * res * 0.5))
        tm1 = (vb - np.float64(o[1])) / np.float64(d1)
        td1 = res / abs(np.float64(d1))
    if s2 != 0:
        vb = (np.float64(cur2 - KEY_OFFSET) + 0.5) * res
        vb += np.float64(np.float32(s2 * res * 0.5))
        tm2 = (vb - np.float64(o[2])) / np.float64(d2)
        td2 = res / abs(np.float64(d2))
    flen = np.float64(length)

    while True:
        if tm0 < tm1:
            dim = 0 if tm0 < tm2 else 2
        else:
            dim = 1 if tm1 < tm2 else 2
        if dim == 0:
            cur0 = (cur0 + s0) & 0xFFFF  # OctoMap keys are uint16
            tm0 += td0
        elif dim == 1:
            cur1 = (cur1 + s1) & 0xFFFF
            tm1 += td1
        else:
            cur2 = (cur2 + s2) & 0xFFFF
            tm2 += td2
        if cur0 == e0 and cur1 == e1 and cur2 == e2:
            break
        dist = min(min(tm0, tm1), tm2)
        if dist > flen:
            break
        if n >= cap:  # cannot happen for rays inside the key range; never overrun
            break
        out[n, 0] = cur0
        out[n, 1] = cur1
        out[n, 2] = cur2
        n += 1
    return n - start


def _as_point3d(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float32).reshape(-1)
    if a.shape != (3,):
        raise MappingError(f"{name} must be 3 coordinates; got shape {np.shape(v)!r}")
    if not np.all(np.isfinite(a)):
        raise MappingError(f"{name} must be finite; got {a.tolist()!r}")
    return a


def _check_res(res: float, what: str = "res") -> float:
    r = float(res)
    if not math.isfinite(r) or r <= 0:
        raise MappingError(f"{what} must be a positive length in metres; got {res!r}")
    return r


def octomap_ray_keys(origin, end, res: float) -> np.ndarray | None:
    """Keys of OctoMap ``computeRayKeys(origin, end)`` as (K, 3) int32; None if out of range."""
    o = _as_point3d(origin, "origin")
    e = _as_point3d(end, "end")
    r = _check_res(res)
    cap = int(octomap_ray_capacity(o[0], o[1], o[2], e[0], e[1], e[2], r))
    out = np.empty((max(cap, 0), 3), np.int32)
    n = octomap_ray_keys_into(o[0], o[1], o[2], e[0], e[1], e[2], r, out, 0)
    if n < 0:
        return None
    return out[:n].copy()


@dataclass
class ScanRays:
    """Per-point traversal of one scan (before de-duplication), see ``octomap_scan_rays``."""

    free: np.ndarray  # (M, 3) int32 free keys, ray i owns free[offsets[i]:offsets[i] + counts[i]]
    offsets: np.ndarray  # (N,) int64 start of ray i in `free` (buffer may have gaps)
    counts: np.ndarray  # (N,) int32 number of free keys of ray i (0 when none / out of range)
    end_keys: np.ndarray  # (N, 3) int32 occupied key of point i (valid where end_valid)
    end_valid: np.ndarray  # (N,) bool point within max_range and inside the key range
    truncated: np.ndarray  # (N,) bool ray cut at max_range (no occupied key)


@njit(cache=True, parallel=True)
def _scan_ends(o, pts, res, max_range, ends, end_keys, end_valid, truncated, caps):
    """computeUpdate's per-point branch: truncated end, occupied key, capacity of the ray."""
    n = pts.shape[0]
    rf = 1.0 / res
    fmr = np.float32(max_range)
    for i in prange(n):
        p0 = pts[i, 0]
        p1 = pts[i, 1]
        p2 = pts[i, 2]
        d0 = np.float32(p0 - o[0])
        d1 = np.float32(p1 - o[1])
        d2 = np.float32(p2 - o[2])
        nsq = np.float32(np.float32(np.float32(d0 * d0) + np.float32(d1 * d1)) + np.float32(d2 * d2))
        norm = math.sqrt(np.float64(nsq))
        if max_range < 0.0 or norm <= max_range:
            ends[i, 0] = p0
            ends[i, 1] = p1
            ends[i, 2] = p2
            k0 = octomap_key(p0, rf)
            k1 = octomap_key(p1, rf)
            k2 = octomap_key(p2, rf)
            ok = _key_ok(k0) and _key_ok(k1) and _key_ok(k2)
            end_valid[i] = ok
            truncated[i] = False
            end_keys[i, 0] = k0 if ok else 0
            end_keys[i, 1] = k1 if ok else 0
            end_keys[i, 2] = k2 if ok else 0
        else:
            flen = np.float32(norm)
            u0 = np.float32(d0 / flen)
            u1 = np.float32(d1 / flen)
            u2 = np.float32(d2 / flen)
            ends[i, 0] = np.float32(o[0] + np.float32(u0 * fmr))
            ends[i, 1] = np.float32(o[1] + np.float32(u1 * fmr))
            ends[i, 2] = np.float32(o[2] + np.float32(u2 * fmr))
            end_valid[i] = False
            truncated[i] = True
            end_keys[i, 0] = 0
            end_keys[i, 1] = 0
            end_keys[i, 2] = 0
        c = octomap_ray_capacity(o[0], o[1], o[2], ends[i, 0], ends[i, 1], ends[i, 2], res)
        caps[i] = max(c, 0)


@njit(cache=True, parallel=True)
def _scan_fill(o, ends, res, offsets, free, counts):
    n = ends.shape[0]
    for i in prange(n):
        c = octomap_ray_keys_into(o[0], o[1], o[2], ends[i, 0], ends[i, 1], ends[i, 2], res, free, offsets[i])
        counts[i] = c if c > 0 else 0


def octomap_scan_rays(origin, points, res: float, max_range: float | None = None, buffer: np.ndarray | None = None) -> ScanRays:
    """Per-point keys of OctoMap's ``computeUpdate`` for one scan (see the module docstring).

    ``points`` (N, 3) are cast to float32 and must be finite (drop NaN first). ``buffer``
    is an optional reusable int32 (M, 3) array for the free keys (grown when too small).
    """
    o = _as_point3d(origin, "origin")
    pts = np.ascontiguousarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MappingError(f"points must have shape (N, 3); got {pts.shape!r}")
    r = _check_res(res)
    mr = -1.0 if max_range is None else float(max_range)
    n = pts.shape[0]
    ends = np.empty((n, 3), np.float32)
    end_keys = np.empty((n, 3), np.int32)
    end_valid = np.empty(n, np.bool_)
    truncated = np.empty(n, np.bool_)
    caps = np.empty(n, np.int64)
    if n:
        _scan_ends(o, pts, r, mr, ends, end_keys, end_valid, truncated, caps)
    offsets = np.zeros(n, np.int64)
    if n > 1:
        np.cumsum(caps[:-1], out=offsets[1:])
    total = int(caps.sum()) if n else 0
    if buffer is None or buffer.shape[0] < total:
        buffer = np.empty((total, 3), np.int32)
    counts = np.zeros(n, np.int32)
    if n:
        _scan_fill(o, ends, r, offsets, buffer, counts)
    return ScanRays(buffer, offsets, counts, end_keys, end_valid, truncated)


# --------------------------------------------------------------------------------------
# General cells (any cell size, end cell included)
# --------------------------------------------------------------------------------------
@njit(cache=True)
def cell_ray_count(ox, oy, oz, ex, ey, ez, inv_cell):
    """Number of cells (end included) ``cell_ray_into`` visits for this segment."""
    return (
        abs(math.floor(ex * inv_cell) - math.floor(ox * inv_cell))
        + abs(math.floor(ey * inv_cell) - math.floor(oy * inv_cell))
        + abs(math.floor(ez * inv_cell) - math.floor(oz * inv_cell))
        + 1
    )


@njit(cache=True)
def _axis_setup(o, e, inv_cell, cell_size):
    """Start cell, steps left, step sign, first crossing and crossing spacing on one axis."""
    c = np.int64(math.floor(o * inv_cell))
    t = np.int64(math.floor(e * inv_cell))
    left = abs(t - c)
    if left == 0:
        return c, left, np.int64(0), np.inf, np.inf
    step = np.int64(1) if t > c else np.int64(-1)
    border = np.float64(c + (1 if step > 0 else 0)) * cell_size
    d = e - o
    if d == 0.0:  # cannot happen with monotone floor; cross first if it ever does
        return c, left, step, 0.0, 0.0
    return c, left, step, (border - o) / d, cell_size / abs(d)


@njit(cache=True)
def cell_ray_into(ox, oy, oz, ex, ey, ez, inv_cell, cell_size, out, start, include_end):
    """Write the cells crossed by ``[o, e]`` to ``out[start:]`` (int64 (M, 3)); return the count.

    Exactly ``|Δi|+|Δj|+|Δk|+1`` cells (one fewer without the end cell); the caller sizes
    ``out`` with ``cell_ray_count``. The segment parameter runs over [0, 1]; ties between
    axes go to x, then y, then z.
    """
    c0, l0, s0, t0, d0 = _axis_setup(ox, ex, inv_cell, cell_size)
    c1, l1, s1, t1, d1 = _axis_setup(oy, ey, inv_cell, cell_size)
    c2, l2, s2, t2, d2 = _axis_setup(oz, ez, inv_cell, cell_size)
    total = l0 + l1 + l2
    n = start
    if total == 0 and not include_end:
        return 0
    out[n, 0] = c0
    out[n, 1] = c1
    out[n, 2] = c2
    n += 1
    last = total - 1
    for s in range(total):
        a0 = l0 > 0
        a1 = l1 > 0
        a2 = l2 > 0
        if a0 and (not a1 or t0 <= t1) and (not a2 or t0 <= t2):
            c0 += s0
            t0 += d0
            l0 -= 1
        elif a1 and (not a2 or t1 <= t2):
            c1 += s1
            t1 += d1
            l1 -= 1
        else:
            c2 += s2
            t2 += d2
            l2 -= 1
        if s == last and not include_end:
            break
        out[n, 0] = c0
        out[n, 1] = c1
        out[n, 2] = c2
        n += 1
    return n - start


def cell_index(coords, cell_size: float) -> np.ndarray:
    """Cell indices ``floor(c * (1/cell_size))`` (int64) of coordinates (last axis xyz)."""
    inv = 1.0 / _check_res(cell_size, "cell_size")
    return np.floor(np.asarray(coords, dtype=np.float64) * inv).astype(np.int64)


def _cut(o: np.ndarray, e: np.ndarray, max_range: float | None):
    """Ends cut at max_range (float64), and whether each end was reached."""
    d = e - o
    L = np.linalg.norm(d, axis=-1)
    if max_range is None:
        return e, np.ones(L.shape, bool)
    mr = float(max_range)
    if not math.isfinite(mr) or mr <= 0:
        raise MappingError(f"max_range must be a positive length in metres; got {max_range!r}")
    far = L > mr
    if np.any(far):
        e = e.copy()
        e[far] = o + d[far] * (mr / L[far])[:, None]
    return e, ~far


@dataclass
class CellRays:
    """Cells of many segments: ray i owns ``cells[offsets[i]:offsets[i+1]]``."""

    cells: np.ndarray  # (M, 3) int64
    offsets: np.ndarray  # (N+1,) int64
    reached: np.ndarray  # (N,) bool, False where the ray was cut at max_range


@njit(cache=True, parallel=True)
def _cells_batch(o, ends, inv, cell, offsets, out, include_end):
    for i in prange(ends.shape[0]):
        cell_ray_into(o[0], o[1], o[2], ends[i, 0], ends[i, 1], ends[i, 2], inv, cell, out, offsets[i], include_end)


@njit(cache=True, parallel=True)
def _cells_counts(o, ends, inv, counts, include_end):
    for i in prange(ends.shape[0]):
        c = cell_ray_count(o[0], o[1], o[2], ends[i, 0], ends[i, 1], ends[i, 2], inv)
        counts[i] = c if include_end else c - 1


def _origin64(origin) -> np.ndarray:
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise MappingError(f"origin must be 3 finite coordinates; got {np.asarray(origin).tolist()!r}")
    return o


def traverse_cells_batch(origin, ends, cell_size: float, include_end: bool = True, max_range: float | None = None) -> CellRays:
    """Cells crossed by the segments ``origin -> ends[i]`` (see the module docstring)."""
    o = _origin64(origin)
    e = np.ascontiguousarray(ends, dtype=np.float64)
    if e.ndim != 2 or e.shape[1] != 3:
        raise MappingError(f"ends must have shape (N, 3); got {e.shape!r}")
    if not np.all(np.isfinite(e)):
        raise MappingError("ends must be finite (drop NaN points first)")
    cell = _check_res(cell_size, "cell_size")
    e, reached = _cut(o, e, max_range)
    e = np.ascontiguousarray(e)
    inv = 1.0 / cell
    counts = np.empty(e.shape[0], np.int64)
    if e.shape[0]:
        _cells_counts(o, e, inv, counts, bool(include_end))
    offsets = np.zeros(e.shape[0] + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    out = np.empty((int(offsets[-1]), 3), np.int64)
    if e.shape[0]:
        _cells_batch(o, e, inv, cell, offsets, out, bool(include_end))
    return CellRays(out, offsets, reached)


def traverse_cells(origin, end, cell_size: float, include_end: bool = True, max_range: float | None = None) -> np.ndarray:
    """Cells (K, 3) int64 crossed by one segment, origin cell first (module docstring)."""
    e = np.asarray(end, dtype=np.float64).reshape(1, 3)
    return traverse_cells_batch(origin, e, cell_size, include_end, max_range).cells
