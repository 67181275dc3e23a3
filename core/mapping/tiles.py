"""Exact tiled mapping: the world cut into square columns, each mapped on its own (thesis §3.1.1).

OctoMap's update of a voxel depends only on the scans whose rays touch it, in scan order
(per scan: hit if a ray within range ends in it, else miss if a ray crosses it; clamping).
So a partition of the voxels is exact: a tile's voxels get the same log-odds, bit for bit,
from the scans that touch the tile as from the whole run.

Tiles are square columns of ``n`` voxels a side in x and y (all of z): tile ``(tx, ty)``
holds the keys ``kx`` in ``[32768 + tx·n, 32768 + (tx + 1)·n)`` (and the same in y), i.e.
the metric column ``[tx·T, (tx + 1)·T)`` with ``T = n·res``. ``n`` must be a whole multiple
of 8 (the mapper's block edge, `mapqual.core.mapping.block_store.EDGE`), so tile borders
fall on voxel and block borders; tiles of a cuboid edge that divides ``T`` never cut a cuboid.

What a tile's task does (`map_tile`): the normal mapper (`OccupancyMapper`, its kernels,
with the block store restricted to the tile's columns: `BlockStore.restrict_columns`, keys
outside skipped) on the tile's scans in scan order, each scan reduced to the rays that may
touch the tile. The reduction is conservative, hence exact:
OctoMap's DDA steps monotonically from the origin key towards the end key, so every key of
a ray lies in the key box of its origin and end keys (widened here by `MARGIN` keys for
float rounding: the end of a ray cut at ``max_range`` is recomputed in float64); a ray whose
box misses the tile cannot update it. The scans a tile needs are found the same way, from
each scan's footprint (the key box of its origin and its range-cut ray ends: `scan_footprint`),
by a first pass over the source (`index_scans`).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET
from mapqual.core.base.scan import Scan
from mapqual.core.mapping.mapper import MapperStats, prepare_points

BLOCK_EDGE = 8  # the block store's block edge (voxels); a tile is a whole number of blocks
MARGIN = 2  # keys added around every ray's key box (float rounding of the DDA's last step)


@dataclass(frozen=True)
class TileGrid:
    """Square columns of ``n`` voxels (``tile = n·res`` metres) aligned on multiples of ``tile``."""

    res: float
    n: int

    @classmethod
    def of(cls, tile: float, res: float) -> TileGrid:
        """The grid of ``tile`` metres at ``res``; a ConfigError unless tile/res is a whole multiple of 8."""
        try:
            t = float(tile)
        except (TypeError, ValueError):
            raise ConfigError(
                f"{{parameter}} must be a length in metres; got {tile!r}", parameter="tile"
            ) from None
        if not np.isfinite(t) or t <= 0:
            raise ConfigError(
                f"{{parameter}} must be a positive length in metres; got {tile!r}", parameter="tile"
            )
        ratio = t / float(res)
        n = int(round(ratio))
        if abs(ratio - n) > 1e-6 * max(1.0, ratio) or n % BLOCK_EDGE or n == 0:
            raise ConfigError(
                f"{{parameter}} must be a whole multiple of {BLOCK_EDGE} voxels of res {float(res):g} m "
                f"(a multiple of {BLOCK_EDGE * float(res):g} m); got {t:g} m = {ratio:.6g} voxels",
                parameter="tile",
            )
        return cls(float(res), n)

    @property
    def size(self) -> float:
        """The tile edge in metres (n·res rounded to 12 digits: 48 × 0.1 is 4.8, not 4.800000000000001)."""
        return float(f"{self.n * self.res:.12g}")

    def key_range(self, tx: int, ty: int) -> tuple[np.ndarray, np.ndarray]:
        """Keys [lo, hi) of tile (tx, ty) in x and y."""
        lo = np.array([tx, ty], np.int64) * self.n + KEY_OFFSET
        return lo, lo + self.n

    def tiles_of_keys(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[int, int]]:
        """Tiles meeting the inclusive x–y key box [lo, hi]."""
        t0 = np.floor_divide(np.asarray(lo, np.int64) - KEY_OFFSET, self.n)
        t1 = np.floor_divide(np.asarray(hi, np.int64) - KEY_OFFSET, self.n)
        return [(int(a), int(b)) for a in range(t0[0], t1[0] + 1) for b in range(t0[1], t1[1] + 1)]

    def tile_of_keys(self, keys: np.ndarray) -> np.ndarray:
        """(M, 2) tile of each (M, ≥2) key."""
        return np.floor_divide(np.asarray(keys, np.int64)[:, :2] - KEY_OFFSET, self.n)


def _ray_key_boxes(origin, points, max_range: float | None, res: float):
    """Origin key (2,) and end keys (N, 2) in x–y as float64 (NaN for non-finite points)."""
    o = np.asarray(origin, np.float64).reshape(3)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if max_range is not None and len(p):
        d = p - o
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        with np.errstate(invalid="ignore", divide="ignore"):
            far = r > max_range
            scale = np.where(far, max_range / np.where(far, r, 1.0), 1.0)
        p = o + d * scale[:, None]
    rf = 1.0 / res
    return np.floor(o[:2] * rf) + KEY_OFFSET, np.floor(p[:, :2] * rf) + KEY_OFFSET


def scan_footprint(origin, points, max_range: float | None, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Inclusive x–y key box [lo, hi] that holds every key any ray of the scan can update."""
    ko, ke = _ray_key_boxes(origin, points, max_range, res)
    finite = np.isfinite(ke).all(axis=1)
    ke = ke[finite]
    lo = np.minimum(ko, ke.min(axis=0)) if len(ke) else ko
    hi = np.maximum(ko, ke.max(axis=0)) if len(ke) else ko
    big = float(2 * KEY_OFFSET)  # rays beyond the key range are skipped by the mapper anyway
    lo, hi = np.clip(lo - MARGIN, -big, big), np.clip(hi + MARGIN, -big, big)
    return lo.astype(np.int64), hi.astype(np.int64)


