"""Simulated worlds (thesis §3.2.1): a ground plane, enclosing walls and placed assets.

`generate_world` draws the asset positions (Poisson cluster process, uniform, or a grid),
yaws and scales from a seed and assembles one triangle mesh. The positions, yaws and scales
depend only on (seed, distribution, count, size), not on the asset kind, so the four asset
worlds of one spatial distribution share it, as in the thesis.

Choices where the thesis is silent (documented in docs/simulation.md):

* the square of side ``size`` is centred on the origin; the ground is the square itself
  and four vertical walls of ``wall_height`` (6 m) stand on its border, faces inward;
* Poisson cluster: ``floor(n/20) + 1`` parents uniform in the placement window, children
  uniform in a disk of radius ``3·(size/2)/parents`` around a random parent (the reference
  code's setting), kept only inside the window; when every cluster is full (400 draws in a
  row rejected) the cluster radius grows by 20 % so dense worlds stay feasible;
* no overlap: asset centres are at least ``2·EXCLUSION_RADIUS`` apart (the circumscribed
  radius of the largest shape at scale 1.3); tree crowns may interleave above the trunks;
* assets stay inside the walls: centres at least ``MAX_ASSET_EXTENT·1.3`` from a wall;
* a world's side is at most ``MAX_WORLD_SIZE`` = 6553.6 m: OctoMap's 16-bit keys span
  ±32768 voxels, ±3276.8 m at the thesis' 0.1 m resolution, so a larger world could not be
  mapped at 0.1 m (and its float32 mesh would lose sub-millimetre precision further out).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import SimulationError
from mapqual.core.sim.assets import (
    ASSET_KINDS,
    MAX_ASSET_EXTENT,
    N_TREE_MODELS,
    TREE_LIBRARY_SEED,
    TriMesh,
    asset_models,
    base_radius,
    merge_meshes,
)

DISTRIBUTIONS = ("poisson-cluster", "uniform", "grid")
ASSETS = ASSET_KINDS + ("mixed",)
SCALE_RANGE = (0.7, 1.3)
EXCLUSION_RADIUS = 1.9  # m, > sqrt(2) * 1.3 (a rect's corner at the largest scale)
ROBOT_HEIGHT = 1.0  # m, the band a ground robot can collide with
PLACEMENT_COLUMNS = ("asset", "model", "x", "y", "z", "yaw", "sx", "sy", "sz", "footprint")
THESIS_COUNTS = (50, 100)
MAX_WORLD_SIZE = 2 * 32768 * 0.1  # m: OctoMap's key range (±32768 voxels) at the thesis' 0.1 m


def check_world_size(size: float) -> None:
    """Refuse a world side that is not a positive length of at most `MAX_WORLD_SIZE` m."""
    if not np.isfinite(size) or size <= 0:
        raise SimulationError(f"--size must be a positive length in metres; got {size!r}")
    if size > MAX_WORLD_SIZE:
        raise SimulationError(
            f"--size must be at most {MAX_WORLD_SIZE:g} m (OctoMap's keys span ±{MAX_WORLD_SIZE / 2:g} m at "
            f"0.1 m resolution); got {size:g}"
        )


@dataclass
class Placement:
    """One asset instance; ``footprint`` is its radius around (x, y) below the robot height."""

    asset: str
    model: int
    x: float
    y: float
    z: float
    yaw: float
    sx: float
    sy: float
    sz: float
    footprint: float


@dataclass
class World:
    """A simulation world: its mesh (float32-exact vertices), placements and parameters."""

    mesh: TriMesh
    placements: list[Placement]
    size: float
    wall_height: float
    parameters: dict = field(default_factory=dict)
    seed: int | None = None
    name: str = "world"
    source: Path | None = None  # folder or mesh file it was loaded from
    _scene: object = field(default=None, repr=False, compare=False)  # ray-casting scene, built on demand

    @property
    def half(self) -> float:
        return self.size / 2.0

    def asset_centres(self) -> np.ndarray:
        return np.array([[p.x, p.y] for p in self.placements], dtype=np.float64).reshape(-1, 2)

    def is_free(self, xy, robot_radius: float = 0.5) -> np.ndarray:
        """Whether a ground robot of ``robot_radius`` fits at each (x, y): inside the walls
        and clear of every asset footprint (or, for a bare mesh, of every surface between
        0.1 m and the robot height)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        inside = np.all(np.abs(xy) <= self.half - robot_radius, axis=1)
        if self.placements:
            c = self.asset_centres()
            r = np.array([p.footprint for p in self.placements])
            d = np.linalg.norm(xy[:, None, :] - c[None, :, :], axis=2)
            return inside & np.all(d > r[None, :] + robot_radius, axis=1)
        if self.parameters.get("bare_mesh"):
            if self._scene is None:
                from mapqual.core.sim.lidar import RaycastScene

                self._scene = RaycastScene.from_mesh(self.mesh)
            return inside & _mesh_clearance(self._scene, xy, robot_radius)
        return inside

    def random_free_positions(
        self, n: int, rng: np.random.Generator, robot_radius: float = 0.5, wall_margin: float = 1.0
    ) -> np.ndarray:
        """``n`` uniform random free positions (x, y) at least ``wall_margin`` inside the walls."""
        lim = self.half - max(wall_margin, robot_radius)
        if lim <= 0:
            raise SimulationError(
                f"world of size {self.size} m has no room inside a {wall_margin} m wall margin"
            )
        out = np.empty((0, 2))
        for _ in range(200):
            cand = rng.uniform(-lim, lim, size=(max(4 * n, 64), 2))
            out = np.concatenate([out, cand[self.is_free(cand, robot_radius)]])
            if len(out) >= n:
                return out[:n]
        raise SimulationError(
            f"{self.name}: fewer than {n} free positions found for a robot of radius {robot_radius} m"
        )


