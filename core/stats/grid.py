"""`StatsGrid`: the grid G of viewpoint statistics (thesis §5.2.1) and its kernels.

G has cells of edge ``cuboid`` (RES) aligned with the cuboid grid, so a cell of G *is* a
cuboid of ``eval-metrics``. Each observation of a cell's centre ``C`` from a sensor
origin ``O`` updates:

* ``n_obs += 1``; ``r_min``, ``r_max`` and ``r_mean`` of ``‖C − O‖``;
* ``n_omega``: bit ``floor((θ + π)·m / 2π) mod m`` of an m-sector mask is set, with
  ``θ = atan2(y_O − y_C, x_O − x_C)``; ``n_omega`` = number of set bits (m ≤ 64);
* ``sigma_theta = 1 − ‖Σ u‖ / n_obs`` with ``u = (O − C)/‖O − C‖`` (0 for one observation;
  ``u`` counts as the zero vector in the degenerate case O = C);
* ``n_hits`` (scans with an endpoint in the cell) is kept beside them.

`mapqual.core.stats.viewpoint_stats.ViewpointStats` feeds scans into a grid (ray traversal,
once-per-scan stamping). The pure functions `add_observation` and `predicted_statistics`
let the NBV planner apply or predict one more observation from a candidate viewpoint
(on a `StatsGrid.copy()`), and `swept_sector_mask` gives the sectors a move sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from mapqual.core.base.errors import StatsError
from mapqual.core.quality.cuboids import cuboid_flat_id

STAT_NAMES = ("n_obs", "r_min", "n_omega", "sigma_theta", "n_hits", "r_mean", "r_max")


# ---------------------------------------------------------------------------------------
# numba kernels (flat arrays, C order over (nx, ny, nz))
# ---------------------------------------------------------------------------------------
# Per-cell record: one cache line of 8 float64 — n_obs, r_min, r_sum, r_max, Σu (3), and the
# sector bitmask stored bit-for-bit in slot 7 (read through a uint64 view of the same memory).
N_OBS, R_MIN, R_SUM, R_MAX, UX, UY, UZ, MASK = range(8)
RECORD = 8


@njit(cache=True, inline="always")
def _observe(f, cx, cy, cz, ox, oy, oz, acc, bits, m):
    """One observation of cell record ``f`` (centre c) from origin o."""
    dx = ox - cx
    dy = oy - cy
    dz = oz - cz
    r = np.sqrt(dx * dx + dy * dy + dz * dz)
    acc[f, 0] += 1.0
    if r < acc[f, 1]:
        acc[f, 1] = r
    acc[f, 2] += r
    if r > acc[f, 3]:
        acc[f, 3] = r
    if r > 0.0:
        acc[f, 4] += dx / r
        acc[f, 5] += dy / r
        acc[f, 6] += dz / r
    theta = np.arctan2(dy, dx)
    s = np.int64(np.floor((theta + np.pi) * m / (2.0 * np.pi))) % m
    bits[f, 7] |= np.uint64(1) << np.uint64(s)


@njit(cache=True)
def _apply_cells(cells, lo, shape, cuboid, z_offset, origin, stamp, scan_id, acc, bits, m):
    """Update each cell of ``cells`` (K, 3 global indices) at most once for scan ``scan_id``."""
    ny, nz = shape[1], shape[2]
    updated = 0
    for k in range(cells.shape[0]):
        i = cells[k, 0] - lo[0]
        j = cells[k, 1] - lo[1]
        iz = cells[k, 2] - lo[2]
        if i < 0 or j < 0 or iz < 0 or i >= shape[0] or j >= ny or iz >= nz:
            continue
        f = (i * ny + j) * nz + iz
        if stamp[f] == scan_id:
            continue
        stamp[f] = scan_id
        cx = (cells[k, 0] + 0.5) * cuboid
        cy = (cells[k, 1] + 0.5) * cuboid
        cz = (cells[k, 2] + 0.5) * cuboid + z_offset
        _observe(f, cx, cy, cz, origin[0], origin[1], origin[2], acc, bits, m)
        updated += 1
    return updated


@njit(cache=True)
def _popcount64(mask):
    out = np.empty(mask.shape[0], dtype=np.int32)
    for f in range(mask.shape[0]):
        v = mask[f]
        c = 0
        while v:
            v &= v - np.uint64(1)
            c += 1
        out[f] = c
    return out


# ---------------------------------------------------------------------------------------
# the grid
# ---------------------------------------------------------------------------------------
@dataclass
class StatsGrid:
    """Accumulated viewpoint statistics on a dense block of cells.

    Cell ``(i, j, k)`` of the arrays is the global cell ``origin_cell + (i, j, k)``; global
    cell ``(ix, iy, iz)`` spans ``[ix·cuboid, (ix+1)·cuboid) × … × [z_offset + iz·cuboid, …)``.
    ``acc`` (nx, ny, nz, 8) float64 holds one record per cell (see ``N_OBS`` … ``MASK``):
    raw accumulators, so grids can be saved, reloaded and updated further. ``r_min``,
    ``r_sum``, ``r_max``, ``sum_u`` and ``sector_mask`` are views into it; the statistics
    (``n_obs``, ``n_omega``, ``sigma_theta``, ``r_mean``) are derived.
    """

    cuboid: float
    origin_cell: np.ndarray
    acc: np.ndarray  # float64 (nx, ny, nz, 8)
    n_hits: np.ndarray  # int32 (nx, ny, nz)
    sectors: int = 32
    max_range: float = 20.0
    z_offset: float = 0.0
    frame_id: str = "map"
    scans: int = 0
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.origin_cell = np.asarray(self.origin_cell, dtype=np.int64).reshape(3)
        self.acc = np.ascontiguousarray(self.acc, dtype=np.float64)
        self.n_hits = np.ascontiguousarray(self.n_hits, dtype=np.int32)
        if self.acc.ndim != 4 or self.acc.shape[3] != RECORD or self.acc.shape[:3] != self.n_hits.shape:
            raise StatsError(
                f"stats arrays must be (nx, ny, nz, {RECORD}) and (nx, ny, nz); got {self.acc.shape} and "
                f"{self.n_hits.shape}"
            )

    @classmethod
    def empty(cls, cuboid: float, origin_cell, shape, **kw) -> StatsGrid:
        shape = tuple(int(s) for s in shape)
        acc = np.zeros(shape + (RECORD,), np.float64)
        acc[..., R_MIN] = np.inf
        return cls(
            cuboid=float(cuboid), origin_cell=origin_cell, acc=acc, n_hits=np.zeros(shape, np.int32), **kw
        )

    @classmethod
    def from_arrays(
        cls, cuboid, origin_cell, n_obs, r_min, r_sum, r_max, sum_u, sector_mask, n_hits, **kw
    ) -> StatsGrid:
        """Build a grid from the separate accumulator arrays (as stored in files)."""
        g = cls.empty(cuboid, origin_cell, np.shape(n_obs), **kw)
        g.acc[..., N_OBS] = n_obs
        g.acc[..., R_MIN] = r_min
        g.acc[..., R_SUM] = r_sum
        g.acc[..., R_MAX] = r_max
        g.acc[..., UX : UZ + 1] = sum_u
        g.sector_mask[...] = np.asarray(sector_mask, dtype=np.uint64)
        g.n_hits[...] = n_hits
        return g

    # raw accumulators (views) -----------------------------------------------------------
    @property
    def bits(self) -> np.ndarray:
        return self.acc.view(np.uint64)

    @property
    def n_obs(self) -> np.ndarray:
        return self.acc[..., N_OBS].astype(np.int32)

    @property
    def r_min(self) -> np.ndarray:
        return self.acc[..., R_MIN]

    @property
    def r_sum(self) -> np.ndarray:
        return self.acc[..., R_SUM]

    @property
    def r_max(self) -> np.ndarray:
        return self.acc[..., R_MAX]

    @property
    def sum_u(self) -> np.ndarray:
        return self.acc[..., UX : UZ + 1]

    @property
    def sector_mask(self) -> np.ndarray:
        return self.bits[..., MASK]

    # geometry -----------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.n_hits.shape)  # type: ignore[return-value]

    def cell_of(self, coords: np.ndarray) -> np.ndarray:
        """Global cell indices (int64, last axis ijk) of coordinates in metres."""
        return cell_index(coords, self.cuboid, self.z_offset)

    def min_corner(self, cells: np.ndarray) -> np.ndarray:
        c = np.asarray(cells, dtype=np.float64) * self.cuboid
        c[..., 2] += self.z_offset
        return c

    def centre(self, cells: np.ndarray) -> np.ndarray:
        return self.min_corner(np.asarray(cells, dtype=np.float64) + 0.5)

    def local(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(flat array index, inside mask) of global cells (K, 3)."""
        loc = np.asarray(cells, dtype=np.int64).reshape(-1, 3) - self.origin_cell
        inside = np.all((loc >= 0) & (loc < np.array(self.shape)), axis=1)
        flat = np.zeros(loc.shape[0], dtype=np.int64)
        flat[inside] = np.ravel_multi_index(tuple(loc[inside].T), self.shape)
        return flat, inside

    # derived statistics ---------------------------------------------------------------
    @property
    def n_omega(self) -> np.ndarray:
        return _popcount64(np.ascontiguousarray(self.sector_mask).reshape(-1)).reshape(self.shape)

    @property
    def sigma_theta(self) -> np.ndarray:
        k = self.n_obs.astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = 1.0 - np.linalg.norm(self.sum_u, axis=-1) / k
        s[self.n_obs <= 1] = 0.0
        return np.clip(s, 0.0, 1.0)

    @property
    def r_mean(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n_obs > 0, self.r_sum / np.maximum(self.n_obs, 1), np.nan)

    def statistic(self, name: str) -> np.ndarray:
        """One statistic as a float64 array; NaN where the cell was never observed."""
        if name not in STAT_NAMES:
            raise StatsError(f"unknown statistic {name!r}; expected one of {STAT_NAMES}")
        v = np.asarray(getattr(self, name), dtype=np.float64).copy()
        if name in ("r_min", "r_max", "r_mean"):
            v[self.n_obs == 0] = np.nan
        return v

    def copy(self) -> StatsGrid:
        return StatsGrid(
            cuboid=self.cuboid,
            origin_cell=self.origin_cell.copy(),
            acc=self.acc.copy(),
            n_hits=self.n_hits.copy(),
            sectors=self.sectors,
            max_range=self.max_range,
            z_offset=self.z_offset,
            frame_id=self.frame_id,
            scans=self.scans,
            metadata=dict(self.metadata),
        )

    def reframe(self, origin_cell, shape) -> StatsGrid:
        """A grid over another block of cells, the overlapping values copied (others empty)."""
        new = StatsGrid.empty(
            self.cuboid,
            origin_cell,
            shape,
            sectors=self.sectors,
            max_range=self.max_range,
            z_offset=self.z_offset,
            frame_id=self.frame_id,
            scans=self.scans,
            metadata=dict(self.metadata),
        )
        lo = np.maximum(new.origin_cell, self.origin_cell)
        hi = np.minimum(new.origin_cell + np.array(new.shape), self.origin_cell + np.array(self.shape))
        if np.all(hi > lo):
            a = tuple(
                slice(int(a0 - self.origin_cell[d]), int(a1 - self.origin_cell[d]))
                for d, (a0, a1) in enumerate(zip(lo, hi))
            )
            b = tuple(
                slice(int(a0 - new.origin_cell[d]), int(a1 - new.origin_cell[d]))
                for d, (a0, a1) in enumerate(zip(lo, hi))
            )
            new.acc[b] = self.acc[a]
            new.n_hits[b] = self.n_hits[a]
        return new

    def cropped(self) -> StatsGrid:
        """The smallest block holding every observed or hit cell (a copy)."""
        seen = (self.n_obs > 0) | (self.n_hits > 0)
        if not seen.any():
            return self.reframe(self.origin_cell, (0, 0, 0))
        idx = np.argwhere(seen)
        lo, hi = idx.min(0), idx.max(0) + 1
        return self.reframe(self.origin_cell + lo, hi - lo)

    def describe(self) -> dict:
        obs = self.n_obs > 0
        return {
            "cuboid": self.cuboid,
            "sectors": self.sectors,
            "max_range": self.max_range,
            "z_offset": self.z_offset,
            "frame_id": self.frame_id,
            "scans": self.scans,
            "shape": list(self.shape),
            "origin_cell": self.origin_cell.tolist(),
            "observed_cells": int(obs.sum()),
            "max_n_obs": int(self.n_obs.max()) if obs.any() else 0,
        }

    def to_table(self, observed_only: bool = True) -> dict[str, np.ndarray]:
        """Per-cell columns: ``cuboid_id`` (`mapqual.core.quality.cuboids.cuboid_flat_id`), ``ix, iy, iz``,
        min corner ``x, y, z``, and every statistic — the layout of eval-metrics' cuboids.csv."""
        sel = (self.n_obs > 0) if observed_only else np.ones(self.shape, bool)
        loc = np.argwhere(sel)
        cells = loc + self.origin_cell
        corner = self.min_corner(cells)
        cols: dict[str, np.ndarray] = {
            "cuboid_id": cuboid_flat_id(cells),
            "ix": cells[:, 0],
            "iy": cells[:, 1],
            "iz": cells[:, 2],
            "x": corner[:, 0],
            "y": corner[:, 1],
            "z": corner[:, 2],
        }
        for name in STAT_NAMES:
            cols[name] = self.statistic(name)[sel]
        return cols


