"""Simulation assets as triangle meshes: the four kinds of thesis §3.2.1.

Every asset stands on the ground (z = 0) around the vertical axis through the origin, and
every mesh is a set of closed, outward-oriented surfaces (so the reference voxeliser sees
surfaces, and back faces mean "inside"):

* ``rect`` — a rectangular cuboid, 2 m x 2 m base, 2 m high (the reference code used
  Blender's 2 m cube lifted onto the ground, then scaled per placement);
* ``cross`` — a plus-shaped prism (arms 2 m long, 0.6 m wide, 2 m high): occludes in xy;
* ``helicoid`` — a helicoidal cone: a ramp winding three times around a thin pole, its
  radius shrinking from 1 m at the ground to 0.25 m at the top (2.4 m): occludes in xy and z;
* ``trees`` — bare trees grown by space colonisation (Runions et al. 2007) inside a random
  crown envelope, branch radii from the pipe model (``r_parent^e = sum r_child^e``, tips
  1.5 cm), branches meshed as tapered tubes; a seeded library of 15 models.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from mapqual.core.base.errors import SimulationError

ASSET_KINDS = ("rect", "cross", "helicoid", "trees")
N_TREE_MODELS = 15
TREE_LIBRARY_SEED = 2007
# Horizontal half-extent every asset model stays within at scale 1 (trees are grown inside it).
MAX_ASSET_EXTENT = 2.6


@dataclass
class TriMesh:
    """A triangle mesh: ``vertices`` (V, 3) float64 and ``triangles`` (T, 3) int32 indices."""

    vertices: np.ndarray
    triangles: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.ascontiguousarray(self.triangles, dtype=np.int32).reshape(-1, 3)
        if self.triangles.size and (self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices)):
            raise SimulationError(
                f"mesh triangles index vertices 0..{len(self.vertices) - 1}; got indices "
                f"{self.triangles.min()}..{self.triangles.max()}"
            )

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def transformed(self, yaw: float = 0.0, scale=(1.0, 1.0, 1.0), translation=(0.0, 0.0, 0.0)) -> TriMesh:
        """Scale about the origin, rotate by ``yaw`` about z, then translate."""
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        v = (self.vertices * np.asarray(scale, dtype=np.float64)) @ R.T + np.asarray(
            translation, dtype=np.float64
        )
        return TriMesh(v, self.triangles.copy())

    def signed_volume(self) -> float:
        """Enclosed volume (positive for closed outward-oriented surfaces)."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def merge_meshes(meshes) -> TriMesh:
    """One mesh holding all the given ones (indices shifted)."""
    meshes = list(meshes)
    if not meshes:
        return TriMesh(np.empty((0, 3)), np.empty((0, 3), np.int32))
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return TriMesh(
        np.concatenate([m.vertices for m in meshes]),
        np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]),
    )


def _outward(mesh: TriMesh) -> TriMesh:
    """Flip the winding of a closed piece if it encloses a negative volume."""
    if mesh.signed_volume() < 0:
        return TriMesh(mesh.vertices, mesh.triangles[:, ::-1])
    return mesh


def loft(loops: np.ndarray, cap_start: bool = True, cap_end: bool = True) -> TriMesh:
    """Closed tube through cross-section loops (S, M, 3), capped by fans, outward oriented."""
    loops = np.asarray(loops, dtype=np.float64)
    S, M, _ = loops.shape
    verts = [loops.reshape(-1, 3)]
    idx = np.arange(S * M).reshape(S, M)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    tris = [np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)]
    n = S * M
    for which, on in ((0, cap_start), (S - 1, cap_end)):
        if not on:
            continue
        verts.append(loops[which].mean(axis=0, keepdims=True))
        ring = idx[which]
        fan = np.stack([np.full(M, n), ring, np.roll(ring, -1)], -1)
        tris.append(fan if which == 0 else fan[:, ::-1])
        n += 1
    mesh = TriMesh(np.concatenate(verts), np.concatenate(tris))
    return _outward(mesh) if cap_start and cap_end else mesh


