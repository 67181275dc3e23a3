"""Top-down preview pictures of a reference grid (``build-reference --preview``) and of a
generated world (``gen-world --preview``): matplotlib (Agg), written atomically with provenance.
"""

from __future__ import annotations

from pathlib import Path


def save_preview(grid, path: Path, title: str, ground_z: float | None = None) -> None:
    """Top-down PNG: height above the ground of the highest occupied voxel of every column
    above the ground band (`mapqual_cli.plots.map_preview`; grey: nothing above the ground)."""
    import numpy as np

    from mapqual_cli.plots.map_preview import _top_view

    occ = grid.values > 0.5
    _top_view(
        occ,
        np.ones(occ.shape[:2], bool),
        grid.bbox_min,
        grid.bbox_max,
        grid.res,
        Path(path),
        title,
        "mapqual build-reference",
        None,
        ground_z,
    )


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
    import numpy as np

    from mapqual_cli.plots import _style

    plt = _style.pyplot()
    h = height_map(world)
    h = np.ma.masked_where(~(h > 0.02), h)  # the ground (and holes) in a plain colour
    cmap = plt.get_cmap("viridis").with_extremes(bad="#efe9dc")
    fig = plt.figure(figsize=(11.5, 10.2), dpi=_style.DPI)
    ax = fig.add_axes((1.0 / 11.5, 0.8 / 10.2, 8.6 / 11.5, 8.6 / 10.2))
    cax = fig.add_axes((9.9 / 11.5, 0.8 / 10.2, 0.25 / 11.5, 8.6 / 10.2))
    im = ax.imshow(
        h,
        origin="lower",
        extent=(-world.half, world.half, -world.half, world.half),
        cmap=cmap,
        vmin=0,
        interpolation="nearest",
    )
    fig.colorbar(im, cax=cax, label="height above ground (m)")
    for i, p in enumerate(world.placements):
        ax.annotate(str(i), (p.x, p.y), color="black", fontsize=8, ha="center", va="center")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{world.name}: {len(world.placements)} assets (numbered), seed {world.seed}; beige: ground")
    _style.save(fig, path, "mapqual gen-world", footer="mapqual gen-world")


# simulate ---------------------------------------------------------------------------------