def _mesh_clearance(scene, xy: np.ndarray, radius: float) -> np.ndarray:
    """No surface within ``radius`` of the robot's axis between 0.1 m + radius and its height."""
    import open3d as o3d

    heights = np.arange(0.1 + radius, ROBOT_HEIGHT + 1e-9, max(radius, 0.1))
    if heights.size == 0:
        heights = np.array([ROBOT_HEIGHT])
    q = np.concatenate([np.column_stack([xy, np.full(len(xy), h)]) for h in heights]).astype(np.float32)
    # open3d's stubs make Tensor's dtype and device required
    tq = o3d.core.Tensor(q)  # type: ignore[call-overload]
    d = scene.scene.compute_distance(tq).numpy().reshape(len(heights), len(xy))
    return np.all(d > radius, axis=0)


# placement --------------------------------------------------------------------------------
def _streams(seed: int, distribution: str, count: int, size: float):
    base = [int(seed), DISTRIBUTIONS.index(distribution), int(count), int(round(size * 1000))]
    return (np.random.default_rng(np.random.SeedSequence(base + [k])) for k in (1, 2))


def sample_positions(count: int, size: float, distribution: str, rng: np.random.Generator) -> np.ndarray:
    """(count, 2) asset centres inside the placement window, pairwise ``2·EXCLUSION_RADIUS`` apart."""
    margin = MAX_ASSET_EXTENT * SCALE_RANGE[1]
    lim = size / 2 - margin
    gap = 2 * EXCLUSION_RADIUS
    if count == 0:
        return np.empty((0, 2))
    if lim <= 0:
        raise SimulationError(
            f"world too small: --size {size} m leaves no room for assets ({margin:.2f} m wall margin on each "
            "side)"
        )
    # random sequential packing jams near 55 % coverage; refuse clearly impossible requests
    if count * np.pi * EXCLUSION_RADIUS**2 > 0.5 * (2 * lim) ** 2 and distribution != "grid":
        raise SimulationError(
            f"world too small for the count: {count} assets need about "
            f"{count * np.pi * EXCLUSION_RADIUS**2 / 0.5:.0f} m² but a {size} m world offers "
            f"{(2 * lim) ** 2:.0f} m² of placement area; use a larger --size or a smaller --count"
        )
    if distribution == "grid":
        k = int(np.ceil(np.sqrt(count)))
        step = 2 * lim / k
        if step < gap:
            raise SimulationError(
                f"world too small for the count: a {k}x{k} grid in a {size} m world spaces assets {step:.2f} "
                f"m apart; at least {gap:.2f} m needed"
            )
        centres = -lim + step * (np.arange(k) + 0.5)
        gx, gy = np.meshgrid(centres, centres, indexing="ij")
        cells = np.sort(rng.permutation(k * k)[:count])
        return np.column_stack([gx.ravel()[cells], gy.ravel()[cells]])
    if distribution == "poisson-cluster":
        n_parents = count // 20 + 1
        parents = rng.uniform(-lim, lim, size=(n_parents, 2))
        radius = 3 * (size / 2) / n_parents
    elif distribution != "uniform":
        raise SimulationError(
            f"unknown distribution {distribution!r}; expected one of {', '.join(DISTRIBUTIONS)}"
        )
    pts = np.empty((count, 2))
    n = misses = 0
    for _ in range(2000 * count):
        if distribution == "uniform":
            c = rng.uniform(-lim, lim, size=2)
        else:
            if misses > 400:  # every cluster is full: widen them (keeps the clustering, stays feasible)
                radius, misses = radius * 1.2, 0
            p = parents[rng.integers(n_parents)]
            a, r = rng.uniform(0, 2 * np.pi), radius * np.sqrt(rng.uniform())
            c = p + r * np.array([np.cos(a), np.sin(a)])
            if np.any(np.abs(c) > lim):
                misses += 1
                continue
        if n and np.min(np.sum((pts[:n] - c) ** 2, axis=1)) < gap * gap:
            misses += 1
            continue
        pts[n] = c
        n, misses = n + 1, 0
        if n == count:
            return pts
    raise SimulationError(
        f"world too small for the count: placed only {n} of {count} assets ({distribution}) at least "
        f"{gap:.1f} m apart in a {size} m world; use a larger --size or a smaller --count"
    )