def extrude_polygon(polygon: np.ndarray, height: float, z0: float = 0.0) -> TriMesh:
    """Vertical prism of a polygon that is star-shaped about its centroid (caps are fans)."""
    poly = np.asarray(polygon, dtype=np.float64)
    bottom = np.column_stack([poly, np.full(len(poly), z0)])
    top = bottom + [0.0, 0.0, height]
    return loft(np.stack([bottom, top]))


def make_rect(size: float = 2.0, height: float = 2.0) -> TriMesh:
    h = size / 2
    return extrude_polygon(np.array([[h, -h], [h, h], [-h, h], [-h, -h]]), height)


def make_cross(size: float = 2.0, arm_width: float = 0.6, height: float = 2.0) -> TriMesh:
    s, a = size / 2, arm_width / 2
    poly = np.array(
        [
            [s, -a],
            [s, a],
            [a, a],
            [a, s],
            [-a, s],
            [-a, a],
            [-s, a],
            [-s, -a],
            [-a, -a],
            [-a, -s],
            [a, -s],
            [a, -a],
        ]
    )
    return extrude_polygon(poly, height)


def _cylinder_loops(radius: float, z0: float, z1: float, sides: int) -> np.ndarray:
    th = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.column_stack([radius * np.cos(th), radius * np.sin(th)])
    return np.stack([np.column_stack([ring, np.full(sides, z)]) for z in (z0, z1)])


def make_helicoid(
    radius: float = 1.0,
    top_radius: float = 0.25,
    height: float = 2.4,
    turns: float = 3.0,
    thickness: float = 0.06,
    pole_radius: float = 0.08,
    steps_per_turn: int = 40,
) -> TriMesh:
    """A ramp of ``thickness`` winding ``turns`` times around a pole, radius tapering with height."""
    n = max(int(np.ceil(turns * steps_per_turn)), 2) + 1
    s = np.linspace(0.0, 1.0, n)
    phi = 2 * np.pi * turns * s
    zb = s * (height - thickness)
    r_out = radius + (top_radius - radius) * s
    r_in = np.full(n, pole_radius * 0.5)  # the ramp's inner edge sits inside the pole
    er = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
    ez = np.array([0.0, 0.0, 1.0])
    corners = [
        er * r_out[:, None] + (zb + thickness)[:, None] * ez,
        er * r_out[:, None] + zb[:, None] * ez,
        er * r_in[:, None] + zb[:, None] * ez,
        er * r_in[:, None] + (zb + thickness)[:, None] * ez,
    ]
    ramp = loft(np.stack(corners, axis=1))
    pole = loft(_cylinder_loops(pole_radius, 0.0, height, 12))
    return merge_meshes([pole, ramp])


# trees ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class TreeParams:
    """Space-colonisation parameters (lengths in metres)."""

    n_attractors: int = 1500
    segment: float = 0.2  # D: growth step
    influence: float = 1.8  # d_i: attraction points farther than this are ignored
    kill: float = 0.35  # d_k: attraction points this close to a node are reached
    tip_radius: float = 0.015
    pipe_exponent: float = 2.5
    max_iterations: int = 150
    chain_stride: int = 2  # keep every n-th node along unbranched stretches


def _crown_attractors(rng: np.random.Generator, params: TreeParams):
    """Random crown envelope and attraction points inside it; returns (points, crown base z)."""
    base = rng.uniform(1.2, 2.4)
    h = rng.uniform(2.5, 4.5)
    rc = rng.uniform(1.3, MAX_ASSET_EXTENT - 0.3)
    shape = rng.integers(3)  # 0 ellipsoid, 1 cone narrowing up, 2 cone widening up
    pts: list[np.ndarray] = []
    while sum(len(p) for p in pts) < params.n_attractors:
        c = rng.uniform([-rc, -rc, 0.0], [rc, rc, h], size=(4 * params.n_attractors, 3))
        u = c[:, 2] / h
        rho = np.hypot(c[:, 0], c[:, 1])
        if shape == 0:
            inside = rho**2 / rc**2 + ((u - 0.5) / 0.5) ** 2 <= 1.0
        elif shape == 1:
            inside = rho <= rc * (1.0 - 0.85 * u) * np.sqrt(np.clip(u * 6, 0, 1))
        else:
            inside = rho <= rc * (0.35 + 0.65 * np.sqrt(u))
        pts.append(c[inside])
    p = np.concatenate(pts)[: params.n_attractors]
    p[:, 2] += base
    return p, base


