"""Top-down preview pictures of a reference grid (``build-reference --preview``) and of a
generated world (``gen-world --preview``): matplotlib (Agg), written atomically with provenance.
"""

from __future__ import annotations

from pathlib import Path


def save_preview(grid, path: Path, title: str) -> None:
    """Top-down PNG: height of the highest occupied voxel of every column (blank: none)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from mapqual_cli import ui

    occ = grid.values > 0.5
    nz = occ.shape[2]
    top = np.where(occ.any(axis=2), nz - 1 - np.argmax(occ[:, :, ::-1], axis=2), -1)
    z = np.where(top >= 0, grid.bbox_min[2] + (top + 0.5) * grid.res, np.nan)
    lo, hi = grid.bbox_min, grid.bbox_max
    fig, ax = plt.subplots(figsize=(7, 6))
    im = ax.imshow(
        z.T, origin="lower", extent=(lo[0], hi[0], lo[1], hi[1]), cmap="viridis", interpolation="nearest"
    )
    fig.colorbar(im, ax=ax, label="centre height of the highest occupied voxel (m)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=9)
    fig.text(0.01, 0.01, "mapqual build-reference", fontsize=7, color="grey")
    fig.tight_layout()
    ui.save_picture(fig, path, "mapqual build-reference", dpi=120)
    plt.close(fig)


def height_map(world, res: float = 0.1):
    """Top-down height image of the world without its walls (vertical rays from above)."""
    import numpy as np

    from mapqual.core.sim.assets import TriMesh
    from mapqual.core.sim.lidar import RaycastScene

    m = world.mesh
    corners = m.vertices[m.triangles]
    vertical = np.abs(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])[:, 2]) < 1e-9
    on_border = np.all(np.isclose(np.abs(corners[:, :, :2]).max(axis=2), world.half), axis=1)
    keep = ~(vertical & on_border)  # the walls would hide everything near the border
    scene = RaycastScene.from_mesh(TriMesh(m.vertices, m.triangles[keep]))
    n = max(int(round(world.size / res)), 1)
    c = -world.half + res * (np.arange(n) + 0.5)
    gx, gy = np.meshgrid(c, c, indexing="xy")
    top = float(m.vertices[:, 2].max()) + 1.0
    o = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, top)])
    d = np.tile([0.0, 0.0, -1.0], (gx.size, 1))
    t, _ = scene.cast(o, d)
    return (top - t).reshape(n, n)


def render_preview(world, path: Path) -> None:
    """Top-down PNG: height of the tallest surface, asset indices, the walls."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from mapqual_cli import ui

    h = height_map(world)
    h = np.ma.masked_where(~(h > 0.02), h)  # the ground (and holes) in a plain colour
    cmap = plt.get_cmap("viridis").with_extremes(bad="#efe9dc")
    fig, ax = plt.subplots(figsize=(7, 6.2))
    im = ax.imshow(
        h,
        origin="lower",
        extent=(-world.half, world.half, -world.half, world.half),
        cmap=cmap,
        vmin=0,
        interpolation="nearest",
    )
    fig.colorbar(im, ax=ax, label="height (m)")
    for i, p in enumerate(world.placements):
        ax.annotate(str(i), (p.x, p.y), color="black", fontsize=6, ha="center", va="center")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{world.name}: {len(world.placements)} assets, seed {world.seed}", fontsize=9)
    fig.text(0.01, 0.01, "mapqual gen-world", fontsize=6, color="gray")
    ui.save_picture(fig, path, "mapqual gen-world", dpi=120)
    plt.close(fig)


# simulate ---------------------------------------------------------------------------------
