"""Reference (ground-truth) grids from meshes and total-station / TLS clouds (thesis §3.1.2).

A reference grid is a binary `VoxelGrid` on OctoMap's key lattice: 1.0 where the surface
(mesh) or enough points (clouds) lie, 0.0 everywhere else inside the grid's box.

* Meshes — ``method="exact"`` (default): every voxel the surface passes through, by a
  half-open triangle–box overlap test (see `mapqual.core.reference.mesh_voxels`); a point of the
  surface marks exactly the voxel ``coord_to_key`` gives it. ``method="slices"``: the
  thesis' slicer — horizontal planes on the voxel-layer boundaries ``z = k·res``, the
  intersection contour of plane ``k`` rasterised into layer ``k`` (faces lying in a plane
  are filled, solid interiors stay empty, gently sloping faces are only seen where a plane
  cuts them). Heights within 1e-9 voxel of a plane count as on it.
* Clouds — each station's points are moved by its own rigid transform into the reference
  frame and merged; a voxel holding ``>= min_points`` points is 1. Optional statistical
  outlier removal on the merged (cropped) cloud: a point is dropped when the mean distance
  to its ``k`` nearest neighbours (itself excluded) exceeds ``mean + std_ratio·std`` of
  that quantity over the cloud (population std).

Coordinates are rounded to float32 before keying, as OctoMap's ``point3d`` is float, so
every vertex / point lies in the voxel pyoctomap's ``coordToKey`` gives it.

The grid box is the key-lattice bounding box of the mesh / points (the voxel of the max
vertex included), intersected with ``crop`` — the voxels meeting the box
``[xmin, xmax) × [ymin, ymax) × [zmin, zmax)`` — and padded by ``pad`` voxels.

This module takes arrays (vertices and triangles, station points and poses); reading mesh,
world-folder and cloud files into them is the formats layer's job (``formats/clouds/reference_sources.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from mapqual.core.base.errors import ConfigError, ReferenceError_
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid, check_resolution
from mapqual.core.base.provenance import provenance

METHODS = ("exact", "slices")
MAX_VOXELS = 1_500_000_000  # 6 GB of float32: beyond this ask for --crop or a coarser --res
_CHUNK = 20000  # triangles per kernel call (progress granularity)
_SNAP = 1e-9  # voxel units: slice heights this close to a plane lie on it

Progress = Callable[[int, int], None]


def _check_crop(crop) -> np.ndarray | None:
    if crop is None:
        return None
    c = np.asarray(crop, dtype=np.float64).reshape(-1)
    if c.size != 6 or not np.all(np.isfinite(c)):
        raise ConfigError(
            f"--crop needs 6 finite numbers XMIN YMIN ZMIN XMAX YMAX ZMAX; got {list(np.ravel(crop))!r}"
        )
    if np.any(c[3:] <= c[:3]):
        raise ConfigError(f"--crop max corner must exceed the min corner on every axis; got {c.tolist()!r}")
    return c


def _scaled(coords: np.ndarray, res: float) -> np.ndarray:
    """Coordinates as OctoMap keys them: rounded to float32 (point3d), times 1/res in double."""
    with np.errstate(over="ignore"):
        c32 = np.asarray(coords, dtype=np.float64).astype(np.float32)
    return c32.astype(np.float64) * (1.0 / res)


def _beyond_key_range(lo_m, hi_m, res: float) -> ReferenceError_:
    return ReferenceError_(
        f"the reference spans {np.asarray(lo_m).tolist()} .. {np.asarray(hi_m).tolist()} m, beyond OctoMap's "
        f"key range (±{KEY_OFFSET * res:g} m at res {res} m); move the data near the origin (--recentre auto "
        "or 'X Y Z', --frame-transform) or crop it"
    )


def grid_box(
    lo_idx: np.ndarray, hi_idx: np.ndarray, res: float, crop=None, pad: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Voxel index range [lo, hi] (inclusive, key - 32768) of the grid, after crop and pad."""
    lo = np.asarray(lo_idx, dtype=np.int64).copy()
    hi = np.asarray(hi_idx, dtype=np.int64).copy()
    c = _check_crop(crop)
    if c is not None:
        inv = 1.0 / res
        clo = np.floor(c[:3] * inv).astype(np.int64)
        chi = np.ceil(c[3:] * inv).astype(np.int64) - 1
        lo, hi = np.maximum(lo, clo), np.minimum(hi, chi)
        if np.any(hi < lo):
            raise ReferenceError_(f"--crop {c.tolist()} does not overlap the reference data")
    pad = int(pad)
    if pad < 0:
        raise ConfigError(f"--pad must be >= 0 voxels; got {pad!r}")
    lo, hi = lo - pad, hi + pad
    if np.any(lo < -KEY_OFFSET) or np.any(hi >= KEY_OFFSET):
        raise _beyond_key_range(lo * res, (hi + 1) * res, res)
    n = int(np.prod(hi - lo + 1))
    if n > MAX_VOXELS:
        raise ReferenceError_(
            f"the reference grid would have {n:,} voxels ({(hi - lo + 1).tolist()} at res {res} m); "
            f"more than {MAX_VOXELS:,}: use --crop or a coarser --res"
        )
    return lo, hi


