"""Viewpoint statistics per tile (``stats --tile``): the grid G cut into square columns, exact.

A cell of G is updated by the scans whose rays cross it, once per scan, in scan order
(`mapqual.core.stats.viewpoint_stats`); no cell's update reads another's. So the columns of
``tile_cells`` cells a side (tile ``(tx, ty)``: cells ``ix`` in ``[tx·m, (tx+1)·m)``, y
likewise, ``m = tile / cuboid``, the tiles of a tiled map at the same edge) can be computed
on their own, from the scans that reach them, and put together give G bit for bit.

`index_stats_scans` is the first pass: every scan's x–y footprint in cells (the cell box of
its origin and its rays cut at ``max_range``: the traversal steps monotonically from the
origin's cell to the end's, `mapqual.core.mapping.tiles.scan_footprint` at ``res = cuboid``,
widened by 2 cells) against the tiles, the z cells any ray reaches, and the counts a single
`ViewpointStats` run keeps (rays, points dropped). `tile_stats` is one tile's task: an
ordinary `ViewpointStats` whose ``extent`` is the tile's column (rays still walked whole,
cells outside not recorded). `merge_tile_stats` assembles the tiles' cells into G.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from mapqual.core.base.errors import ConfigError, StatsError
from mapqual.core.base.scan import Scan
from mapqual.core.mapping.tiles import TileGrid, scan_footprint
from mapqual.core.stats.grid import RECORD, StatsGrid, cell_index
from mapqual.core.stats.viewpoint_stats import ViewpointStats

Z_MARGIN = 2  # cells added below and above the z cells the first pass saw (float rounding)


def tile_cells(tile: float, cuboid: float) -> int:
    """Cells per tile edge, ``tile / cuboid``; a ConfigError unless it is a whole number."""
    try:
        t = float(tile)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{{parameter}} must be a length in metres; got {tile!r}", parameter="tile"
        ) from None
    ratio = t / float(cuboid)
    m = int(round(ratio))
    if not np.isfinite(t) or t <= 0 or m < 1 or abs(ratio - m) > 1e-6 * max(1.0, ratio):
        raise ConfigError(
            f"{{parameter}} must be a positive whole multiple of --cuboid {float(cuboid):g} m; got {tile!r}",
            parameter="tile",
        )
    return m


@dataclass
class StatsScanIndex:
    """The first pass: the scans meeting each tile, the z cells reached, a single run's counts."""

    m: int
    tiles: dict[tuple[int, int], list[int]] = field(default_factory=dict)
    stamps: list[int] = field(default_factory=list)
    z_lo: int = 0  # z cells [z_lo, z_hi) reached by a ray (with Z_MARGIN)
    z_hi: int = 0
    rays: int = 0
    points_dropped: int = 0  # non-finite
    points_outside_z: int = 0

    @property
    def scans(self) -> int:
        return len(self.stamps)


def index_stats_scans(
    scans: Iterable[Scan],
    cuboid: float,
    m: int,
    max_range: float,
    z_offset: float = 0.0,
    z_range: tuple[float, float] | None = None,
) -> StatsScanIndex:
    """Every scan's footprint in cells against the tiles of ``m`` cells (module docstring);
    the points are filtered as `ViewpointStats.update_points` filters them."""
    grid = TileGrid(float(cuboid), int(m))  # keys here are cells (+ KEY_OFFSET)
    idx = StatsScanIndex(int(m))
    zlo, zhi = np.inf, -np.inf
    for i, scan in enumerate(scans):
        o = np.asarray(scan.origin, np.float64).reshape(3).copy()
        pts = np.ascontiguousarray(np.asarray(scan.points).reshape(-1, 3), dtype=np.float32)
        if z_range is not None:
            keep = (pts[:, 2] >= z_range[0]) & (pts[:, 2] <= z_range[1])
            idx.points_outside_z += int((~keep).sum())
            pts = pts[keep]
        finite = np.isfinite(pts).all(axis=1)
        idx.points_dropped += int(pts.shape[0] - finite.sum())
        pts = pts[finite]
        idx.rays += int(pts.shape[0])
        o[2] -= z_offset  # the cells' z is measured from z_offset, as the kernel's
        p = pts.astype(np.float64)
        p[:, 2] -= z_offset
        if len(p):
            d = p - o
            r = np.sqrt(np.einsum("ij,ij->i", d, d))
            with np.errstate(invalid="ignore", divide="ignore"):
                scale = np.where(r > max_range, max_range / np.where(r > 0, r, 1.0), 1.0)
            z = o[2] + d[:, 2] * scale
            zlo, zhi = min(zlo, float(z.min()), o[2]), max(zhi, float(z.max()), o[2])
        else:
            zlo, zhi = min(zlo, o[2]), max(zhi, o[2])
        lo, hi = scan_footprint(o, p, max_range, float(cuboid))
        for t in grid.tiles_of_keys(lo, hi):
            idx.tiles.setdefault(t, []).append(i)
        idx.stamps.append(int(scan.stamp_ns))
    if idx.stamps:
        inv = 1.0 / float(cuboid)
        idx.z_lo = int(np.floor(zlo * inv)) - Z_MARGIN
        idx.z_hi = int(np.floor(zhi * inv)) + 1 + Z_MARGIN
    return idx