def _colonise(rng: np.random.Generator, params: TreeParams):
    """Grow the branch skeleton: node positions (K, 3) and parent indices (K,), parent < child."""
    from scipy.spatial import cKDTree

    attractors, base = _crown_attractors(rng, params)
    D = params.segment
    lean = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), 1.0])
    lean /= np.linalg.norm(lean)
    nodes = [np.array([0.0, 0.0, -0.05])]
    parents = [-1]
    # trunk: grow straight until the crown is within reach
    atree = cKDTree(attractors)
    while atree.query(nodes[-1])[0] > params.influence and nodes[-1][2] < base + 10:
        nodes.append(nodes[-1] + D * lean)
        parents.append(len(nodes) - 2)
    pos = np.array(nodes)
    par = list(parents)
    alive = np.ones(len(attractors), bool)
    for _ in range(params.max_iterations):
        if not alive.any():
            break
        live = attractors[alive]
        d, near = cKDTree(pos).query(live, distance_upper_bound=params.influence)
        ok = np.isfinite(d)
        if not ok.any():
            break
        near, pulled = near[ok], live[ok]
        vec = pulled - pos[near]
        vec /= np.linalg.norm(vec, axis=1, keepdims=True)
        growth = np.zeros_like(pos)
        np.add.at(growth, near, vec)
        grow = np.flatnonzero(np.linalg.norm(growth, axis=1) > 1e-6)
        if grow.size == 0:
            break
        dirs = growth[grow] / np.linalg.norm(growth[grow], axis=1, keepdims=True)
        new = pos[grow] + D * dirs
        # skip nodes that would land on an existing one (oscillation between attractors)
        dup = cKDTree(pos).query(new)[0] < 0.2 * D
        new, grow = new[~dup], grow[~dup]
        if new.size == 0:
            break
        pos = np.concatenate([pos, new])
        par.extend(grow.tolist())
        hit = cKDTree(new).query(attractors, distance_upper_bound=params.kill)[0]
        alive &= ~np.isfinite(hit)
    return pos, np.array(par, dtype=np.int64)


def _pipe_radii(parents: np.ndarray, params: TreeParams) -> np.ndarray:
    e = params.pipe_exponent
    acc = np.zeros(len(parents))
    r = np.zeros(len(parents))
    for i in range(len(parents) - 1, -1, -1):  # children always follow their parent
        r[i] = params.tip_radius if acc[i] == 0 else acc[i] ** (1.0 / e)
        if parents[i] >= 0:
            acc[parents[i]] += r[i] ** e
    return r


def _chains(parents: np.ndarray) -> list[list[int]]:
    """Unbranched node sequences (start at the root or a fork, end at a fork or a tip)."""
    children: list[list[int]] = [[] for _ in parents]
    for i, p in enumerate(parents):
        if p >= 0:
            children[p].append(i)
    chains = []
    stack: list[tuple[int | None, int]] = [(None, 0)]
    while stack:
        fork, node = stack.pop()
        chain = [] if fork is None else [fork]
        while True:
            chain.append(node)
            kids = children[node]
            if len(kids) != 1:
                stack.extend((node, c) for c in kids)
                break
            node = kids[0]
        if len(chain) >= 2:
            chains.append(chain)
    return chains


def _sides(radius: float) -> int:
    return 4 if radius < 0.03 else 6 if radius < 0.08 else 8


