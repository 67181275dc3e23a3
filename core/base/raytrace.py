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
- ``count_truncated(origin, points, max_range) -> int`` rays cut at ``max_range``.
- njit kernels for other numba code (coordinates float32 scalars, ``res`` float64):
  ``octomap_key(c, res_factor)``; ``octomap_point_end(o..., p..., max_range)
  -> (e0, e1, e2, hit)`` (computeUpdate's per-point branch); the DDA as a walk,
  ``status, ray = octomap_ray_start(o..., e..., res)`` (status -1 out of range, 0 same
  voxel, 1 keys follow; ``ray[0:3]`` is the current key, the origin key first) and
  ``more, ray = octomap_ray_next(ray)`` (the next key; ``more`` False when done), both
  inlined; ``octomap_ray_capacity(o..., e..., res)`` (an upper bound of the key count) and
  ``octomap_ray_keys_into(o..., e..., res, out, start) -> n`` (keys written to
  ``out[start:start+n]``; -1 when out of range).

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

from mapqual.core.base.errors import MappingError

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


@njit(cache=True, inline="always")
def _axis_start(k, o, d, res):
    """Step sign, first border crossing tMax and spacing tDelta on one axis (OctoMap's init)."""
    if d > 0.0:
        s = 1
    elif d < 0.0:
        s = -1
    else:
        return 0, _DBL_MAX, _DBL_MAX
    vb = (np.float64(k - KEY_OFFSET) + 0.5) * res
    vb += np.float64(np.float32(s * res * 0.5))
    return s, (vb - np.float64(o)) / np.float64(d), res / abs(np.float64(d))


@njit(cache=True, inline="always")
def octomap_ray_start(ox, oy, oz, ex, ey, ez, res):
    """Initialise OctoMap's DDA for the float32 segment o -> e.

    Returns ``(status, ray)``: status -1 when origin or end is outside the key range, 0 when
    they share a voxel (OctoMap adds no key), 1 otherwise; ``ray`` is the walk state, whose
    first three entries are the current key (the origin key, OctoMap's first ray key).
    Advance with ``octomap_ray_next``.
    """
    rf = 1.0 / res
    k0 = octomap_key(ox, rf)
    k1 = octomap_key(oy, rf)
    k2 = octomap_key(oz, rf)
    e0 = octomap_key(ex, rf)
    e1 = octomap_key(ey, rf)
    e2 = octomap_key(ez, rf)
    # float32 direction, float32 norm_sq, double sqrt cast to float, float32 normalisation
    d0 = np.float32(ex - ox)
    d1 = np.float32(ey - oy)
    d2 = np.float32(ez - oz)
    nsq = np.float32(np.float32(np.float32(d0 * d0) + np.float32(d1 * d1)) + np.float32(d2 * d2))
    length = np.float32(math.sqrt(np.float64(nsq)))
    status = 1
    if not (_key_ok(k0) and _key_ok(k1) and _key_ok(k2) and _key_ok(e0) and _key_ok(e1) and _key_ok(e2)):
        status = -1
    elif k0 == e0 and k1 == e1 and k2 == e2:
        status = 0
    if status == 1:
        d0 = np.float32(d0 / length)
        d1 = np.float32(d1 / length)
        d2 = np.float32(d2 / length)
    s0, t0, dt0 = _axis_start(k0, ox, d0, res)
    s1, t1, dt1 = _axis_start(k1, oy, d1, res)
    s2, t2, dt2 = _axis_start(k2, oz, d2, res)
    return status, (k0, k1, k2, e0, e1, e2, s0, s1, s2, t0, t1, t2, dt0, dt1, dt2, np.float64(length))


@njit(cache=True, inline="always")
def octomap_ray_next(ray):
    """One DDA step: ``(more, ray)``; when ``more`` the new current key is ``ray[0:3]``.

    ``more`` is False once the end key is reached (excluded, as OctoMap) or the travelled
    distance exceeds the ray length (OctoMap's safety break).
    """
    k0, k1, k2, e0, e1, e2, s0, s1, s2, t0, t1, t2, dt0, dt1, dt2, length = ray
    if t0 < t1:
        dim = 0 if t0 < t2 else 2
    else:
        dim = 1 if t1 < t2 else 2
    if dim == 0:
        k0 = (k0 + s0) & 0xFFFF  # OctoMap keys are uint16
        t0 += dt0
    elif dim == 1:
        k1 = (k1 + s1) & 0xFFFF
        t1 += dt1
    else:
        k2 = (k2 + s2) & 0xFFFF
        t2 += dt2
    more = not (k0 == e0 and k1 == e1 and k2 == e2) and not (min(min(t0, t1), t2) > length)
    return more, (k0, k1, k2, e0, e1, e2, s0, s1, s2, t0, t1, t2, dt0, dt1, dt2, length)


@njit(cache=True)
def octomap_ray_keys_into(ox, oy, oz, ex, ey, ez, res, out, start):
    """OctoMap ``computeRayKeys``: write the ray's keys to ``out[start:]`` (int32 (M, 3)).

    ``ox..ez`` are float32 scalars, ``res`` a float64. Returns the number of keys written,
    or -1 when origin or end is outside the key range (OctoMap returns false). Never
    writes beyond ``start + octomap_ray_capacity(...)`` nor beyond ``len(out)``.
    """
    status, ray = octomap_ray_start(
        np.float32(ox), np.float32(oy), np.float32(oz), np.float32(ex), np.float32(ey), np.float32(ez), res
    )
    if status <= 0:
        return status
    cap = min(out.shape[0], start + abs(ray[3] - ray[0]) + abs(ray[4] - ray[1]) + abs(ray[5] - ray[2]) + 4)
    n = start
    more = True
    while more and n < cap:  # the cap cannot bind for rays inside the key range
        out[n, 0] = ray[0]
        out[n, 1] = ray[1]
        out[n, 2] = ray[2]
        n += 1
        more, ray = octomap_ray_next(ray)
    return n - start


@njit(cache=True, inline="always")
def octomap_point_end(o0, o1, o2, p0, p1, p2, max_range):
    """computeUpdate's per-point branch: ``(e0, e1, e2, hit)`` for a float32 point.

    Within ``max_range`` (or when it is negative) the ray ends at the point and ``hit`` is
    True (its voxel is an occupied candidate); beyond, the end is cut to
    ``o + normalized(p - o) * float(max_range)`` in float32 and ``hit`` is False.
    """
    d0 = np.float32(p0 - o0)
    d1 = np.float32(p1 - o1)
    d2 = np.float32(p2 - o2)
    nsq = np.float32(np.float32(np.float32(d0 * d0) + np.float32(d1 * d1)) + np.float32(d2 * d2))
    norm = math.sqrt(np.float64(nsq))
    if max_range < 0.0 or norm <= max_range:
        return p0, p1, p2, True
    flen = np.float32(norm)
    fmr = np.float32(max_range)
    e0 = np.float32(o0 + np.float32(np.float32(d0 / flen) * fmr))
    e1 = np.float32(o1 + np.float32(np.float32(d1 / flen) * fmr))
    e2 = np.float32(o2 + np.float32(np.float32(d2 / flen) * fmr))
    return e0, e1, e2, False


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


@njit(cache=True)
def _count_truncated(o, pts, max_range):
    n = 0
    for i in range(pts.shape[0]):
        hit = octomap_point_end(o[0], o[1], o[2], pts[i, 0], pts[i, 1], pts[i, 2], max_range)[3]
        n += 0 if hit else 1
    return n


def count_truncated(origin, points, max_range: float) -> int:
    """How many rays of a scan OctoMap cuts at ``max_range`` (float32 norm test, as computeUpdate)."""
    o = np.ascontiguousarray(origin, np.float32).reshape(3)
    return int(_count_truncated(o, np.ascontiguousarray(points, np.float32), float(max_range)))


@njit(cache=True)
def _count_end_outside(o, pts, rf, max_range):
    n = 0
    for i in range(pts.shape[0]):
        e0, e1, e2, _ = octomap_point_end(o[0], o[1], o[2], pts[i, 0], pts[i, 1], pts[i, 2], max_range)
        if not (
            _key_ok(octomap_key(e0, rf)) and _key_ok(octomap_key(e1, rf)) and _key_ok(octomap_key(e2, rf))
        ):
            n += 1
    return n


def count_end_outside_keys(origin, points, res: float, max_range: float | None) -> int:
    """How many rays of a scan end — at the point, or where ``max_range`` cuts them, as
    computeUpdate does — outside OctoMap's key range at ``res`` (OctoMap skips those rays)."""
    o = np.ascontiguousarray(origin, np.float32).reshape(3)
    mr = -1.0 if max_range is None else float(max_range)
    return int(_count_end_outside(o, np.ascontiguousarray(points, np.float32), 1.0 / float(res), mr))


@njit(cache=True, parallel=True)
def _scan_ends(o, pts, res, max_range, ends, end_keys, end_valid, truncated, caps):
    """computeUpdate's per-point branch: truncated end, occupied key, capacity of the ray."""
    rf = 1.0 / res
    for i in prange(pts.shape[0]):
        e0, e1, e2, hit = octomap_point_end(o[0], o[1], o[2], pts[i, 0], pts[i, 1], pts[i, 2], max_range)
        ends[i, 0] = e0
        ends[i, 1] = e1
        ends[i, 2] = e2
        k0 = octomap_key(e0, rf)
        k1 = octomap_key(e1, rf)
        k2 = octomap_key(e2, rf)
        ok = hit and _key_ok(k0) and _key_ok(k1) and _key_ok(k2)
        end_valid[i] = ok
        truncated[i] = not hit
        end_keys[i, 0] = k0 if ok else 0
        end_keys[i, 1] = k1 if ok else 0
        end_keys[i, 2] = k2 if ok else 0
        c = octomap_ray_capacity(o[0], o[1], o[2], e0, e1, e2, res)
        caps[i] = max(c, 0)


@njit(cache=True, parallel=True)
def _scan_fill(o, ends, res, offsets, free, counts):
    n = ends.shape[0]
    for i in prange(n):
        c = octomap_ray_keys_into(o[0], o[1], o[2], ends[i, 0], ends[i, 1], ends[i, 2], res, free, offsets[i])
        counts[i] = c if c > 0 else 0


def octomap_scan_rays(
    origin, points, res: float, max_range: float | None = None, buffer: np.ndarray | None = None
) -> ScanRays:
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
        cell_ray_into(
            o[0], o[1], o[2], ends[i, 0], ends[i, 1], ends[i, 2], inv, cell, out, offsets[i], include_end
        )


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


def traverse_cells_batch(
    origin, ends, cell_size: float, include_end: bool = True, max_range: float | None = None
) -> CellRays:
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


def traverse_cells(
    origin, end, cell_size: float, include_end: bool = True, max_range: float | None = None
) -> np.ndarray:
    """Cells (K, 3) int64 crossed by one segment, origin cell first (module docstring)."""
    e = np.asarray(end, dtype=np.float64).reshape(1, 3)
    return traverse_cells_batch(origin, e, cell_size, include_end, max_range).cells