def _grid(
    occ: np.ndarray, lo: np.ndarray, res: float, frame_id: str, info: dict, parameters: dict
) -> VoxelGrid:
    info = {**info, "occupied_voxels": int(np.count_nonzero(occ))}
    meta = {"source": info.get("source"), "reference": info, "provenance": provenance(parameters=parameters)}
    return VoxelGrid(
        occ.astype(np.float32), res, lo + KEY_OFFSET, kind="binary", frame_id=frame_id, metadata=meta
    )


# --------------------------------------------------------------------------- meshes
def voxelize_mesh(
    vertices,
    triangles,
    res: float,
    method: str = "exact",
    bbox=None,
    pad: int = 0,
    frame_id: str = "map",
    source: str | None = None,
    progress: Progress | None = None,
) -> VoxelGrid:
    """Binary reference grid of a triangle mesh: 1 where the surface passes, 0 elsewhere.

    ``vertices`` (V, 3) metres in the reference frame, ``triangles`` (F, 3) vertex indices,
    ``bbox`` an optional crop box ``(xmin, ymin, zmin, xmax, ymax, zmax)``; ``progress``
    is called as ``progress(done, total)`` with triangle counts.
    """
    from mapqual.core.reference import mesh_voxels

    res = check_resolution(res)
    if method not in METHODS:
        raise ConfigError(f"--method {method!r}; expected one of {METHODS}")
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(triangles)
    where = source or "mesh"
    if V.ndim != 2 or V.shape[1] != 3:
        raise ReferenceError_(f"{where}: vertices must have shape (V, 3); got {V.shape!r}")
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and not np.issubdtype(F.dtype, np.integer)):
        raise ReferenceError_(
            f"{where}: triangles must be an integer array of shape (F, 3); got {F.shape!r} {F.dtype}"
        )
    if F.shape[0] == 0:
        raise ReferenceError_(f"{where}: the mesh has no triangle")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= V.shape[0]:
        raise ReferenceError_(
            f"{where}: triangle indices must lie in [0, {V.shape[0]}); got [{F.min()}, {F.max()}]"
        )
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    if not np.all(np.isfinite(V[used])):
        raise ReferenceError_(
            f"{where}: {int((~np.isfinite(V[used]).all(axis=1)).sum())} mesh vertices are not finite"
        )
    S = _scaled(V, res)
    if not np.all(np.isfinite(S[used])):
        raise ReferenceError_(f"{where}: mesh coordinates exceed the float32 range OctoMap keys with")
    if method == "slices":
        z = S[:, 2]
        zr = np.round(z)
        near = np.abs(z - zr) <= _SNAP * np.maximum(1.0, np.abs(z))
        S[near, 2] = zr[near]
    lo_idx = np.floor(S[used].min(axis=0)).astype(np.int64)
    hi_idx = np.floor(S[used].max(axis=0)).astype(np.int64)
    lo, hi = grid_box(lo_idx, hi_idx, res, bbox, pad)
    shape = tuple(int(v) for v in hi - lo + 1)
    out = np.zeros(shape, dtype=np.uint8)
    kernel = mesh_voxels.voxelize_exact_kernel if method == "exact" else mesh_voxels.voxelize_slices_kernel
    S = np.ascontiguousarray(S)
    total = int(F.shape[0])
    for start in range(0, total, _CHUNK):
        stop = min(start + _CHUNK, total)
        kernel(S, F, out, lo, start, stop)
        if progress is not None:
            progress(stop, total)
    info = {
        "source": source,
        "kind": "mesh",
        "method": method,
        "triangles": total,
        "vertices": int(V.shape[0]),
        "source_bbox": [V[used].min(axis=0).tolist(), V[used].max(axis=0).tolist()],
    }  # before any crop
    params = {
        "res": res,
        "method": method,
        "crop": None if bbox is None else list(map(float, np.ravel(bbox))),
        "pad": pad,
    }
    return _grid(out, lo, res, frame_id, info, params)


# --------------------------------------------------------------------------- clouds
def statistical_outlier_mask(points: np.ndarray, k: int, std_ratio: float) -> np.ndarray:
    """Boolean mask of the points kept by statistical outlier removal (see module doc)."""
    from scipy.spatial import cKDTree

    k = int(k)
    if k < 1:
        raise ConfigError(f"--outlier-removal K must be >= 1 neighbour; got {k!r}")
    std_ratio = float(std_ratio)
    if not np.isfinite(std_ratio) or std_ratio <= 0:
        raise ConfigError(f"--outlier-removal STD must be a positive number; got {std_ratio!r}")
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[0] <= k:
        raise ReferenceError_(f"outlier removal needs more than K={k} points; the cloud has {pts.shape[0]}")
    dist, _ = cKDTree(pts).query(pts, k=k + 1)
    mean_d = dist[:, 1:].mean(axis=1)
    return mean_d <= mean_d.mean() + std_ratio * mean_d.std()