def _tube(points: np.ndarray, radii: np.ndarray) -> TriMesh:
    """Tapered tube along a polyline with parallel-transported ring frames."""
    seg = np.diff(points, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    normals = np.concatenate([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    k = _sides(float(radii.max()))
    th = np.linspace(0, 2 * np.pi, k, endpoint=False)
    helper = np.array([1.0, 0.0, 0.0]) if abs(normals[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(normals[0], helper)
    u /= np.linalg.norm(u)
    loops = np.empty((len(points), k, 3))
    for i, n in enumerate(normals):
        u = u - np.dot(u, n) * n
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        loops[i] = points[i] + radii[i] * (np.outer(np.cos(th), u) + np.outer(np.sin(th), v))
    return loft(loops)


def grow_tree(seed: int, params: TreeParams = TreeParams()) -> TriMesh:
    """One bare tree: space-colonisation skeleton, pipe-model radii, tapered tubes."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 77]))
    pos, parents = _colonise(rng, params)
    radii = _pipe_radii(parents, params)
    pieces = []
    stride = max(int(params.chain_stride), 1)
    for chain in _chains(parents):
        ids = np.array(chain)
        r = radii[ids].copy()
        r[0] = r[1]  # a branch leaves its fork with its own thickness
        keep = np.unique(np.r_[np.arange(0, len(ids), stride), len(ids) - 1])
        pieces.append(_tube(pos[ids[keep]], r[keep]))
    return merge_meshes(pieces)


@functools.lru_cache(maxsize=8)
def tree_library(count: int = N_TREE_MODELS, seed: int = TREE_LIBRARY_SEED) -> tuple[TriMesh, ...]:
    """``count`` tree models, deterministic for a seed.

    Growing takes ~0.2-0.4 s per tree, so the library is kept in memory and on disk
    (`mapqual.core.sim.cache`: ``~/.cache/mapqual``, ``MAPQUAL_CACHE_DIR`` redirects or
    disables it); the disk entry is keyed by the parameters, the versions and this module's
    source, so it always equals a fresh growth."""
    from mapqual.core.sim.cache import cached_meshes

    if isinstance(count, bool) or int(count) != count or count < 1:
        raise SimulationError(f"tree library size must be at least 1; got {count!r}")
    count, seed = int(count), int(seed)
    params = TreeParams()

    def grow() -> list[tuple[np.ndarray, np.ndarray]]:
        return [(m.vertices, m.triangles) for m in (grow_tree(seed * 1000 + i, params) for i in range(count))]

    parameters = {"count": count, "seed": seed, "tree_params": dataclasses.asdict(params)}
    meshes = cached_meshes("trees", parameters, grow, source_files=[__file__])
    return tuple(TriMesh(v, t) for v, t in meshes)


def asset_models(
    asset: str, n_tree_models: int = N_TREE_MODELS, tree_seed: int = TREE_LIBRARY_SEED
) -> list[TriMesh]:
    """The models of one asset kind (one for the shapes, the tree library for ``trees``)."""
    if asset == "rect":
        return [make_rect()]
    if asset == "cross":
        return [make_cross()]
    if asset == "helicoid":
        return [make_helicoid()]
    if asset == "trees":
        return list(tree_library(n_tree_models, tree_seed))
    raise SimulationError(f"unknown asset {asset!r}; expected one of {', '.join(ASSET_KINDS)} or mixed")


def base_radius(mesh: TriMesh, max_height: float = 1.0) -> float:
    """Largest horizontal distance from the z axis of the mesh below ``max_height`` (the
    part a ground robot can collide with)."""
    v = mesh.vertices
    low = v[v[:, 2] <= max_height]
    if len(low) == 0:
        return 0.0
    return float(np.hypot(low[:, 0], low[:, 1]).max())


def horizontal_extent(mesh: TriMesh) -> float:
    """Largest horizontal distance of any vertex from the z axis."""
    return float(np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1]).max()) if len(mesh.vertices) else 0.0
