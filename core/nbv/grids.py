"""2D ground grids for next-best-view planning (thesis §6.2.1): states, costmap, frontiers.

From a 3D occupancy map (`VoxelGrid`) the planner works on the ground plane:

* **fine masks** at the map resolution ``res`` (one pixel per voxel column):
  ``known`` — some voxel of the column between ``ground_z − res`` and the top of the
  robot's height band is known (observed free or occupied); ``obstacle`` — some voxel whose
  centre lies inside the height band ``[ground_z + band_lo, ground_z + band_hi]`` is
  occupied (``p > 0.5``, OctoMap's occupied). ``discovered_ratio`` is the fraction of known
  pixels inside the exploration box (the thesis' "discovered space in the ground plane").
* **ground grid** at ``RES`` (the cuboid edge, aligned with the cuboids and the statistics
  grid G): the obstacles are inflated by ``robot_radius`` (a disk at the map resolution); a
  cell is ``OBSTACLE`` when its centre pixel is inside the inflated obstacles (the robot,
  standing on the centre, would touch an obstacle), else ``FREE`` when at least
  ``known_fraction`` (default half) of its pixels are known, else ``UNKNOWN``.
* **costmap**: breadth-first search from the robot's cell over FREE cells, 8-connected, a
  constant ``step_cost`` per move (so diagonal and straight moves cost the same, as the
  thesis' BFS). Reachable free cells hold their path cost, obstacles ``COST_LETHAL``
  (+inf, the maximum), unknown cells ``COST_UNKNOWN`` (−1, a distinct value), free but
  unreachable cells NaN. The robot's own cell is treated as free.
* **frontiers**: FREE cells with at least one UNKNOWN 8-neighbour (Yamauchi's frontier
  points, thesis §2 / Fig. 2.11); unknown pockets smaller than a few cells (inside solid
  assets) can be ignored so that they do not stay frontiers for ever.

Cells are addressed by global indices ``floor(x · (1/RES))`` (the convention of
`mapqual.core.base.raytrace.cell_index`); array cell ``(i, j)`` is global ``origin + (i, j)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from mapqual.core.base.errors import ConfigError, PlanningError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.config import DEFAULT_HEIGHT_BAND

FREE, OBSTACLE, UNKNOWN = 0, 1, 2
COST_LETHAL = np.inf
COST_UNKNOWN = -1.0
_NEIGHBOURS = np.array([(1, 0), (0, 1), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1)], np.int64)


def _bad_bbox(bbox) -> ConfigError:
    return ConfigError(
        f"--bbox must be XMIN YMIN [ZMIN] XMAX YMAX [ZMAX] with max > min; got {np.ravel(bbox).tolist()!r}"
    )


def check_bbox(bbox, z_range: tuple[float, float]) -> np.ndarray:
    """The one reading of an exploration box (``--bbox``, `PlannerConfig.bbox`):
    (xmin, ymin, zmin, xmax, ymax, zmax) as floats, max > min on every axis. Four numbers
    XMIN YMIN XMAX YMAX take z from ``z_range`` (the caller's default: ground to map top,
    or to the wall height)."""
    b = np.asarray(bbox, dtype=np.float64).reshape(-1)
    if b.size == 4:
        b = np.r_[b[:2], z_range[0], b[2:], z_range[1]]
    if b.size != 6 or not np.all(np.isfinite(b)) or np.any(b[3:] <= b[:3]):
        raise _bad_bbox(bbox)
    return b


def check_bbox_xy(bbox) -> np.ndarray:
    """(xmin, ymin, xmax, ymax) of a box given as 4 or 6 numbers (`check_bbox`), max > min;
    z is not looked at (the ground grids are 2D)."""
    b = np.asarray(bbox, dtype=np.float64).reshape(-1)
    if b.size == 6:
        b = b[[0, 1, 3, 4]]
    if b.size != 4 or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
        raise _bad_bbox(bbox)
    return b


@dataclass
class GroundMasks:
    """Fine ground masks at the map resolution over pixel columns ``origin + (i, j)``."""

    res: float
    origin: np.ndarray  # (2,) int64 global voxel column index of pixel [0, 0]
    known: np.ndarray  # (nx, ny) bool
    obstacle: np.ndarray  # (nx, ny) bool

    def pixel_of(self, xy) -> np.ndarray:
        return np.floor(np.asarray(xy, dtype=np.float64) * (1.0 / self.res)).astype(np.int64) - self.origin


def ground_masks(
    grid: VoxelGrid, bbox_xy, ground_z: float = 0.0, height_band=DEFAULT_HEIGHT_BAND
) -> GroundMasks:
    """Known / obstacle pixel masks of the map over the box ``bbox_xy`` (outside the map: unknown)."""
    b = check_bbox_xy(bbox_xy)
    inv = 1.0 / grid.res
    lo = np.floor(b[:2] * inv).astype(np.int64)
    hi = np.ceil(b[2:] * inv).astype(np.int64)
    return ground_masks_pixels(grid, lo, hi, ground_z, height_band)


def ground_masks_pixels(
    grid: VoxelGrid, lo, hi, ground_z: float | np.ndarray = 0.0, height_band=DEFAULT_HEIGHT_BAND
) -> GroundMasks:
    """`ground_masks` over the global pixel columns ``[lo, hi)`` (int (2,) each). ``ground_z``
    may be an array of shape ``hi - lo``: each pixel column's own ground height (``--ground-z
    auto``, `mapqual.core.nbv.ground_height`)."""
    lo_b, hi_b = float(height_band[0]), float(height_band[1])
    if not (math.isfinite(lo_b) and math.isfinite(hi_b)) or hi_b <= lo_b:
        raise ConfigError(
            f"--height-band must be LOW HIGH (m above the ground) with HIGH > LOW; got {tuple(height_band)!r}"
        )
    res = grid.res
    lo = np.asarray(lo, np.int64).reshape(2)
    hi = np.asarray(hi, np.int64).reshape(2)
    known = np.zeros(tuple(hi - lo), bool)
    obstacle = np.zeros_like(known)
    g_lo = grid.origin_key - KEY_OFFSET
    zc = (g_lo[2] + np.arange(grid.shape[2]) + 0.5) * res
    if np.ndim(ground_z):  # a ground height per pixel column
        gz = np.asarray(ground_z, dtype=np.float64)
        a0 = np.maximum(lo, g_lo[:2])
        a1 = np.minimum(hi, g_lo[:2] + np.array(grid.shape[:2]))
        if np.all(a1 > a0):
            thr = 0.0 if grid.kind == "logodds" else 0.5
            _column_masks_local(
                grid.values,
                (a0 - g_lo[:2]).astype(np.int64),
                (a1 - g_lo[:2]).astype(np.int64),
                (a0 - lo).astype(np.int64),
                np.ascontiguousarray(zc),
                np.ascontiguousarray(gz),
                res,
                lo_b,
                hi_b,
                np.float32(thr),
                known,
                obstacle,
            )
        return GroundMasks(res, lo, known, obstacle)
    col = (zc >= ground_z - res) & (zc <= ground_z + hi_b)
    band = (zc >= ground_z + lo_b) & (zc <= ground_z + hi_b)
    a0 = np.maximum(lo, g_lo[:2])
    a1 = np.minimum(hi, g_lo[:2] + np.array(grid.shape[:2]))
    if np.all(a1 > a0) and col.any():
        thr = 0.0 if grid.kind == "logodds" else 0.5
        _column_masks(
            grid.values,
            (a0 - g_lo[:2]).astype(np.int64),
            (a1 - g_lo[:2]).astype(np.int64),
            (a0 - lo).astype(np.int64),
            col,
            band,
            np.float32(thr),
            known,
            obstacle,
        )
    return GroundMasks(res, lo, known, obstacle)


@njit(cache=True)
def _column_masks(values, s0, s1, d0, col, band, thr, known, obstacle):
    """known[d] = any known voxel in the column's ``col`` layers; obstacle[d] = any voxel > thr
    in ``band``."""
    nz = values.shape[2]
    for i in range(s0[0], s1[0]):
        for j in range(s0[1], s1[1]):
            a = i - s0[0] + d0[0]
            b = j - s0[1] + d0[1]
            kn = False
            ob = False
            for k in range(nz):
                v = values[i, j, k]
                if v != v:
                    continue
                if col[k]:
                    kn = True
                if band[k] and v > thr:
                    ob = True
            known[a, b] = kn
            obstacle[a, b] = ob


@njit(cache=True)
def _column_masks_local(values, s0, s1, d0, zc, gz, res, lo_b, hi_b, thr, known, obstacle):
    """`_column_masks` with the layers of each column from its own ground height ``gz[d]``."""
    nz = values.shape[2]
    for i in range(s0[0], s1[0]):
        for j in range(s0[1], s1[1]):
            a = i - s0[0] + d0[0]
            b = j - s0[1] + d0[1]
            g = gz[a, b]
            kn = False
            ob = False
            for k in range(nz):
                v = values[i, j, k]
                if v != v:
                    continue
                z = zc[k]
                if z >= g - res and z <= g + hi_b:
                    kn = True
                if z >= g + lo_b and z <= g + hi_b and v > thr:
                    ob = True
            known[a, b] = kn
            obstacle[a, b] = ob


def discovered_ratio(masks: GroundMasks, bbox_xy) -> float:
    """Fraction of the ground-plane pixels inside ``bbox_xy`` that are known."""
    b = check_bbox_xy(bbox_xy)
    inv = 1.0 / masks.res
    lo = np.floor(b[:2] * inv).astype(np.int64) - masks.origin
    hi = np.ceil(b[2:] * inv).astype(np.int64) - masks.origin
    lo = np.clip(lo, 0, masks.known.shape)
    hi = np.clip(hi, 0, masks.known.shape)
    sub = masks.known[lo[0] : hi[0], lo[1] : hi[1]]
    return float(sub.mean()) if sub.size else 0.0


def _disk(radius_px: float) -> np.ndarray:
    r = int(math.floor(radius_px))
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    return ii * ii + jj * jj <= radius_px * radius_px + 1e-9


@dataclass
class GroundGrid:
    """Cell states at ``cell`` (RES) over global cells ``origin + (i, j)``; see the module docstring."""

    cell: float
    origin: np.ndarray  # (2,) int64
    state: np.ndarray  # (nx, ny) uint8: FREE, OBSTACLE, UNKNOWN
    known_fraction: np.ndarray  # (nx, ny) float32
    masks: GroundMasks | None = None
    parameters: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(int(s) for s in self.state.shape)  # type: ignore[return-value]

    def cell_of(self, xy) -> np.ndarray:
        """Array indices (i, j) (may be outside) of the cells holding points ``xy`` (..., 2)."""
        return np.floor(np.asarray(xy, dtype=np.float64) * (1.0 / self.cell)).astype(np.int64) - self.origin

    def centre(self, ij) -> np.ndarray:
        """Metric centres of array cells ``ij`` (..., 2)."""
        return (np.asarray(ij, dtype=np.float64) + self.origin + 0.5) * self.cell

    def inside(self, ij) -> np.ndarray:
        ij = np.asarray(ij)
        return np.all((ij >= 0) & (ij < np.array(self.shape)), axis=-1)

    def extent(self) -> tuple[float, float, float, float]:
        lo = self.origin * self.cell
        hi = (self.origin + np.array(self.shape)) * self.cell
        return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def ground_grid(
    grid: VoxelGrid,
    bbox_xy,
    cell: float = 1.0,
    robot_radius: float = 0.5,
    height_band=DEFAULT_HEIGHT_BAND,
    ground_z=0.0,
    known_fraction: float = 0.5,
) -> GroundGrid:
    """The ground grid at ``cell`` over the RES-aligned cover of ``bbox_xy`` (module docstring);
    ``ground_z`` one plane's height, or a `GroundHeights` (a height per cell, ``--ground-z auto``)."""
    b = check_bbox_xy(bbox_xy)
    cell = float(cell)
    n = cell / grid.res
    if not math.isfinite(n) or abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ConfigError(f"--cuboid {cell} m must be an integer multiple of the map resolution {grid.res} m")
    n = int(round(n))
    if not (math.isfinite(robot_radius) and robot_radius >= 0):
        raise ConfigError(f"--robot-radius must be >= 0 m; got {robot_radius!r}")
    if not 0.0 < known_fraction <= 1.0:
        raise ConfigError(f"known fraction must be in (0, 1]; got {known_fraction!r}")
    c_lo = np.floor(b[:2] / cell + 1e-9).astype(np.int64)
    c_hi = np.ceil(b[2:] / cell - 1e-9).astype(np.int64)
    shape = tuple(int(s) for s in c_hi - c_lo)
    heights = ground_z if hasattr(ground_z, "pixels") else None  # a GroundHeights
    gz = heights.pixels(c_lo, shape, n) if heights is not None else ground_z
    masks = ground_masks_pixels(grid, c_lo * n, c_hi * n, gz, height_band)
    disk = np.argwhere(_disk(robot_radius / grid.res)) - int(math.floor(robot_radius / grid.res))
    kn = masks.known[: shape[0] * n, : shape[1] * n].reshape(shape[0], n, shape[1], n)
    frac = kn.mean(axis=(1, 3)).astype(np.float32)
    obst = np.zeros(shape, bool)
    # the pixel holding the cell centre is n // 2 pixels in (floor of n/2)
    _centre_obstacles(masks.obstacle, n, n // 2, disk.astype(np.int64), obst)
    state = np.full(shape, UNKNOWN, np.uint8)
    state[frac >= known_fraction - 1e-9] = FREE
    state[obst] = OBSTACLE
    params = {
        "cell": cell,
        "robot_radius": float(robot_radius),
        "height_band": [float(h) for h in height_band],
        "ground_z": "auto" if heights is not None else float(ground_z),
        "known_fraction": float(known_fraction),
    }
    return GroundGrid(cell, c_lo, state, frac, masks, params)


@njit(cache=True)
def _centre_obstacles(obstacle, n, c, disk, out):
    """out[i, j] = an obstacle pixel within the disk around the centre pixel of cell (i, j)."""
    nx, ny = obstacle.shape
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            pi = i * n + c
            pj = j * n + c
            for k in range(disk.shape[0]):
                a = pi + disk[k, 0]
                b = pj + disk[k, 1]
                if a >= 0 and b >= 0 and a < nx and b < ny and obstacle[a, b]:
                    out[i, j] = True
                    break


# ---------------------------------------------------------------------------- costmap
@njit(cache=True)
def _bfs(state, si, sj, step_cost, neighbours, cost, parent):
    nx, ny = state.shape
    queue = np.empty(nx * ny, np.int64)
    head = 0
    tail = 0
    cost[si, sj] = 0.0
    parent[si, sj] = -1
    queue[tail] = si * ny + sj
    tail += 1
    while head < tail:
        f = queue[head]
        head += 1
        i = f // ny
        j = f % ny
        c = cost[i, j] + step_cost
        for k in range(neighbours.shape[0]):
            a = i + neighbours[k, 0]
            b = j + neighbours[k, 1]
            if a < 0 or b < 0 or a >= nx or b >= ny:
                continue
            if state[a, b] != 0 or cost[a, b] == cost[a, b]:  # not free, or already reached (not NaN)
                continue
            cost[a, b] = c
            parent[a, b] = f
            queue[tail] = a * ny + b
            tail += 1


@dataclass
class Costmap:
    """BFS path costs over a `GroundGrid` from ``start`` (array cell); see the module docstring."""

    cost: np.ndarray  # (nx, ny) float64
    parent: np.ndarray  # (nx, ny) int64 flat index of the previous cell, -1 at the start / unreached
    start: tuple[int, int]
    step_cost: float

    @property
    def reachable(self) -> np.ndarray:
        """Free cells reached by the search (the start included)."""
        c = self.cost
        return np.isfinite(c) & (c >= 0)

    def path(self, ij) -> np.ndarray:
        """Cells (K, 2) of the BFS path from the start to ``ij`` (start first)."""
        i, j = int(ij[0]), int(ij[1])
        if not self.reachable[i, j]:
            raise PlanningError(f"cell {(i, j)} is not reachable from the robot's cell {self.start}")
        ny = self.cost.shape[1]
        out = [(i, j)]
        f = int(self.parent[i, j])
        while f >= 0:
            out.append((f // ny, f % ny))
            f = int(self.parent[f // ny, f % ny])
        return np.array(out[::-1], np.int64)

    def path_length(self, ij, cell: float) -> float:
        """Metric length of the BFS path (straight steps ``cell``, diagonal ``cell·√2``)."""
        p = self.path(ij)
        if len(p) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() * cell)


def costmap_bfs(ground: GroundGrid, start_ij, step_cost: float = 1.0) -> Costmap:
    """Breadth-first costmap from the array cell ``start_ij`` (treated as free)."""
    if not (math.isfinite(step_cost) and step_cost > 0):
        raise ConfigError(f"--step-cost must be a positive number; got {step_cost!r}")
    si, sj = int(start_ij[0]), int(start_ij[1])
    if not ground.inside((si, sj)):
        x0, x1, y0, y1 = ground.extent()
        raise PlanningError(
            f"the robot's position (ground-grid cell index {(si, sj)}) is outside the ground grid, which "
            f"spans x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m"
        )
    state = ground.state.copy()
    state[si, sj] = FREE
    cost = np.full(state.shape, np.nan)
    parent = np.full(state.shape, -1, np.int64)
    _bfs(state, si, sj, float(step_cost), _NEIGHBOURS, cost, parent)
    cost[ground.state == OBSTACLE] = COST_LETHAL
    cost[ground.state == UNKNOWN] = COST_UNKNOWN
    cost[si, sj] = 0.0
    return Costmap(cost, parent, (si, sj), float(step_cost))


def all_neighbours_free(state: np.ndarray) -> np.ndarray:
    """Cells whose 8 neighbours are all FREE (cells on the grid border never qualify)."""
    free = state == FREE
    out = np.zeros_like(free)
    inner = free[1:-1, 1:-1].copy()
    for di, dj in _NEIGHBOURS:
        inner &= free[1 + di : free.shape[0] - 1 + di, 1 + dj : free.shape[1] - 1 + dj]
    out[1:-1, 1:-1] = inner
    return out


def frontier_cells(state: np.ndarray, min_unknown_cells: int = 1) -> np.ndarray:
    """FREE cells with at least one UNKNOWN 8-neighbour (the grid border does not count as unknown).

    Only unknown regions (8-connected) of at least ``min_unknown_cells`` cells count: smaller
    pockets — the inside of a solid asset, a shadow no view reveals — would otherwise stay
    frontiers for ever and trap the frontier baselines.
    """
    unknown = state == UNKNOWN
    if min_unknown_cells > 1 and unknown.any():
        from scipy.ndimage import label

        lab, n = label(unknown, structure=np.ones((3, 3), bool))
        sizes = np.bincount(lab.ravel(), minlength=n + 1)
        big = sizes >= int(min_unknown_cells)
        big[0] = False
        unknown = big[lab]
    unk = np.pad(unknown, 1, constant_values=False)
    near = np.zeros(state.shape, bool)
    nx, ny = state.shape
    for di, dj in _NEIGHBOURS:
        near |= unk[1 + di : nx + 1 + di, 1 + dj : ny + 1 + dj]
    return (state == FREE) & near


def inside_margin(ground: GroundGrid, bbox_xy, margin: float = 1.0) -> np.ndarray:
    """Cells whose centre lies at least ``margin`` inside ``bbox_xy``."""
    b = check_bbox_xy(bbox_xy)
    ii, jj = np.meshgrid(np.arange(ground.shape[0]), np.arange(ground.shape[1]), indexing="ij")
    c = ground.centre(np.stack([ii, jj], axis=-1))
    return (
        (c[..., 0] >= b[0] + margin)
        & (c[..., 0] <= b[2] - margin)
        & (c[..., 1] >= b[1] + margin)
        & (c[..., 1] <= b[3] - margin)
    )
