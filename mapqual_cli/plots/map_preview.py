"""Top-down picture of an occupancy map (``build-map --preview``).

Each (x, y) column is coloured by the height of its highest occupied voxel (p > 0.5);
columns that are known but free are light grey, never-observed columns white.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def column_heights(grid) -> tuple[np.ndarray, np.ndarray]:
    """(height of the top occupied voxel per column, NaN where none; known mask per column)."""
    occ = grid.occupied()
    nz = occ.shape[2]
    has = occ.any(axis=2)
    top = nz - 1 - np.argmax(occ[:, :, ::-1], axis=2)
    z0 = grid.bbox_min[2]
    height = np.where(has, z0 + (top + 0.5) * grid.res, np.nan)
    return height, grid.known.any(axis=2)


def write_preview(grid, path: str | Path, title: str, provenance: dict | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mapqual_cli import ui

    path = Path(path)
    height, known = column_heights(grid)
    lo, hi = grid.bbox_min, grid.bbox_max
    extent = (lo[0], hi[0], lo[1], hi[1])
    fig, ax = plt.subplots(figsize=(8, 8 * max(grid.shape[1], 1) / max(grid.shape[0], 1) + 0.8), dpi=120)
    base = np.where(known, 0.85, 1.0).T
    ax.imshow(base, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    im = ax.imshow(
        np.ma.masked_invalid(height).T, origin="lower", extent=extent, cmap="viridis", interpolation="nearest"
    )
    fig.colorbar(im, ax=ax, shrink=0.8, label="height of the highest occupied voxel (m)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title + "\ngrey: observed free, white: unknown", fontsize=9)
    ax.set_aspect("equal")
    ui.save_picture(
        fig, path, "mapqual", json.dumps(provenance, default=str) if provenance else None, bbox_inches="tight"
    )
    plt.close(fig)
    return path
