"""Cuboids (thesis §3.1.2, Algorithm 1): aligned ``n×n×n`` blocks of a map and a reference.

Cuboid-index convention (shared with the viewpoint statistics grid G, thesis §5.2.1)
------------------------------------------------------------------------------------
A cuboid is a cell of the grid of edge ``RES`` aligned on multiples of ``RES`` in the
reference frame; the vertical tiling may start at ``z_offset`` (a multiple of ``res``)::

    (ix, iy, iz) = floor((x, y, z - z_offset) / RES)          # cuboid_cell_index
    min corner   = (ix·RES, iy·RES, iz·RES + z_offset)

Because ``n = RES/res`` is an integer, a voxel of OctoMap key ``k`` (``k - 32768`` voxels
from the origin) lies in cuboid ``floor((k - 32768 - z_offset/res) / n)`` per axis, so
cuboid and voxel boundaries coincide. The flat integer id packs the three indices into
one int64 (21 bits each, offset by 2²⁰; indices must lie in [-2²⁰, 2²⁰))::

    cuboid_id = (ix + 2²⁰) << 42 | (iy + 2²⁰) << 21 | (iz + 2²⁰)

Inside a cuboid, arrays are ``[i, j, k]`` = local ``(x, y, z)`` voxel indices, flattened
``i·n² + j·n + k`` where a flat vector is needed (the Wasserstein histograms).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapqual.core.base.errors import ConfigError, GridError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.quality.placement import CuboidPlacement

OBSERVED_LOW = 0.4  # a voxel with p <= 0.4 or p >= 0.6 makes its cuboid "observed" (thesis §4.2.1)
OBSERVED_HIGH = 0.6
_OBS_TOL = 1e-6  # float32 probabilities of exactly 0.4 / 0.6 count as observed
OBSERVED_BOUNDS = (OBSERVED_LOW + _OBS_TOL, OBSERVED_HIGH - _OBS_TOL)  # observed: p <= lo or p >= hi
_ID_BITS = 21
_ID_OFFSET = 1 << (_ID_BITS - 1)
_ID_MASK = (1 << _ID_BITS) - 1


# ------------------------------------------------------------------------- conventions
def voxels_per_cuboid(cuboid: float, res: float) -> int:
    """``n = RES/res``; a ConfigError unless it is an integer >= 2."""
    cuboid = float(cuboid)
    if not np.isfinite(cuboid) or cuboid <= 0:
        raise ConfigError(f"--cuboid (RES) must be a positive length in metres; got {cuboid!r}")
    ratio = cuboid / float(res)
    n = int(round(ratio))
    if abs(ratio - n) > 1e-6 * max(1.0, ratio):
        raise ConfigError(
            f"cuboid edge RES={cuboid!r} m is not a whole number of voxels of res={res!r} m "
            f"(RES/res={ratio:.6g}); expected an integer >= 2"
        )
    if n < 2:
        raise ConfigError(f"cuboid edge RES={cuboid!r} m gives RES/res={n}; expected an integer >= 2")
    return n


RES_RTOL = 1e-6  # resolutions this close are one (a res stored as float32 is 1.5e-8 off its float64)


def _z_offset_voxels(z_offset: float, res: float, option: str = "--z-offset") -> int:
    try:
        ratio = float(z_offset) / float(res)
    except (TypeError, ValueError):
        raise ConfigError(f"{option} {z_offset!r}: expected a height in metres") from None
    if not np.isfinite(ratio):
        raise ConfigError(f"{option} {z_offset!r}: expected a finite height in metres")
    if abs(ratio) >= KEY_OFFSET:
        raise ConfigError(
            f"{option} {z_offset!r} m is beyond the ±{KEY_OFFSET * float(res):g} m that grids at res "
            f"{res!r} m can address"
        )
    k = int(round(ratio))
    if abs(ratio - k) > 1e-6 * max(1.0, abs(ratio)):
        raise ConfigError(f"{option} {z_offset!r} m is not a multiple of the voxel size res={res!r} m")
    return k


def cuboid_cell_index(coords: np.ndarray, cuboid: float, z_offset: float = 0.0) -> np.ndarray:
    """Cuboid index ``floor((x, y, z - z_offset) / RES)`` (int64, shape (..., 3))."""
    c = np.asarray(coords, dtype=np.float64)
    if c.shape[-1] != 3:
        raise GridError(f"coordinates must have 3 components on the last axis; got shape {c.shape}")
    shifted = c - np.array([0.0, 0.0, float(z_offset)])
    return np.floor(shifted / float(cuboid)).astype(np.int64)


def cuboid_flat_id(index: np.ndarray) -> np.ndarray:
    """Flat int64 id of cuboid indices ``(..., 3)`` (see the module docstring)."""
    idx = np.asarray(index, dtype=np.int64)
    if idx.shape[-1] != 3:
        raise GridError(f"cuboid indices must have 3 components; got shape {idx.shape}")
    if idx.size and (idx.min() < -_ID_OFFSET or idx.max() >= _ID_OFFSET):
        raise GridError(
            f"cuboid index outside [-{_ID_OFFSET}, {_ID_OFFSET}); got range [{idx.min()}, {idx.max()}]"
        )
    s = idx + _ID_OFFSET
    return (s[..., 0] << (2 * _ID_BITS)) | (s[..., 1] << _ID_BITS) | s[..., 2]


def cuboid_index_from_id(ids: np.ndarray) -> np.ndarray:
    """Inverse of `cuboid_flat_id`: (..., 3) int64 indices."""
    i = np.asarray(ids, dtype=np.int64)
    return (
        np.stack([(i >> (2 * _ID_BITS)) & _ID_MASK, (i >> _ID_BITS) & _ID_MASK, i & _ID_MASK], axis=-1)
        - _ID_OFFSET
    )


def observed_mask(rec: np.ndarray) -> np.ndarray:
    """(K,) bool: some voxel of the cuboid has ``p <= 0.4`` or ``p >= 0.6``."""
    r = np.asarray(rec).reshape(len(rec), -1)
    lo, hi = (np.float64(b) for b in OBSERVED_BOUNDS)
    return ((r <= lo) | (r >= hi)).any(axis=1)


# ------------------------------------------------------------------------- the set
@dataclass
class CuboidSet(CuboidPlacement):
    """Aligned cuboid pairs ``gt``/``rec`` (K, n, n, n), one row per cuboid.

    ``gt`` is uint8 0/1 (anything else is binarised at ``> 0.5``; one byte per voxel keeps
    the metric kernels' memory traffic low); ``rec`` float32 is the occupancy probability with
    unknown = 0.5, or ``None`` for reference-only sets (degradation studies start from ``gt``).
    ``index`` (K, 3) int64 cuboid indices, ``min_corner`` (K, 3) metres, ``occ`` (K,) True for
    U_occ, ``observed`` (K,) the thesis §4.2.1 test (all True for reference-only sets).
    """

    gt: np.ndarray
    rec: np.ndarray | None
    index: np.ndarray
    res: float
    cuboid: float
    z_offset: float = 0.0
    frame_id: str = "map"
    # None: derived in __post_init__ (from gt, from rec); arrays from then on
    occ: np.ndarray = None  # type: ignore[assignment]
    observed: np.ndarray = None  # type: ignore[assignment]
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        g = np.asarray(self.gt)
        if g.dtype != np.uint8 or (g.size and g.max() > 1):
            g = g > 0.5
        self.gt = np.ascontiguousarray(g, dtype=np.uint8)
        if self.gt.ndim != 4 or len(set(self.gt.shape[1:])) != 1:
            raise GridError(f"cuboid arrays must be (K, n, n, n); got gt shape {self.gt.shape}")
        if self.rec is not None:
            self.rec = np.ascontiguousarray(self.rec, dtype=np.float32)
            if self.rec.shape != self.gt.shape:
                raise GridError(
                    f"gt and rec cuboid arrays differ in shape: {self.gt.shape} vs {self.rec.shape}"
                )
        k = self.gt.shape[0]
        self.index = np.asarray(self.index, dtype=np.int64).reshape(k, 3)
        occ = (self.gt.reshape(k, -1) > 0.5).any(axis=1) if self.occ is None else self.occ
        self.occ = np.asarray(occ, dtype=bool).reshape(k)
        if self.observed is None:
            self.observed = observed_mask(self.rec) if self.rec is not None else np.ones(k, bool)
        self.observed = np.asarray(self.observed, dtype=bool).reshape(k)
        if voxels_per_cuboid(self.cuboid, self.res) != self.n:
            raise GridError(
                f"cuboid arrays of edge {self.n} voxels do not match RES={self.cuboid} m / res={self.res} m"
            )

    def __len__(self) -> int:
        return int(self.gt.shape[0])

    @property
    def n(self) -> int:
        return int(self.gt.shape[1])

    @property
    def ids(self) -> np.ndarray:
        return cuboid_flat_id(self.index)

    @property
    def n_gt(self) -> np.ndarray:
        return (self.gt.reshape(len(self), -1) > 0.5).sum(axis=1)

    def subset(self, rows) -> CuboidSet:
        rows = np.asarray(rows)
        return CuboidSet(
            self.gt[rows],
            None if self.rec is None else self.rec[rows],
            self.index[rows],
            self.res,
            self.cuboid,
            self.z_offset,
            self.frame_id,
            self.occ[rows],
            self.observed[rows],
            dict(self.metadata),
        )

    def find(self, xyz) -> int:
        """Row of the cuboid containing point ``xyz``; GridError if none."""
        want = cuboid_cell_index(np.asarray(xyz, dtype=np.float64).reshape(3), self.cuboid, self.z_offset)
        hit = np.flatnonzero((self.index == want).all(axis=1))
        if not len(hit):
            raise GridError(
                f"no cuboid contains {tuple(float(c) for c in np.ravel(xyz))} (cuboid index "
                f"{tuple(want.tolist())})"
            )
        return int(hit[0])


# ------------------------------------------------------------------------- extraction
def _cuboid_range(lo_vox: np.ndarray, hi_vox: np.ndarray, n: int, zoff: int) -> tuple[np.ndarray, np.ndarray]:
    """Whole cuboids inside voxel range [lo, hi) (voxel units from the origin)."""
    off = np.array([0, 0, zoff], dtype=np.int64)
    c_lo = -((-(lo_vox - off)) // n)  # ceil division
    c_hi = (hi_vox - off) // n
    return c_lo, c_hi


def _crop_voxels(crop, res: float) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(crop, dtype=np.float64).reshape(-1)
    if c.size != 6 or not np.isfinite(c).all() or np.any(c[3:] <= c[:3]):
        raise ConfigError(f"--crop must be XMIN YMIN ZMIN XMAX YMAX ZMAX with max > min; got {c.tolist()}")
    return np.ceil(c[:3] / res - 1e-9).astype(np.int64), np.floor(c[3:] / res + 1e-9).astype(np.int64)


def _blocks(values: np.ndarray, start: np.ndarray, counts: np.ndarray, n: int) -> np.ndarray:
    """(K, n, n, n) blocks of ``values`` starting at array index ``start``."""
    cx, cy, cz = (int(c) for c in counts)
    sub = values[start[0] : start[0] + cx * n, start[1] : start[1] + cy * n, start[2] : start[2] + cz * n]
    return np.ascontiguousarray(
        sub.reshape(cx, n, cy, n, cz, n).transpose(0, 2, 4, 1, 3, 5).reshape(-1, n, n, n)
    )


def _grid_index(c_lo: np.ndarray, counts: np.ndarray) -> np.ndarray:
    axes = [np.arange(c_lo[a], c_lo[a] + counts[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.int64)


def reference_occupancy(ref: VoxelGrid) -> np.ndarray:
    """0/1 uint8 values of a reference grid (p > 0.5 occupied; unknown counts as empty)."""
    return (ref.probability(unknown=0.0) > 0.5).view(np.uint8)


def _tile(
    grids: list[VoxelGrid], cuboid: float, z_offset: float, crop
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    res = grids[0].res
    n = voxels_per_cuboid(cuboid, res)
    zoff = _z_offset_voxels(z_offset, res)
    lo = np.max([g.origin_key - KEY_OFFSET for g in grids], axis=0)
    hi = np.min([g.origin_key - KEY_OFFSET + np.array(g.shape) for g in grids], axis=0)
    if crop is not None:
        c_lo, c_hi = _crop_voxels(crop, res)
        lo, hi = np.maximum(lo, c_lo), np.minimum(hi, c_hi)
    q_lo, q_hi = _cuboid_range(lo, hi, n, zoff)
    counts = q_hi - q_lo
    if np.any(hi <= lo) or np.any(counts <= 0):
        what = "the grids' bounding boxes" + (" and the crop box" if crop is not None else "")
        ext = (
            ", ".join(f"[{a * res:.3f}, {b * res:.3f}]" for a, b in zip(lo, hi))
            if np.all(hi > lo)
            else "empty"
        )
        raise GridError(
            f"{what} overlap by less than one whole {cuboid} m cuboid (overlap x/y/z: {ext}); nothing to "
            "compare"
        )
    return n, q_lo, counts, np.array([0, 0, zoff], dtype=np.int64)


def extract_cuboids(
    map_grid: VoxelGrid,
    ref_grid: VoxelGrid,
    cuboid: float = 1.0,
    z_offset: float = 0.0,
    crop=None,
) -> CuboidSet:
    """Algorithm 1: whole RES-aligned cuboids of the bounding-box intersection of map and reference."""
    if not np.isclose(map_grid.res, ref_grid.res, rtol=RES_RTOL, atol=0.0):
        raise GridError(
            f"map and reference resolutions differ: map res={map_grid.res!r} m, reference "
            f"res={ref_grid.res!r} m; rebuild one at the other's resolution"
        )
    n, q_lo, counts, off = _tile([map_grid, ref_grid], cuboid, z_offset, crop)
    start_vox = q_lo * n + off
    rec = _blocks(
        map_grid.probability(unknown=0.5), start_vox - (map_grid.origin_key - KEY_OFFSET), counts, n
    )
    gt = _blocks(reference_occupancy(ref_grid), start_vox - (ref_grid.origin_key - KEY_OFFSET), counts, n)
    meta = {
        "map": map_grid.describe() | {"source": map_grid.metadata.get("source")},
        "reference": ref_grid.describe() | {"source": ref_grid.metadata.get("source")},
        "grid_cuboids": counts.tolist(),
    }
    if map_grid.frame_id != ref_grid.frame_id:
        meta["frame_warning"] = (
            f"map frame {map_grid.frame_id!r} differs from reference frame {ref_grid.frame_id!r}"
        )
    return CuboidSet(
        gt,
        rec,
        _grid_index(q_lo, counts),
        map_grid.res,
        float(cuboid),
        float(z_offset),
        ref_grid.frame_id,
        metadata=meta,
    )


def extract_reference_cuboids(
    ref_grid: VoxelGrid,
    cuboid: float = 1.0,
    z_offset: float = 0.0,
    crop=None,
    occupied_only: bool = True,
) -> CuboidSet:
    """Reference-only cuboids (``rec = None``); by default only U_occ (``n_gt > 0``)."""
    n, q_lo, counts, off = _tile([ref_grid], cuboid, z_offset, crop)
    gt = _blocks(
        reference_occupancy(ref_grid), q_lo * n + off - (ref_grid.origin_key - KEY_OFFSET), counts, n
    )
    index = _grid_index(q_lo, counts)
    meta = {
        "reference": ref_grid.describe() | {"source": ref_grid.metadata.get("source")},
        "reference_only": True,
    }
    cs = CuboidSet(
        gt, None, index, ref_grid.res, float(cuboid), float(z_offset), ref_grid.frame_id, metadata=meta
    )
    return cs.subset(np.flatnonzero(cs.occ)) if occupied_only else cs


def attach_map(cset: CuboidSet, map_grid: VoxelGrid) -> CuboidSet:
    """Fill ``rec`` of a (reference-only) set from a map. As `extract_cuboids` tiles only the
    intersection of the two grids, only the cuboids lying wholly inside the map's grid are
    kept (a `GridError` if there is none); unknown voxels of the map are 0.5."""
    if not np.isclose(map_grid.res, cset.res, rtol=RES_RTOL, atol=0.0):
        raise GridError(f"map res={map_grid.res!r} m differs from the cuboids' res={cset.res!r} m")
    n = cset.n
    zoff = _z_offset_voxels(cset.z_offset, cset.res)
    start = cset.index * n + np.array([0, 0, zoff]) - (map_grid.origin_key - KEY_OFFSET)  # (K, 3) array index
    p = map_grid.probability(unknown=0.5)
    inside = np.flatnonzero(np.all((start >= 0) & (start + n <= np.array(p.shape)), axis=1))
    if not inside.size:
        raise GridError(
            f"the map covers none of the {len(cset)} cuboids wholly (less than one whole cuboid of "
            f"{cset.cuboid:g} m in common)"
        )
    cset = cset.subset(inside)
    start = start[inside]
    rec = np.empty(cset.gt.shape, dtype=np.float32)
    for r, (a0, a1, a2) in enumerate(start):
        rec[r] = p[a0 : a0 + n, a1 : a1 + n, a2 : a2 + n]
    meta = dict(cset.metadata) | {
        "map": map_grid.describe() | {"source": map_grid.metadata.get("source")},
        "reference_only": False,
    }
    obs = observed_mask(rec)  # what CuboidSet derives from rec when given None
    return CuboidSet(
        cset.gt, rec, cset.index, cset.res, cset.cuboid, cset.z_offset, cset.frame_id, cset.occ, obs, meta
    )


def _map_blocks(map_grid: VoxelGrid, index: np.ndarray, n: int, zoff: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, n, n, n) float32 map probabilities of the cuboids ``index`` (unknown = 0.5, also
    outside the map's grid) and (K,) bool: the cuboid lies wholly inside the grid."""
    k = len(index)
    rec = np.full((k, n, n, n), np.float32(0.5), dtype=np.float32)
    if not k:
        return rec, np.zeros(0, bool)
    p = map_grid.probability(unknown=0.5)
    start = index * n + np.array([0, 0, zoff]) - (map_grid.origin_key - KEY_OFFSET)  # (K, 3) array index
    shape = np.array(p.shape)
    inside = np.all((start >= 0) & (start + n <= shape), axis=1)
    lo, hi = np.clip(start, 0, shape), np.clip(start + n, 0, shape)
    for r in np.flatnonzero(np.all(hi > lo, axis=1)):
        (a0, a1, a2), (b0, b1, b2) = lo[r], hi[r]
        o = lo[r] - start[r]
        rec[r, o[0] : o[0] + b0 - a0, o[1] : o[1] + b1 - a1, o[2] : o[2] + b2 - a2] = p[a0:b0, a1:b1, a2:b2]
    return rec, inside


def extract_common_cuboids(
    map_grids: list[VoxelGrid],
    ref: VoxelGrid | CuboidSet,
    cuboid: float = 1.0,
    z_offset: float = 0.0,
    crop=None,
) -> tuple[list[CuboidSet], list[int]]:
    """Algorithm 1 for several maps against one reference, on ONE cuboid set for all.

    The set is the reference's whole RES-aligned cuboids (a cuboids file's own, for a
    `CuboidSet`) inside the ``crop`` box when one is given, otherwise those lying wholly
    inside at least one map's grid (the union of the maps' space). A cuboid a map's grid does
    not wholly cover stays in that map's set: its voxels outside the grid are unknown
    (p = 0.5), as unobserved voxels inside a map are, so the cuboid is unobserved unless the
    map observed its part. For one map without ``crop`` this is `extract_cuboids`' set.
    Returns one `CuboidSet` per map (same ``index``, ``gt`` and ``occ``; ``rec`` and
    ``observed`` the map's) and, per map, how many cuboids its grid does not wholly cover.
    """
    if not map_grids:
        raise ConfigError("no map to compare")
    res = ref.res
    for g in map_grids:
        if not np.isclose(g.res, res, rtol=RES_RTOL, atol=0.0):
            raise GridError(
                f"map and reference resolutions differ: map res={g.res!r} m, reference res={res!r} m; "
                "rebuild one at the other's resolution"
            )
    n = voxels_per_cuboid(cuboid, res)
    if isinstance(ref, CuboidSet):
        zoff = _z_offset_voxels(ref.z_offset, res)
        cuboid, z_offset = ref.cuboid, ref.z_offset
        base = ref.subset(np.arange(len(ref)))
        if crop is not None:
            c_lo, c_hi = _crop_voxels(crop, res)
            s = base.index * n + np.array([0, 0, zoff])
            base = base.subset(np.flatnonzero(np.all((s >= c_lo) & (s + n <= c_hi), axis=1)))
        ref_meta = dict(ref.metadata)
        frame = ref.frame_id
    else:
        zoff = _z_offset_voxels(z_offset, res)
        box = crop
        if box is None:  # the maps' hull (voxel boundaries); the union is kept below
            lo = np.min([g.origin_key - KEY_OFFSET for g in map_grids], axis=0)
            hi = np.max([g.origin_key - KEY_OFFSET + np.array(g.shape) for g in map_grids], axis=0)
            box = (*(lo * res), *(hi * res))
        base = extract_reference_cuboids(ref, cuboid, z_offset, box, occupied_only=False)
        ref_meta = {"reference": base.metadata["reference"]}
        frame = ref.frame_id
    blocks = [_map_blocks(g, base.index, n, zoff) for g in map_grids]
    if crop is None:  # the union of the maps' grids
        keep = np.flatnonzero(np.any([inside for _, inside in blocks], axis=0))
        if not keep.size:
            raise GridError(
                f"no whole {cuboid:g} m cuboid of the reference lies inside any of the {len(map_grids)} "
                "maps' grids; nothing to compare"
            )
        base = base.subset(keep)
        blocks = [(rec[keep], inside[keep]) for rec, inside in blocks]
    out, outside = [], []
    for g, (rec, inside) in zip(map_grids, blocks, strict=True):
        meta = ref_meta | {
            "map": g.describe() | {"source": g.metadata.get("source")},
            "reference_only": False,
            "common_cuboids": {"maps": len(map_grids), "outside_this_map": int((~inside).sum())},
        }
        if g.frame_id != frame:
            meta["frame_warning"] = f"map frame {g.frame_id!r} differs from reference frame {frame!r}"
        out.append(
            CuboidSet(
                base.gt, rec, base.index, res, float(cuboid), float(z_offset), frame, base.occ, metadata=meta
            )
        )
        outside.append(int((~inside).sum()))
    return out, outside