def cell_index(coords: np.ndarray, cuboid: float, z_offset: float = 0.0) -> np.ndarray:
    """Global cell of coordinates: ``floor(c · (1/RES))`` per axis, z measured from ``z_offset``.

    The convention of the shared ray traversal (`mapqual.core.base.raytrace.cell_index`), which
    assigns the cells rays cross; it is the cuboid index of eval-metrics
    (`mapqual.core.quality.cuboids.cuboid_cell_index`, ``floor((c − offset) / RES)``) except within
    one rounding error of a cell boundary when 1/RES is not exact in binary.
    """
    c = np.array(coords, dtype=np.float64)
    c[..., 2] -= z_offset
    return np.floor(c * (1.0 / cuboid)).astype(np.int64)


# ---------------------------------------------------------------------------------------
# pure update / prediction (the NBV planner works on copies with these)
# ---------------------------------------------------------------------------------------
def add_observation(grid: StatsGrid, cells: np.ndarray, origin: np.ndarray) -> int:
    """One observation of each distinct cell in ``cells`` (K, 3 global) from ``origin``, in place.

    Cells outside the grid's block are ignored. Returns the number of cells updated.
    """
    cells = np.unique(np.asarray(cells, dtype=np.int64).reshape(-1, 3), axis=0)
    origin = _check_origin(origin)
    stamp = np.zeros(int(np.prod(grid.shape)), np.int32)
    acc = grid.acc.reshape(-1, RECORD)
    return int(
        _apply_cells(
            cells,
            grid.origin_cell,
            np.array(grid.shape, np.int64),
            grid.cuboid,
            grid.z_offset,
            origin,
            stamp,
            np.int32(1),
            acc,
            acc.view(np.uint64),
            np.int64(grid.sectors),
        )
    )