def tile_box(tile: tuple[int, int], m: int, z_lo: int, z_hi: int, extent_cells=None):
    """Cells [lo, hi) of tile ``tile`` (all reached z; inside ``extent_cells`` = (lo, hi) if given)."""
    lo = np.array([tile[0] * m, tile[1] * m, z_lo], np.int64)
    hi = np.array([(tile[0] + 1) * m, (tile[1] + 1) * m, z_hi], np.int64)
    if extent_cells is not None:
        lo, hi = np.maximum(lo, extent_cells[0]), np.minimum(hi, extent_cells[1])
    return lo, hi


def extent_cells(extent, cuboid: float, z_offset: float = 0.0):
    """The cells [lo, hi) of ``--extent`` as `ViewpointStats` takes them."""
    e = np.asarray(extent, dtype=np.float64).reshape(-1)
    if e.shape != (6,) or not np.all(np.isfinite(e)) or np.any(e[3:] <= e[:3]):
        raise ConfigError(f"--extent must be xmin ymin zmin xmax ymax zmax with max > min; got {extent!r}")
    lo = cell_index(e[:3], cuboid, z_offset)
    return lo, cell_index(np.nextafter(e[3:], -np.inf), cuboid, z_offset) + 1


def tile_stats(
    scans: Iterable[Scan],
    lo,
    hi,
    *,
    cuboid: float,
    sectors: int,
    max_range: float,
    z_offset: float = 0.0,
    z_range: tuple[float, float] | None = None,
) -> StatsGrid:
    """The statistics of the cells [lo, hi) from ``scans`` (those meeting them, in scan order)."""
    c = float(cuboid)
    lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
    e_lo, e_hi = (lo + 0.5) * c, (hi - 0.5) * c  # cell centres: the extent's cells are exactly [lo, hi)
    e_lo[2] += z_offset
    e_hi[2] += z_offset
    vs = ViewpointStats(
        cuboid=c,
        sectors=sectors,
        max_range=max_range,
        extent=(*e_lo.tolist(), *e_hi.tolist()),
        z_offset=z_offset,
        z_range=z_range,
    )
    if not np.array_equal(vs.grid.origin_cell, lo) or tuple(vs.grid.shape) != tuple(hi - lo):
        raise StatsError(f"tile cells {lo}..{hi} became {vs.grid.origin_cell} + {vs.grid.shape} (rounding?)")
    for scan in scans:
        vs.update(scan)
    return vs.grid


def seen_cells(grid: StatsGrid) -> dict[str, np.ndarray]:
    """The observed or hit cells of ``grid`` as columns: global ``ix, iy, iz``, the raw record
    ``acc0..`` (bit patterns, uint64) and ``n_hits``."""
    seen = (grid.n_obs > 0) | (grid.n_hits > 0)
    ijk = np.argwhere(seen)
    out = {a: ijk[:, d] + grid.origin_cell[d] for d, a in enumerate(("ix", "iy", "iz"))}
    bits = grid.acc.view(np.uint64)[seen]
    out |= {f"acc{r}": bits[:, r] for r in range(RECORD)}
    out["n_hits"] = grid.n_hits[seen]
    return out


def merge_tile_stats(parts: Iterable[dict], cuboid: float, **kw) -> StatsGrid:
    """G from the tiles' `seen_cells` (disjoint): the smallest block holding them, as
    `StatsGrid.cropped` gives it; ``kw``: `StatsGrid.empty`'s (sectors, max_range, ...)."""
    parts = [p for p in parts if len(p["ix"])]
    if not parts:
        return StatsGrid.empty(cuboid, (0, 0, 0), (0, 0, 0), **kw)
    ijk = np.concatenate([np.stack([p["ix"], p["iy"], p["iz"]], axis=1) for p in parts]).astype(np.int64)
    lo, hi = ijk.min(axis=0), ijk.max(axis=0) + 1
    g = StatsGrid.empty(cuboid, lo, hi - lo, **kw)
    r = ijk - lo
    bits = np.concatenate([np.stack([p[f"acc{k}"] for k in range(RECORD)], axis=1) for p in parts])
    g.acc.view(np.uint64)[r[:, 0], r[:, 1], r[:, 2]] = bits.astype(np.uint64)
    g.n_hits[r[:, 0], r[:, 1], r[:, 2]] = np.concatenate([p["n_hits"] for p in parts])
    return g