def rays_meeting(origin, points, max_range: float | None, res: float, key_lo, key_hi) -> np.ndarray:
    """(N,) bool: the points whose ray may update a key of the x–y key box [key_lo, key_hi)."""
    ko, ke = _ray_key_boxes(origin, points, max_range, res)
    lo = np.minimum(ko, ke) - MARGIN
    hi = np.maximum(ko, ke) + MARGIN
    with np.errstate(invalid="ignore"):
        return np.all((hi >= np.asarray(key_lo)) & (lo < np.asarray(key_hi)), axis=1)


@dataclass
class ScanIndex:
    """The first pass: which scans meet which tile (scan indices in source order)."""

    grid: TileGrid
    tiles: dict[tuple[int, int], list[int]] = field(default_factory=dict)
    stamps: list[int] = field(default_factory=list)  # stamp_ns of every scan, by index
    points: list[int] = field(default_factory=list)  # points of every scan
    seconds: float = 0.0
    stats: MapperStats = field(default_factory=MapperStats)  # the whole run's, as one mapper counts

    @property
    def scans(self) -> int:
        return len(self.stamps)


def index_scans(
    scans: Iterable[Scan], grid: TileGrid, max_range: float | None, z_range: tuple[float, float] | None = None
) -> ScanIndex:
    """Every scan's footprint against the tiles (`scan_footprint`); the scans are streamed.

    The points are first prepared as the mapper prepares them (`prepare_points`: non-finite
    points and endpoints outside ``z_range`` dropped, with their rays), so ``stats`` counts the
    run as one `OccupancyMapper` would (scans, points, drops, rays cut at ``max_range``)."""
    from mapqual.core.base.raytrace import count_truncated

    t0 = time.perf_counter()
    idx = ScanIndex(grid)
    for i, scan in enumerate(scans):
        pts, o, _ = prepare_points(scan.points, scan.origin, z_range, idx.stats, grid.res, max_range)
        if max_range is not None and pts.shape[0]:
            idx.stats.rays_truncated += count_truncated(o.astype(np.float32), pts, max_range)
        lo, hi = scan_footprint(o, pts, max_range, grid.res)
        for t in grid.tiles_of_keys(lo, hi):
            idx.tiles.setdefault(t, []).append(i)
        idx.stamps.append(int(scan.stamp_ns))
        idx.points.append(int(scan.points.shape[0]))
    idx.seconds = time.perf_counter() - t0
    return idx


@dataclass
class TileMap:
    """A mapped tile: its known voxels (keys (M, 3) int64 in OctoMap's order, log-odds (M,) float32)."""

    tile: tuple[int, int]
    keys: np.ndarray
    values: np.ndarray
    scans: int = 0  # scans that had a ray meeting the tile
    rays: int = 0  # rays traced for the tile
    seconds: float = 0.0
    blocks: int = 0  # blocks the tile's mapper held (the tile's voxels and the rays' overhang)
    memory_bytes: int = 0


def map_tile(scans: Iterable[Scan], grid: TileGrid, tile: tuple[int, int], mapper) -> TileMap:
    """Map tile ``tile`` from ``scans`` (those meeting it, in scan order) with ``mapper``, a fresh
    `OccupancyMapper`; returns the tile's voxels only (module docstring: exact)."""
    t0 = time.perf_counter()
    lo, hi = grid.key_range(*tile)
    mapper.store.restrict_columns(lo, hi)  # keys outside the tile are walked, not stored
    used = rays = 0
    for scan in scans:
        keep = rays_meeting(scan.origin, scan.points, mapper.max_range, grid.res, lo, hi)
        n = int(np.count_nonzero(keep))
        if n:
            mapper.insert_points(scan.points[keep], scan.origin)
            used += 1
            rays += n
    mapper.flush()
    keys, values = mapper.store.leaves_in_columns(lo, hi)  # tile borders are block borders
    return TileMap(
        tile,
        keys,
        values,
        used,
        rays,
        time.perf_counter() - t0,
        int(mapper.store.num_blocks),
        int(mapper.memory_bytes()),
    )


def select_scans(scans: Iterable[Scan], wanted, stamps=None, where: str = "the source") -> Iterator[Scan]:
    """The scans of ``scans`` at the (sorted) indices ``wanted``, stopping after the last one;
    ``stamps`` (their stamps from the first pass) checks the source yields the same scans again."""
    from mapqual.core.base.errors import MappingError

    wanted = [int(i) for i in wanted]
    if not wanted:
        return
    j = seen = 0
    for i, scan in enumerate(scans):
        seen = i + 1
        if i == wanted[j]:
            if stamps is not None and int(scan.stamp_ns) != int(stamps[j]):
                raise MappingError(
                    f"{where}: scan {i} has stamp {scan.stamp_ns} now and {stamps[j]} in the first pass; "
                    "the source must yield the same scans every time it is read"
                )
            yield scan
            j += 1
            if j == len(wanted):
                return
    raise MappingError(
        f"{where}: yielded {seen} scans now, fewer than in the first pass (scan {wanted[j]} is missing)"
    )