def generate_world(
    asset: str,
    count: int,
    size: float = 60.0,
    distribution: str = "poisson-cluster",
    seed: int = 0,
    wall_height: float = 6.0,
    n_tree_models: int = N_TREE_MODELS,
    tree_seed: int = TREE_LIBRARY_SEED,
) -> World:
    """Draw a world: ``count`` assets of kind ``asset`` (or ``mixed``) in a ``size`` m square."""
    if asset not in ASSETS:
        raise SimulationError(f"unknown asset {asset!r}; expected one of {', '.join(ASSETS)}")
    if distribution not in DISTRIBUTIONS:
        raise SimulationError(
            f"unknown distribution {distribution!r}; expected one of {', '.join(DISTRIBUTIONS)}"
        )
    if isinstance(count, bool) or int(count) != count or count < 0:
        raise SimulationError(f"--count must be a non-negative integer; got {count!r}")
    count = int(count)
    check_world_size(size)
    if not np.isfinite(wall_height) or wall_height <= 0:
        raise SimulationError(f"--wall-height must be a positive height in metres; got {wall_height!r}")
    pos_rng, model_rng = _streams(seed, distribution, count, size)
    xy = sample_positions(count, size, distribution, pos_rng)
    yaw = pos_rng.uniform(0, 2 * np.pi, size=count)
    hs = pos_rng.uniform(*SCALE_RANGE, size=count)
    vs = pos_rng.uniform(*SCALE_RANGE, size=count)
    kinds = (
        [asset] * count
        if asset != "mixed"
        else [ASSET_KINDS[i] for i in model_rng.integers(len(ASSET_KINDS), size=count)]
    )
    library = {k: asset_models(k, n_tree_models, tree_seed) for k in set(kinds)}
    placements, pieces = [], []
    for i, kind in enumerate(kinds):
        models = library[kind]
        m = int(model_rng.integers(len(models))) if len(models) > 1 else 0
        mesh = models[m]
        placements.append(
            Placement(
                kind,
                m,
                float(xy[i, 0]),
                float(xy[i, 1]),
                0.0,
                float(yaw[i]),
                float(hs[i]),
                float(hs[i]),
                float(vs[i]),
                float(base_radius(mesh, ROBOT_HEIGHT / vs[i]) * hs[i]),
            )
        )
        pieces.append(mesh.transformed(yaw[i], (hs[i], hs[i], vs[i]), (xy[i, 0], xy[i, 1], 0.0)))
    mesh = _exact32(merge_meshes([ground_and_walls(size, wall_height), *pieces]))
    params = {
        "asset": asset,
        "count": count,
        "size": float(size),
        "distribution": distribution,
        "seed": int(seed),
        "wall_height": float(wall_height),
        "n_tree_models": int(n_tree_models),
        "tree_seed": int(tree_seed),
        "scale_range": list(SCALE_RANGE),
        "exclusion_radius": EXCLUSION_RADIUS,
    }
    name = f"{asset}_{distribution}_{count}"
    return World(mesh, placements, float(size), float(wall_height), params, int(seed), name)


def _exact32(mesh: TriMesh) -> TriMesh:
    """Round vertices to float32 so the in-memory world equals the saved one bit for bit."""
    return TriMesh(mesh.vertices.astype(np.float32).astype(np.float64), mesh.triangles)


def ground_and_walls(size: float, wall_height: float) -> TriMesh:
    """The ground square (normal +z) and four walls on its border (normals inward)."""
    h = size / 2
    g = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], dtype=np.float64)
    top = g + [0, 0, wall_height]
    verts = np.concatenate([g, top])
    tris = [[0, 1, 2], [0, 2, 3]]
    for a in range(4):
        b = (a + 1) % 4
        tris += [[a, a + 4, b + 4], [a, b + 4, b]]  # seen from inside: counter-clockwise
    return TriMesh(verts, np.array(tris))


def thesis_suite(seed: int = 0, size: float = 60.0, counts=None, progress=None) -> list[World]:
    """The thesis' 24 worlds: 3 distributions x 4 assets x 2 sparsity levels (`THESIS_COUNTS`).

    The four asset worlds of one (distribution, count) share positions, yaws and scales."""
    check_world_size(size)
    worlds = []
    for dist in DISTRIBUTIONS:
        for count in THESIS_COUNTS if counts is None else counts:
            for asset in ASSET_KINDS:
                worlds.append(generate_world(asset, count, size, dist, seed))
                if progress:
                    progress(1)
    return worlds


# files ----------------------------------------------------------------------------------
# Writing and reading world folders (world.ply, placements.csv, world.json) is the file
# layer's job (formats/products/world_folder.py: save_world, load_world); core only reads
# the world type a folder's world.json names.


def world_asset(path: str | Path) -> str | None:
    """The asset (world type) of the simulator world at ``path`` — a world folder, or a file
    inside one such as its ``world.ply`` — from its ``world.json``; None when there is none
    or it does not say."""
    path = Path(path)
    desc = path / "world.json" if path.is_dir() else path.parent / "world.json"
    try:
        meta = json.loads(desc.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict):
        return None
    asset = (meta.get("parameters") or {}).get("asset") or meta.get("world_type")
    return str(asset) if asset else None
