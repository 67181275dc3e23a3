"""Top-down picture of an occupancy map (``build-map --preview``, and the reference grid's
``build-reference --preview``).

The ground is left out: a lidar's hits on it form rings that would hide everything else.
Each (x, y) column is coloured by the height above the ground of its highest occupied voxel
(p > 0.5) above the ground band; columns observed but without such a voxel (free space and
bare ground) are light grey, never-observed columns white.

The ground is the run's ground height when given, else estimated as the lowest occupied
band: per 2 m × 2 m tile the lower quartile (an order statistic) of the height of each
column's lowest occupied voxel; tiles where fewer than a quarter of the columns hold one take
the median of the other tiles. So a gentle slope is followed. A voxel belongs to the ground
band when its centre is at most `GROUND_BAND` above it.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

GROUND_BAND = 0.3  # m above the ground: ground hits, grass and the noise of both
GROUND_TILE = 2.0  # m: the ground estimate's tile side
MIN_TILE_FILL = 0.25  # a tile estimates the ground when this share of its columns hold an occupied voxel


def column_heights(grid) -> tuple[np.ndarray, np.ndarray]:
    """(height of the top occupied voxel per column, NaN where none; known mask per column)."""
    occ = grid.occupied()
    nz = occ.shape[2]
    has = occ.any(axis=2)
    top = nz - 1 - np.argmax(occ[:, :, ::-1], axis=2)
    z0 = grid.bbox_min[2]
    height = np.where(has, z0 + (top + 0.5) * grid.res, np.nan)
    return height, grid.known.any(axis=2)


def ground_heights(occ: np.ndarray, z0: float, res: float, tile: float = GROUND_TILE) -> np.ndarray:
    """Ground height (m) per (x, y) column of the occupied mask ``occ`` (nx, ny, nz): the
    lower quartile, per tile, of the centre height of each column's lowest occupied voxel;
    NaN everywhere when nothing is occupied."""
    nx, ny, _ = occ.shape
    has = occ.any(axis=2)
    low = np.where(has, z0 + (np.argmax(occ, axis=2) + 0.5) * res, np.nan)
    if not has.any():
        return low
    t = max(int(round(tile / res)), 1)
    px, py = -(-nx // t) * t, -(-ny // t) * t
    padded = np.full((px, py), np.nan)
    padded[:nx, :ny] = low
    blocks = padded.reshape(px // t, t, py // t, t).transpose(0, 2, 1, 3).reshape(px // t, py // t, t * t)
    # lower quartile per tile, vectorised (NaN sorts last; nanpercentile loops over the tiles)
    count = np.isfinite(blocks).sum(axis=2)
    ordered = np.sort(blocks, axis=2)
    k = np.maximum((count - 1) // 4, 0)
    per_tile = np.take_along_axis(ordered, k[:, :, None], axis=2)[:, :, 0]
    per_tile[count < MIN_TILE_FILL * t * t] = np.nan  # a few wall tops or crowns only
    if not np.isfinite(per_tile).any():
        per_tile = np.full(per_tile.shape, np.nanpercentile(low, 25))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        per_tile = np.where(np.isfinite(per_tile), per_tile, np.nanmedian(per_tile))
    return np.repeat(np.repeat(per_tile, t, axis=0), t, axis=1)[:nx, :ny]


def heights_above_ground(
    occ: np.ndarray, z0: float, res: float, ground_z: float | None = None, band: float = GROUND_BAND
) -> tuple[np.ndarray, np.ndarray]:
    """(height above the ground of each column's highest occupied voxel outside the ground
    band, NaN where there is none; the ground height per column) for the occupied mask ``occ``
    (nx, ny, nz) whose bottom face is at ``z0``."""
    nx, ny, nz = occ.shape
    ground = np.full((nx, ny), float(ground_z)) if ground_z is not None else ground_heights(occ, z0, res)
    if nz == 0:
        return np.full((nx, ny), np.nan), ground
    centres = z0 + (np.arange(nz) + 0.5) * res
    g = np.nan_to_num(ground, nan=-np.inf)
    above = occ & (centres[None, None, :] > g[:, :, None] + band + 1e-9 * res)
    has = above.any(axis=2)
    top = nz - 1 - np.argmax(above[:, :, ::-1], axis=2)
    return np.where(has, centres[top] - np.where(np.isfinite(ground), ground, z0), np.nan), ground


def _top_view(occ, known_columns, lo, hi, res, path, title, producer, description, ground_z):
    from mapqual_cli.plots import _style

    plt = _style.pyplot()
    height, ground = heights_above_ground(occ, float(lo[2]), res, ground_z)
    nx, ny = occ.shape[:2]
    extent = (lo[0], hi[0], lo[1], hi[1])
    aspect = max(ny, 1) / max(nx, 1)
    pw = 9.0 if aspect <= 1.2 else 9.0 / aspect * 1.2
    left, right, bottom, top = 1.0, 1.9, 0.8, 1.3
    ph = pw * aspect
    fig = plt.figure(figsize=(left + pw + right, bottom + ph + top), dpi=_style.DPI)
    w, h = fig.get_size_inches()
    ax = fig.add_axes((left / w, bottom / h, pw / w, ph / h))
    cax = fig.add_axes(((left + pw + 0.3) / w, bottom / h, 0.25 / w, ph / h))
    base = np.where(known_columns, 0.85, 1.0).T
    ax.imshow(base, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    fin = height[np.isfinite(height)]
    im = ax.imshow(
        np.ma.masked_invalid(height).T,
        origin="lower",
        extent=extent,
        cmap="viridis",
        vmin=0.0,
        vmax=float(fin.max()) if fin.size else 1.0,
        interpolation="nearest",
    )
    fig.colorbar(im, cax=cax, label="height above ground (m)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    gfin = ground[np.isfinite(ground)]
    if ground_z is not None:
        how = f"ground at z = {ground_z:g} m"
    elif gfin.size:
        how = f"ground estimated from the lowest occupied voxels: z {gfin.min():.2f} to {gfin.max():.2f} m"
    else:
        how = "no occupied voxel"
    ax.set_title(
        f"{title}\nhighest occupied voxel more than {GROUND_BAND:g} m above the ground ({how})\n"
        "grey: observed, nothing above the ground; white: unknown",
        fontsize=10,
    )
    ax.set_aspect("equal")
    _style.save(fig, path, producer, footer=producer, description=description)
    return Path(path)


def write_preview(
    grid, path: str | Path, title: str, provenance: dict | None = None, ground_z: float | None = None
) -> Path:
    """The map's top view above the ground (``ground_z`` in m when known, else estimated)."""
    return _top_view(
        grid.occupied(),
        grid.known.any(axis=2),
        grid.bbox_min,
        grid.bbox_max,
        grid.res,
        Path(path),
        title,
        "mapqual build-map",
        json.dumps(provenance, default=str) if provenance else None,
        ground_z,
    )