def reference_from_clouds(
    stations: Sequence[tuple[np.ndarray, np.ndarray]],
    res: float,
    min_points: int = 1,
    crop=None,
    outlier_removal: tuple[int, float] | None = None,
    pad: int = 0,
    frame_id: str = "map",
    source: str | None = None,
    names: Sequence[str] | None = None,
) -> VoxelGrid:
    """Binary reference grid from TLS stations ``[(points (N,3) station frame, T 4x4), ...]``.

    Each station's points go through its own rigid transform ``T`` (station -> reference
    frame); all are merged; a voxel with at least ``min_points`` points is 1.
    """
    from mapqual.core.base.errors import TransformError
    from mapqual.core.base.transforms import check_transform, transform_points

    res = check_resolution(res)
    min_points = int(min_points)
    if min_points < 1:
        raise ConfigError(f"--min-points must be >= 1; got {min_points!r}")
    if not stations:
        raise ReferenceError_("no point-cloud station given")
    names = list(names) if names is not None else [f"station {i}" for i in range(len(stations))]
    merged, per_station = [], []
    for name, (pts, T) in zip(names, stations):
        pts = np.asarray(pts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ReferenceError_(f"{name}: points must have shape (N, 3); got {pts.shape!r}")
        try:
            T = check_transform(T, f"{name}: transform")
        except TransformError as err:
            raise ReferenceError_(str(err)) from err
        ok = np.isfinite(pts).all(axis=1)
        if not ok.any():
            raise ReferenceError_(f"{name}: the cloud has no finite point (empty cloud)")
        p = transform_points(T, pts[ok])
        merged.append(p)
        per_station.append({"name": name, "points": int(ok.sum()), "non_finite": int((~ok).sum())})
    pts = np.concatenate(merged)
    inv = 1.0 / res
    scaled = _scaled(pts, res)
    if not np.all(np.isfinite(scaled)):
        raise ReferenceError_("point coordinates exceed the float32 range OctoMap keys with")
    n_in = pts.shape[0]
    source_bbox = [pts.min(axis=0).tolist(), pts.max(axis=0).tolist()]  # before any crop
    c = _check_crop(crop)
    if c is not None:  # in voxel units before the keys are made (floor(s) >= lo iff s >= lo)
        clo = np.floor(c[:3] * inv).astype(np.int64)
        chi = np.ceil(c[3:] * inv).astype(np.int64) - 1
        keep = np.all((scaled >= clo) & (scaled < chi + 1), axis=1)
        pts, scaled = pts[keep], scaled[keep]
        if pts.shape[0] == 0:
            raise ReferenceError_(f"--crop {c.tolist()} keeps none of the {n_in} points")
    if np.any(scaled < -KEY_OFFSET) or np.any(scaled >= KEY_OFFSET):  # the real extent, before int64 keys
        raise _beyond_key_range(pts.min(axis=0), pts.max(axis=0), res)
    idx = np.floor(scaled).astype(np.int64)
    n_outliers = 0
    if outlier_removal is not None:
        k, ratio = outlier_removal
        keep = statistical_outlier_mask(pts, k, ratio)
        n_outliers = int((~keep).sum())
        pts, idx = pts[keep], idx[keep]
    lo, hi = grid_box(idx.min(axis=0), idx.max(axis=0), res, crop, pad)
    shape = hi - lo + 1
    rel = idx - lo
    lin = (rel[:, 0] * shape[1] + rel[:, 1]) * shape[2] + rel[:, 2]
    cells, counts = np.unique(lin, return_counts=True)
    occ: np.ndarray = np.zeros(int(np.prod(shape)), dtype=np.uint8)
    occ[cells[counts >= min_points]] = 1
    if min_points > 1 and not occ.any():
        raise ReferenceError_(
            f"{source}: no voxel holds --min-points {min_points} points (the fullest holds "
            f"{int(counts.max())}); nothing written"
        )
    occ = occ.reshape(tuple(int(s) for s in shape))
    info = {
        "source": source,
        "kind": "clouds",
        "source_bbox": source_bbox,
        "stations": per_station,
        "points_used": int(pts.shape[0]),
        "points_cropped": int(n_in - (pts.shape[0] + n_outliers)),
        "points_outliers": n_outliers,
        "voxels_below_min_points": int(np.count_nonzero(counts < min_points)),
    }
    params = {
        "res": res,
        "min_points": min_points,
        "crop": None if c is None else c.tolist(),
        "outlier_removal": None if outlier_removal is None else list(outlier_removal),
        "pad": pad,
    }
    return _grid(occ, lo, res, frame_id, info, params)
