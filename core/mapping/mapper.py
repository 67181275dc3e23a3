"""Occupancy mapping with OctoMap's exact semantics, sparse and parallel (thesis §3.1.1).

`OccupancyMapper` reproduces OctoMap's ``insertPointCloud(cloud, origin, maxrange,
lazy_eval=true, discretize=false)`` voxel for voxel, log-odds bit for bit:

* per scan, non-finite points are dropped, then (octomap_server's ``pointcloud_min_z`` /
  ``pointcloud_max_z`` pass-through filter, applied to endpoints in the fixed frame,
  limits inclusive) points with z outside ``z_range`` are dropped *with their ray*;
* rays as OctoMap's ``computeUpdate`` (`mapqual.core.base.raytrace`): within ``max_range`` the
  free keys of the ray and the occupied end key; beyond, free keys up to the float32 cut
  point and no occupied key (insertPointCloud does not free the cut end voxel; note that
  octomap_server's own insertScan additionally frees it);
* each key is updated once per scan and occupied wins (a per-scan bit per voxel; hits first);
* update as ``updateNode``/``updateNodeLogOdds``: a new voxel starts at 0; an update is
  skipped when a hit meets a voxel already at the upper clamp (or a miss one at the lower);
  otherwise ``v += update`` in float32 then clamped. The constants are OctoMap's
  ``float(log(p / (1 - p)))`` computed in double.

Storage is sparse (`mapqual.core.mapping.block_store`): 8×8×8 blocks found through hash tables,
so memory follows the observed volume, never the bounding box. With ``threads = T`` the
blocks are split into P partitions (P the largest power of two ≤ T), one per thread; scans
are queued and applied in batches of 16, each thread applying every scan, in order, to the
voxels it owns: one writer per voxel, no locks, no barrier per scan, and the same map for
any T. Queued scans are applied before any read-out (or by `flush`). OctoMap's tree (depth 16) limits
coordinates to ±32768·res (±3276.8 m at 0.1 m); rays leaving it are skipped, as OctoMap.

`mapqual.formats.octomap.engines.make_mapper(engine=...)` gives this mapper (``native``) or
the real library behind the same interface (``octomap``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mapqual.core.base.errors import MappingError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.base.raytrace import count_end_outside_keys, count_truncated
from mapqual.core.base.scan import Scan
from mapqual.core.mapping.block_store import BlockStore
from mapqual.core.mapping.config import CLAMP_MAX, CLAMP_MIN, MAX_RANGE, PROB_HIT, PROB_MISS, RES


def octomap_logodds(p: float) -> np.float32:
    """OctoMap's ``logodds(double p)``: ``(float) log(p / (1 - p))``."""
    return np.float32(math.log(p / (1.0 - p)))


def hits_to_exceed(p_hat: float, prob_hit: float = PROB_HIT, clamp_max: float = CLAMP_MAX) -> int | None:
    """Hits an unknown voxel needs, with no miss in between, before its probability exceeds ``p_hat``.

    OctoMap's update rule as `OccupancyMapper` applies it: the first hit creates the voxel at
    ``0 + logodds(prob_hit)``, each further hit adds ``logodds(prob_hit)`` in float32 and
    clamps at ``logodds(clamp_max)``; the probability ``1 / (1 + exp(-v))`` is compared
    strictly (``p > p_hat``) as the metrics do. Without the clamp this is
    ``ceil(logit(p_hat) / logit(prob_hit))`` hits (one more when the ratio is a whole
    number); None when the clamp keeps ``p`` at or below ``p_hat`` for ever.
    """
    hit, cmax = octomap_logodds(prob_hit), octomap_logodds(clamp_max)
    if not hit > 0:
        return None
    v, k = np.float32(0.0), 0
    while True:
        k += 1
        v = np.float32(min(np.float32(v + hit), cmax))
        p = float(np.float32(1.0 / (1.0 + math.exp(-float(v)))))
        if p > float(p_hat):
            return k
        if v >= cmax:
            return None


def _check_prob(name: str, p: float, lo: float = 0.0, hi: float = 1.0) -> float:
    p = float(p)
    if not math.isfinite(p) or not lo < p < hi:
        raise MappingError(f"{name} must be a probability in ({lo}, {hi}); got {p!r}")
    return p


def check_res(res) -> float:
    try:
        r = float(res)
    except (TypeError, ValueError) as err:
        raise MappingError(f"--res must be a number of metres; got {res!r}") from err
    if not math.isfinite(r) or r <= 0:
        raise MappingError(f"--res must be a positive voxel edge in metres; got {res!r}")
    return r


def check_max_range(max_range) -> float | None:
    """A positive range in metres, or None (OctoMap's -1: unlimited)."""
    if max_range is None:
        return None
    try:
        r = float(max_range)
    except (TypeError, ValueError) as err:
        raise MappingError(f"--max-range must be a number of metres; got {max_range!r}") from err
    if not math.isfinite(r) or r <= 0:
        raise MappingError(f"--max-range must be a positive distance in metres; got {max_range!r}")
    return r