def predicted_statistics(
    grid: StatsGrid, cells: np.ndarray, origin: np.ndarray, extra_sector_mask: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Statistics of ``cells`` (K, 3) after one more observation from ``origin``; grid untouched.

    Returns ``n_obs, r_min, n_omega, sigma_theta`` (K,) for the cells in the given order,
    and ``inside`` (K,) bool; cells outside the block are predicted from an empty cell.
    ``extra_sector_mask`` (K,) uint64 ORs more sectors in (e.g. those swept by the move).
    """
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    origin = _check_origin(origin)
    flat, inside = grid.local(cells)
    rec = grid.acc.reshape(-1, RECORD)[flat]
    n = np.where(inside, rec[:, N_OBS], 0.0)
    rmin = np.where(inside, rec[:, R_MIN], np.inf)
    su = np.where(inside[:, None], rec[:, UX : UZ + 1], 0.0)
    mask = np.where(inside, rec.view(np.uint64)[:, MASK], np.uint64(0)).astype(np.uint64)
    d = origin[None, :] - grid.centre(cells)
    r = np.linalg.norm(d, axis=1)
    u = np.divide(d, r[:, None], out=np.zeros_like(d), where=r[:, None] > 0)
    sector = sector_index(d[:, 0], d[:, 1], grid.sectors)
    mask = mask | (np.uint64(1) << sector.astype(np.uint64))
    if extra_sector_mask is not None:
        mask = mask | np.asarray(extra_sector_mask, dtype=np.uint64)
    n1 = n + 1.0
    sig = np.where(n1 > 1, 1.0 - np.linalg.norm(su + u, axis=1) / n1, 0.0)
    return {
        "n_obs": n1,
        "r_min": np.minimum(rmin, r),
        "n_omega": _popcount64(mask).astype(np.float64),
        "sigma_theta": np.clip(sig, 0.0, 1.0),
        "inside": inside,
    }


def sector_index(dx: np.ndarray, dy: np.ndarray, sectors: int) -> np.ndarray:
    """Azimuth sector of direction(s) cell→origin ``(dx, dy) = (x_O − x_C, y_O − y_C)``."""
    theta = np.arctan2(dy, dx)
    return (np.floor((theta + np.pi) * sectors / (2 * np.pi)).astype(np.int64)) % sectors


def swept_sector_mask(centres: np.ndarray, start_xy, end_xy, sectors: int) -> np.ndarray:
    """Bitmask (K,) uint64 of the sectors on the shorter arc from start to end, seen from each centre."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    a = sector_index(start_xy[0] - c[:, 0], start_xy[1] - c[:, 1], sectors)
    b = sector_index(end_xy[0] - c[:, 0], end_xy[1] - c[:, 1], sectors)
    fwd = (b - a) % sectors
    step = np.where(fwd <= sectors - fwd, 1, -1)
    length = np.minimum(fwd, sectors - fwd)
    out = np.zeros(c.shape[0], dtype=np.uint64)
    for t in range(int(length.max()) + 1 if length.size else 0):
        s = (a + step * np.minimum(t, length)) % sectors
        out |= np.uint64(1) << s.astype(np.uint64)
    return out


def _check_origin(origin) -> np.ndarray:
    o = np.asarray(origin, dtype=np.float64).reshape(-1)
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        raise StatsError(f"sensor origin must be 3 finite coordinates; got {origin!r}")
    return o
