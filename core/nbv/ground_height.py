"""The ground height per ground cell, estimated from the map (``plan-nbv --ground-z auto``).

One ground plane (``--ground-z``) fits flat sites; on a slope or uneven terrain every cell
above the plane's height band is an obstacle and the lidar of a candidate up the slope sits
in the ground. ``estimate_ground`` instead takes, per ground cell (the ground grid's cells:
the statistics grid's cuboid edge), the **lowest occupied voxel band** of the map:

1. per voxel column (x, y at the map resolution) the top face of its lowest occupied voxel
   (``p > 0.5``), the height a robot stands on;
2. per cell the median of its columns' values (robust to a stray low voxel and, on a slope,
   the height at the cell's middle);
3. a cell more than one cell edge (a 45° step) above the median of its measured
   8-neighbours is a canopy or roof seen from above, not ground: it counts as a hole;
4. holes (no occupied voxel in the cell) take the median of their known 8-neighbours,
   repeated outwards; cells no neighbour reaches take the median of all measured cells.

Heights are in metres in the map frame; cells are global indices ``floor(x / cell)`` as the
ground grid's (`mapqual.core.nbv.grids`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.grids import check_bbox_xy

_N8 = ((1, 0), (0, 1), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


@dataclass
class GroundHeights:
    """Ground height ``z[i, j]`` (m) of global ground cell ``origin + (i, j)`` of edge ``cell``;
    ``measured`` marks the cells estimated from their own voxels (the others were filled)."""

    cell: float
    origin: np.ndarray  # (2,) int64
    z: np.ndarray  # (nx, ny) float64
    measured: np.ndarray  # (nx, ny) bool

    def at(self, cells) -> np.ndarray:
        """Heights of global cells ``(..., 2)``; a cell off the grid takes its nearest edge cell's."""
        ij = np.asarray(cells, dtype=np.int64) - self.origin
        i = np.clip(ij[..., 0], 0, self.z.shape[0] - 1)
        j = np.clip(ij[..., 1], 0, self.z.shape[1] - 1)
        return self.z[i, j]

    def at_xy(self, xy) -> np.ndarray:
        """Heights under points ``(..., 2)`` (m)."""
        return self.at(np.floor(np.asarray(xy, dtype=np.float64) / self.cell + 1e-9).astype(np.int64))

    def pixels(self, lo_cell, shape, n: int) -> np.ndarray:
        """Per map-resolution pixel column of cells ``lo_cell + [0, shape)`` (``n`` pixels per
        cell edge): its cell's height, ``(shape[0] * n, shape[1] * n)``."""
        ii = np.arange(int(shape[0])) + int(lo_cell[0])
        jj = np.arange(int(shape[1])) + int(lo_cell[1])
        z = self.at(np.stack(np.meshgrid(ii, jj, indexing="ij"), axis=-1))
        return np.repeat(np.repeat(z, n, axis=0), n, axis=1)

    def summary(self) -> dict:
        m = self.z[self.measured]
        return {
            "mode": "auto",
            "cell": float(self.cell),
            "cells": int(self.z.size),
            "measured": int(self.measured.sum()),
            "filled": int(self.z.size - self.measured.sum()),
            "min": float(self.z.min()),
            "max": float(self.z.max()),
            "median_measured": float(np.median(m)) if m.size else None,
        }


def _neighbour_median(z: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per cell the median of its 8-neighbours where ``ok`` (NaN and 0 where none), and their count."""
    nx, ny = z.shape
    pad = np.full((nx + 2, ny + 2), np.nan)
    pad[1:-1, 1:-1] = np.where(ok, z, np.nan)
    stack = np.stack([pad[1 + di : 1 + di + nx, 1 + dj : 1 + dj + ny] for di, dj in _N8])
    count = np.isfinite(stack).sum(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN neighbourhoods
        med = np.nanmedian(stack, axis=0)
    return med, count


def estimate_ground(grid: VoxelGrid, bbox_xy, cell: float, max_step: float | None = None) -> GroundHeights:
    """`GroundHeights` over the ground cells covering ``bbox_xy`` (module docstring);
    ``max_step`` (default ``cell``) is the rise above the neighbours that marks a canopy."""
    b = check_bbox_xy(bbox_xy)
    cell = float(cell)
    res = float(grid.res)
    ratio = cell / res
    if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ConfigError(
            f"the ground cell {cell:g} m is not an integer multiple of the map resolution {res:g} m"
        )
    n = int(round(ratio))
    step = cell if max_step is None else float(max_step)
    c_lo = np.floor(b[:2] / cell + 1e-9).astype(np.int64)
    c_hi = np.ceil(b[2:] / cell - 1e-9).astype(np.int64)
    shape = tuple(int(s) for s in c_hi - c_lo)
    occ = grid.occupied(0.5)
    g_lo = grid.origin_key - KEY_OFFSET
    has = occ.any(axis=2)
    top = (g_lo[2] + np.argmax(occ, axis=2) + 1).astype(
        np.float64
    ) * res  # top face of the lowest occupied voxel
    top[~has] = np.nan
    pix = np.full((shape[0] * n, shape[1] * n), np.nan)
    p_lo = c_lo * n
    a0 = np.maximum(p_lo, g_lo[:2])
    a1 = np.minimum(p_lo + np.array(pix.shape), g_lo[:2] + np.array(top.shape))
    if np.all(a1 > a0):
        s, d = a0 - g_lo[:2], a0 - p_lo
        e = a1 - a0
        pix[d[0] : d[0] + e[0], d[1] : d[1] + e[1]] = top[s[0] : s[0] + e[0], s[1] : s[1] + e[1]]
    blocks = pix.reshape(shape[0], n, shape[1], n).transpose(0, 2, 1, 3).reshape(shape[0], shape[1], n * n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # cells without an occupied voxel
        z = np.nanmedian(blocks, axis=2)
    measured = np.isfinite(z)
    if not measured.any():
        raise ConfigError(
            "{parameter} auto: the map has no occupied voxel under the box "
            f"(x {b[0]:g}..{b[2]:g} y {b[1]:g}..{b[3]:g} m) to estimate the ground from; give the ground "
            "height as a number",
            parameter="ground_z",
        )
    med, count = _neighbour_median(z, measured)
    canopy = measured & (count > 0) & (z > med + step + 1e-9)
    measured &= ~canopy
    if not measured.any():  # pragma: no cover - every measured cell has a lower neighbour
        measured = np.isfinite(z)
    z = np.where(measured, z, np.nan)
    known = measured.copy()
    while not known.all():
        med, count = _neighbour_median(z, known)
        grow = ~known & (count > 0)
        if not grow.any():
            break
        z[grow] = med[grow]
        known |= grow
    z[~known] = float(np.median(z[measured]))
    return GroundHeights(cell, c_lo, z, measured)