def check_threads(threads) -> int:
    import numba

    avail = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]  # set from the environment at import
    t = avail if threads is None else int(threads)
    if t < 1:
        raise MappingError(f"--threads must be >= 1; got {threads!r}")
    return min(t, avail)


def check_sensor_model(prob_hit: float, prob_miss: float, clamp_min: float, clamp_max: float) -> None:
    """OctoMap's constraints: hit log-odds >= 0, miss log-odds <= 0, clamps ordered, all in (0, 1)."""
    for name, p in (
        ("--prob-hit", prob_hit),
        ("--prob-miss", prob_miss),
        ("--clamp-min", clamp_min),
        ("--clamp-max", clamp_max),
    ):
        _check_prob(name, p)
    if float(prob_hit) < 0.5:
        raise MappingError(f"--prob-hit must be >= 0.5 (a hit raises occupancy); got {prob_hit!r}")
    if float(prob_miss) > 0.5:
        raise MappingError(f"--prob-miss must be <= 0.5 (a miss lowers occupancy); got {prob_miss!r}")
    if not float(clamp_min) < float(clamp_max):
        raise MappingError(f"--clamp-min must be below --clamp-max; got {clamp_min!r} >= {clamp_max!r}")


def check_z_range(z_range) -> tuple[float, float] | None:
    if z_range is None:
        return None
    try:
        zmin, zmax = (float(z) for z in z_range)
    except (TypeError, ValueError) as err:
        raise MappingError(f"--z-range must be two numbers ZMIN ZMAX; got {z_range!r}") from err
    if not (math.isfinite(zmin) and math.isfinite(zmax)) or zmin > zmax:
        raise MappingError(f"--z-range must be finite with ZMIN <= ZMAX; got {tuple(z_range)!r}")
    return zmin, zmax


def _outside_keys(pts: np.ndarray, o: np.ndarray, res: float, max_range: float | None, bounds) -> int:
    """Points of a scan whose ray OctoMap skips for leaving its key range (the origin's key, or
    that of the ray's end — the point, or where ``max_range`` cuts the ray — outside [0, 65536)
    in some axis: ``floor(c / res) + 32768``); ``bounds`` = the points' (min, max) per axis."""
    f = 1.0 / res
    lim_lo, lim_hi = -KEY_OFFSET, KEY_OFFSET  # floor(f·c) must lie in [-32768, 32768)
    ko = np.floor(f * o)
    if (ko < lim_lo).any() or (ko >= lim_hi).any():
        return int(pts.shape[0])
    if not pts.shape[0]:
        return 0
    lo, hi = np.floor(f * bounds[0].astype(np.float64)), np.floor(f * bounds[1].astype(np.float64))
    if (lo >= lim_lo).all() and (hi < lim_hi).all():
        return 0  # the common case: the scan's bounding box is inside (and so is every ray's end)
    return count_end_outside_keys(o, pts, res, max_range)


def prepare_points(
    points: np.ndarray, origin, z_range, stats: MapperStats, res: float, max_range: float | None = None
) -> tuple[np.ndarray, np.ndarray, tuple | None]:
    """Validate one scan, drop non-finite points and (octomap_server style) endpoints outside
    z_range, and count the points whose ray leaves OctoMap's key range at ``res`` (kept: the
    engine skips them as OctoMap does). Returns (points, origin, (min, max) of the points or
    None when there are none) — the bounds serve the block store's window too."""
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MappingError(f"points must have shape (N, 3); got {pts.shape!r}")
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise MappingError(f"sensor origin must be 3 finite coordinates; got {np.asarray(origin).tolist()!r}")
    stats.scans += 1
    stats.points_in += int(pts.shape[0])
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        stats.points_nonfinite += int((~finite).sum())
        pts = pts[finite]
    if z_range is not None:
        z = pts[:, 2]
        keep = (z >= z_range[0]) & (z <= z_range[1])
        if not keep.all():
            stats.points_outside_z += int((~keep).sum())
            pts = pts[keep]
    stats.points_inserted += int(pts.shape[0])
    bounds = (pts.min(axis=0), pts.max(axis=0)) if pts.shape[0] else None
    stats.points_outside_keys += _outside_keys(pts, o, float(res), max_range, bounds)
    return np.ascontiguousarray(pts), o, bounds


@dataclass
class MapperStats:
    scans: int = 0
    points_in: int = 0  # points offered
    points_inserted: int = 0  # points whose ray was traced (finite, inside z_range)
    points_nonfinite: int = 0
    points_outside_z: int = 0
    points_outside_keys: int = 0  # of points_inserted: ray skipped, beyond OctoMap's key range (±32768·res)
    rays_truncated: int = 0  # rays cut at max_range (free space only)
    seconds: float = 0.0  # time spent inserting

    def as_dict(self) -> dict:
        return dict(self.__dict__)


