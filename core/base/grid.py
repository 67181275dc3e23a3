"""`VoxelGrid`: a dense block of voxels on OctoMap's key lattice, with its metadata.

Keys follow OctoMap: ``key = floor(c * (1/res)) + 32768`` per axis — note the
multiplication by the reciprocal, exactly as OctoMap's ``coordToKey`` does, which differs
from ``floor(c / res)`` for coordinates on voxel boundaries — and the voxel centre is
``(key - 32768 + 0.5) * res``.

A grid stores one float32 value per voxel; ``kind`` says what the value is:

* ``"logodds"``  — occupancy log-odds as OctoMap stores them (maps built by mapqual/OctoMap);
* ``"probability"`` — occupancy probability in [0, 1];
* ``"binary"``   — reference grids, 1.0 occupied, 0.0 empty.

Unknown (never updated) voxels are NaN in every kind. `probability(unknown=0.5)` gives
what the cuboid code needs (thesis §3.1.2: unknown becomes 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapqual.core.base.errors import GridError

KEY_OFFSET = 32768  # OctoMap's tree_max_val for depth 16
GRID_KINDS = ("logodds", "probability", "binary")


def coord_to_key(coords: np.ndarray, res: float) -> np.ndarray:
    """OctoMap keys (int64) of coordinates (any shape, last axis xyz), as ``coordToKey``.

    OctoMap keys float32 ``point3d`` coordinates (promoted to double). To match it on
    coordinates held as float64, pass them through ``np.float32`` first (e.g. 0.7 keys to
    index 7 in float64 but to 6 as float32 0.699999988).
    """
    inv = 1.0 / float(res)
    return np.floor(np.asarray(coords, dtype=np.float64) * inv).astype(np.int64) + KEY_OFFSET


def key_to_coord(keys: np.ndarray, res: float) -> np.ndarray:
    """Voxel-centre coordinates of OctoMap keys, as ``keyToCoord``."""
    return (np.asarray(keys, dtype=np.float64) - KEY_OFFSET + 0.5) * float(res)


def check_resolution(res: float, what: str = "--res") -> float:
    res = float(res)
    if not np.isfinite(res) or res <= 0:
        raise GridError(f"{what} must be a positive finite length in metres; got {res!r}")
    return res


@dataclass
class VoxelGrid:
    """Dense voxel block ``values[i, j, k]`` for key ``origin_key + (i, j, k)``."""

    values: np.ndarray
    res: float
    origin_key: np.ndarray
    kind: str = "probability"
    frame_id: str = "map"
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.res = check_resolution(self.res, "grid resolution")
        self.values = np.asarray(self.values, dtype=np.float32)
        if self.values.ndim != 3:
            raise GridError(f"grid values must be 3D; got shape {self.values.shape}")
        self.origin_key = np.asarray(self.origin_key, dtype=np.int64).reshape(3)
        if self.kind not in GRID_KINDS:
            raise GridError(f"grid kind {self.kind!r}; expected one of {GRID_KINDS}")

    # geometry -----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.values.shape)  # type: ignore[return-value]

    @property
    def bbox_min(self) -> np.ndarray:
        """Min corner in metres (a voxel boundary)."""
        return (self.origin_key - KEY_OFFSET).astype(np.float64) * self.res

    @property
    def bbox_max(self) -> np.ndarray:
        """Max corner in metres (a voxel boundary)."""
        return (self.origin_key - KEY_OFFSET + np.array(self.shape)).astype(np.float64) * self.res

    def index_of(self, coords: np.ndarray) -> np.ndarray:
        """Array indices (int64, may be out of range) of the voxels containing coords."""
        return coord_to_key(coords, self.res) - self.origin_key

    def centers(self, idx: np.ndarray) -> np.ndarray:
        """Voxel-centre coordinates of array indices."""
        return key_to_coord(np.asarray(idx) + self.origin_key, self.res)

    # values ---------------------------------------------------------------------------
    @property
    def known(self) -> np.ndarray:
        return ~np.isnan(self.values)

    def probability(self, unknown: float | None = np.nan) -> np.ndarray:
        """Occupancy probability per voxel (float32); unknown voxels get ``unknown``."""
        v = self.values
        if self.kind == "logodds":
            with np.errstate(over="ignore"):
                p = (1.0 / (1.0 + np.exp(-v.astype(np.float64)))).astype(np.float32)
        else:
            p = v.copy()
        if unknown is not None and not (isinstance(unknown, float) and np.isnan(unknown)):
            p[np.isnan(p)] = unknown
        return p

    def occupied(self, threshold: float = 0.5) -> np.ndarray:
        """Boolean mask of voxels with probability strictly above ``threshold``."""
        p = self.probability()
        with np.errstate(invalid="ignore"):
            return p > threshold

    def counts(self) -> dict:
        known = self.known
        occ = self.occupied()
        return {
            "voxels": int(self.values.size),
            "known": int(known.sum()),
            "occupied": int(occ.sum()),
            "free": int(known.sum() - occ.sum()),
        }

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "res": self.res,
            "frame_id": self.frame_id,
            "shape": list(self.shape),
            "origin_key": self.origin_key.tolist(),
            "bbox_min": self.bbox_min.tolist(),
            "bbox_max": self.bbox_max.tolist(),
            **self.counts(),
        }

    def crop_keys(self, kmin: np.ndarray, kmax: np.ndarray) -> VoxelGrid:
        """Sub-grid over keys [kmin, kmax) (clipped to this grid), values copied."""
        lo = np.maximum(np.asarray(kmin) - self.origin_key, 0)
        hi = np.minimum(np.asarray(kmax) - self.origin_key, self.shape)
        if np.any(hi <= lo):
            raise GridError("crop box does not overlap the grid")
        v = self.values[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]].copy()
        return VoxelGrid(v, self.res, self.origin_key + lo, self.kind, self.frame_id, dict(self.metadata))