# ---------------------------------------------------------------------------------------
class OccupancyMapper:
    """OctoMap-exact occupancy mapper (see the module docstring)."""

    def __init__(
        self,
        res: float = RES,
        max_range: float | None = MAX_RANGE,
        prob_hit: float = PROB_HIT,
        prob_miss: float = PROB_MISS,
        clamp_min: float = CLAMP_MIN,
        clamp_max: float = CLAMP_MAX,
        z_range: tuple[float, float] | None = None,
        threads: int | None = None,
        frame_id: str = "map",
    ) -> None:
        self.res = check_res(res)
        self.max_range = check_max_range(max_range)
        check_sensor_model(prob_hit, prob_miss, clamp_min, clamp_max)
        self.z_range = check_z_range(z_range)
        self.prob_hit = float(prob_hit)
        self.prob_miss = float(prob_miss)
        self.clamp_min = float(clamp_min)
        self.clamp_max = float(clamp_max)
        self.frame_id = frame_id
        self.hit_log = octomap_logodds(self.prob_hit)
        self.miss_log = octomap_logodds(self.prob_miss)
        self.clamp_min_log = octomap_logodds(self.clamp_min)
        self.clamp_max_log = octomap_logodds(self.clamp_max)
        self.threads = check_threads(threads)
        self.stats = MapperStats()
        self.store = BlockStore(threads=self.threads)

    @property
    def parameters(self) -> dict:
        return {
            "engine": "native",
            "res": self.res,
            "max_range": self.max_range,
            "prob_hit": self.prob_hit,
            "prob_miss": self.prob_miss,
            "clamp_min": self.clamp_min,
            "clamp_max": self.clamp_max,
            "z_range": list(self.z_range) if self.z_range else None,
            "threads": self.threads,
        }

    def insert_scan(self, scan: Scan) -> int:
        """Insert one `Scan` (points in the fixed frame, origin = sensor position)."""
        return self.insert_points(scan.points, scan.origin)

    def insert_points(self, points: np.ndarray, origin) -> int:
        """Insert one scan: (N, 3) fixed-frame points and the sensor origin (as insertPointCloud).

        Returns the number of points whose ray was traced.
        """
        import numba

        t0 = time.perf_counter()
        pts, o, bounds = prepare_points(points, origin, self.z_range, self.stats, self.res, self.max_range)
        if pts.shape[0]:
            numba.set_num_threads(self.threads)
            o32 = o.astype(np.float32)
            if self.max_range is not None:
                self.stats.rays_truncated += count_truncated(o32, pts, self.max_range)
            self.store.insert_scan(
                o32,
                pts,
                self.res,
                self.max_range,
                self.hit_log,
                self.miss_log,
                self.clamp_min_log,
                self.clamp_max_log,
                bounds=bounds,
            )
        self.stats.seconds += time.perf_counter() - t0
        return int(pts.shape[0])

    def flush(self) -> None:
        """Apply the scans still queued (read-outs do it anyway; this also times it)."""
        t0 = time.perf_counter()
        self.store.flush()
        self.stats.seconds += time.perf_counter() - t0

    # ---------------------------------------------------------------- read-out
    def memory_bytes(self) -> int:
        """Bytes held by the map structure (block pools, stamps, hash tables)."""
        return self.store.nbytes()

    def counts(self) -> dict:
        """Voxels known / occupied (log-odds > 0, i.e. p > 0.5) / free."""
        return self.store.counts()

    def key_bbox(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Tight key box [lo, hi) of the known voxels, or None for an empty map."""
        return self.store.key_bbox()

    def to_grid(self, key_min=None, key_max=None, metadata: dict | None = None) -> VoxelGrid:
        """Dense `VoxelGrid` (kind logodds, NaN unknown) over the known voxels' box (or a crop)."""
        box = self.key_bbox()
        lo, hi = (np.full(3, KEY_OFFSET, np.int64),) * 2 if box is None else box
        if key_min is not None:
            lo = np.maximum(lo, np.asarray(key_min, np.int64))
        if key_max is not None:
            hi = np.minimum(hi, np.asarray(key_max, np.int64))
        out = np.full(tuple(int(s) for s in np.maximum(hi - lo, 0)), np.nan, np.float32)
        if out.size:
            self.store.fill_dense(lo, out)
        meta = {"engine": "native", "parameters": self.parameters, "stats": self.stats.as_dict()}
        meta.update(metadata or {})
        return VoxelGrid(out, self.res, lo, kind="logodds", frame_id=self.frame_id, metadata=meta)

    def to_octree_nodes(self) -> tuple[np.ndarray, np.ndarray]:
        """Known voxels as depth-16 OctoMap leaves: keys (M, 3) int64 and log-odds (M,) float32."""
        return self.store.leaves()
