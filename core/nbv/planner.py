"""Next-best-view selection from viewpoint statistics (thesis §6.2).

`NBVPlanner.plan(grid, stats, pose)` makes one decision — or ``steps`` greedy decisions,
each assuming the expected observations of the previous goals:

1. ground grid and BFS costmap from the robot's cell (`mapqual.core.nbv.grids`);
2. candidates ``T``: reachable free cells within ``search_range`` of the robot (cell
   centre distance), not the robot's cell, all 8 neighbours free, centre at least
   ``margin`` (1 m) inside the exploration box; ``cost = path cost / (step_cost ·
   search_range / RES)`` — the path cost in units of "one search range", so α means the
   same at every step and in every world;
3. visible cuboids per candidate (`mapqual.core.nbv.visibility`);
4. predicted statistics Ĝ: one more observation of every visible cuboid from T
   (`mapqual.core.stats.grid.predicted_statistics`), for ``n_Ω`` also every sector swept
   by the move R → T as seen from the cuboid (shorter arc, `swept_sector_mask`);
5. gain per cuboid, the surprisal of eq. 6.1 (`surprisal_gain`), ``E[I]`` = MEAN over the
   visible cuboids (eq. 6.2; 0 when none is visible); with ``gain="path"`` (beyond the
   thesis, `mapqual.core.nbv.paths`) steps 3–5 take every sweep along the candidate's BFS path
   too: the union of their visible cuboids, each counted once, with all their observations in Ĝ;
6. utility ``E[I] − α·cost`` and NBV = argmax (eq. 6.3–6.4); when all gains lie within
   5 % of each other (``max − min ≤ 0.05·max``, all-zero included) a random candidate
   is chosen instead (seeded), as the reference code does.

Policies (one class each in `mapqual.core.nbv.policies`, looked up in its `POLICIES`; the
planner asks it for the goal kind, the gains and the choice): ``nobs``, ``rmin``, ``nomega``,
``sigma`` (one statistic each), ``quality``
(gain = predicted improvement of normalised quality from a trained `QualityPredictor`
bundle using its features; unobserved cuboids count as the worst quality 1; a cuboid
uses the ``occ`` model when the current map holds an occupied voxel in it, else
``empty``), and the baselines ``random-frontier`` (uniform over reachable frontier
cells), ``closest-frontier`` (smallest PATH cost; ties by Euclidean distance, then cell
order) — frontiers of unknown regions smaller than ``min_unknown_area`` (6 m²) are ignored,
they are the inside of solid assets that no view reveals — and ``random-free`` (uniform over
the candidates of step 2). Frontier goals obey the margin but not the search range. When a
policy has no goal of its own kind, the decision falls back to a random candidate (``reason``
says so); no candidate at all is a `PlanningError`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mapqual.core.base.errors import ConfigError, PlanningError
from mapqual.core.base.grid import VoxelGrid
from mapqual.core.nbv.config import DEFAULT_ALPHA, PlannerConfig  # noqa: F401 (DEFAULT_ALPHA: re-exported)
from mapqual.core.nbv.grids import (
    GroundGrid,
    all_neighbours_free,
    check_bbox,
    costmap_bfs,
    frontier_cells,
    ground_grid,
    inside_margin,
)
from mapqual.core.nbv.paths import merge_path_views, path_viewpoints, popcount
from mapqual.core.nbv.policies import (  # noqa: F401 (S0_FLOOR, surprisal_gain, ...: re-exported)
    BASELINES,
    POLICIES,
    S0_FLOOR,
    STAT_POLICIES,
    UNIFORM_TOLERANCE,
    Decision,
    ScoreContext,
    Visible,
    surprisal_gain,
)
from mapqual.core.nbv.visibility import (
    blocking_mask,
    offset_stencil,
    visible_cuboids,
)
from mapqual.core.stats.grid import (
    MASK,
    N_OBS,
    R_MIN,
    RECORD,
    UX,
    UZ,
    StatsGrid,
    add_observation,
    predicted_statistics,
    swept_sector_mask,
)


@dataclass
class PlanStep:
    """One decision: the goal, its scores, and the table of every candidate considered."""

    step: int
    start: tuple[float, float, float]  # x, y, yaw of the robot
    goal: tuple[float, float, float]  # x, y, yaw (heading of the move)
    goal_cell: tuple[int, int]  # global ground cell
    gain: float
    cost: float
    utility: float
    path_cost: float
    path_length: float
    n_visible: int
    random_choice: bool
    reason: str
    candidates: dict  # columns x, y, ix, iy, path_cost, cost, gain, utility, n_visible, chosen
    costmap: object
    seconds: float = 0.0
    visible_cells: np.ndarray | None = None  # (M, 3) global cuboids the gain counted (path gain: the union)
    goal_visible_cells: np.ndarray | None = None  # path gain: those the goal alone is predicted to see
    ground_z: float | None = None  # the ground height at the goal (``--ground-z auto``; else the plane's)

    def row(self) -> dict:
        extra = {} if self.ground_z is None else {"ground_z": self.ground_z}
        return extra | {
            "step": self.step,
            "x": self.goal[0],
            "y": self.goal[1],
            "yaw": self.goal[2],
            "gain": self.gain,
            "cost": self.cost,
            "utility": self.utility,
            "path_cost": self.path_cost,
            "path_length": self.path_length,
            "n_candidates": int(len(self.candidates["x"])),
            "n_visible": self.n_visible,
            "random_choice": self.random_choice,
            "reason": self.reason,
            "decision_seconds": self.seconds,
        }


@dataclass
class Plan:
    steps: list[PlanStep]
    ground: GroundGrid
    parameters: dict
    seconds: float


class NBVPlanner:
    """Greedy next-best-view planner (see the module docstring)."""

    def __init__(self, config: PlannerConfig | None = None, model=None) -> None:
        self.config = config or PlannerConfig()
        self.config.check()
        self.model = model
        if self.policy.needs_predictor and model is None:
            raise ConfigError(
                f"--policy {self.policy.name} needs --model (a model file from train-predictor)"
            )
        groups = getattr(model, "groups", None)  # a loaded model file (formats: PredictorBundle)
        if self.policy.needs_predictor and isinstance(groups, dict):
            # here, not at the first quality step: the model file's own message names
            # predict-quality's --group, and a study would fail after it started
            group = self.config.model_group
            where = f"--model {getattr(model, 'path', '<model>')}"
            if group is None and len(groups) != 1:
                raise ConfigError(
                    f"{where}: the model has groups {sorted(groups)}; choose one with {{parameter}}",
                    parameter="model_group",
                )
            if group is not None and group not in groups:
                raise ConfigError(
                    f"{where}: no group {group!r} in the model for {{parameter}}; groups: {sorted(groups)}",
                    parameter="model_group",
                )

    @property
    def policy(self):
        """The config's policy (`mapqual.core.nbv.policies.POLICIES`)."""
        return POLICIES[self.config.policy]

    # ------------------------------------------------------------------ geometry
    def _box(self, grid: VoxelGrid, stats: StatsGrid, heights=None) -> np.ndarray:
        """The exploration box: ``bbox`` (four numbers: z from the ground to the map's top), by
        default the map's box from the ground plane (``ground_z``, not z = 0: a sensor-origin
        frame such as KITTI's has its ground at -1.73 m) up; with ``heights`` (a ground height
        per cell) from the lowest of them."""
        ground_z, top = float(self.config.sensor.ground_z), float(grid.bbox_max[2])
        if heights is not None:
            ground_z = float(np.min(heights.z))
        if self.config.bbox is not None:
            return check_bbox(self.config.bbox, (ground_z, top))
        if top <= ground_z:
            raise ConfigError(
                f"--ground-z {ground_z:g} m is at or above the map's top (z {float(grid.bbox_min[2]):g}.."
                f"{top:g} m): give the ground height of the map's frame"
            )
        return np.r_[grid.bbox_min[:2], ground_z, grid.bbox_max]

    def plan(
        self,
        grid: VoxelGrid,
        stats: StatsGrid,
        pose,
        steps: int = 1,
        rng: np.random.Generator | None = None,
        ground: GroundGrid | None = None,
        exclude: np.ndarray | None = None,
        heights=None,
    ) -> Plan:
        """``steps`` greedy decisions from ``pose`` = (x, y, yaw); ``stats`` is not modified.

        ``exclude`` (optional, (K, 3) global cuboid cells) are left out of every visible set —
        the exploration loop passes the cuboids that a scan from a viewpoint predicted to
        see them did not observe (``--skip-missed``). ``heights`` (a
        `mapqual.core.nbv.ground_height.GroundHeights`, ``--ground-z auto``): the ground height
        per cell instead of the plane ``sensor.ground_z``, for the default box's bottom, the
        ground grid's height band and each candidate's lidar height (ground + mount height).
        """
        t0 = time.perf_counter()
        cfg = self.config
        if int(steps) != steps or steps < 1:
            raise ConfigError(f"{{parameter}} must be a positive integer; got {steps!r}", parameter="steps")
        pose = tuple(float(v) for v in pose)
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ConfigError(
                f"{{parameter}} must be three finite numbers x y yaw; got {pose!r}", parameter="pose"
            )
        rng = rng if rng is not None else np.random.default_rng(0)
        box = self._box(grid, stats, heights)
        C = stats.cuboid
        if ground is None:
            gz = heights if heights is not None else cfg.sensor.ground_z
            ground = ground_grid(grid, box[[0, 1, 3, 4]], C, cfg.robot_radius, cfg.height_band, gz)
        geom = cfg.sensor
        iz_lo = int(math.floor((box[2] - stats.z_offset) / C + 1e-9))
        iz_hi = int(math.ceil((box[5] - stats.z_offset) / C - 1e-9)) - 1
        cell_box = np.r_[
            ground.origin[0],
            ground.origin[0] + ground.shape[0] - 1,
            ground.origin[1],
            ground.origin[1] + ground.shape[1] - 1,
            iz_lo,
            iz_hi,
        ]
        policy = self.policy
        needs_gain = policy.needs_stats
        G = None
        blocking = stencil = occ_cuboids = None
        if needs_gain:
            G = stats.reframe(
                np.array([cell_box[0], cell_box[2], iz_lo]),
                (ground.shape[0], ground.shape[1], iz_hi - iz_lo + 1),
            )
            self._excluded = np.zeros(int(np.prod(G.shape)), bool)
            if exclude is not None and len(exclude):
                flat, inside = G.local(np.asarray(exclude, dtype=np.int64).reshape(-1, 3))
                self._excluded[flat[inside]] = True
            blocking = blocking_mask(grid, cfg.visibility_threshold)
            stencil = offset_stencil(geom, C, stats.z_offset, (iz_lo, iz_hi))
            if policy.needs_occupied:
                occ_cuboids = _occupied_cuboids(grid, G)
        stencils: dict = {}  # lidar height -> its stencil (``heights``)
        margin_ok = inside_margin(ground, box[[0, 1, 3, 4]], cfg.margin)
        base_cand = all_neighbours_free(ground.state) & margin_ok
        frontier = (
            frontier_cells(ground.state, int(math.ceil(cfg.min_unknown_area / (C * C) - 1e-9))) & margin_ok
        )
        out: list[PlanStep] = []
        centres = ground.centre(np.argwhere(np.ones(ground.shape, bool))).reshape(ground.shape + (2,))
        x, y, yaw = pose
        for k in range(int(steps)):
            ts = time.perf_counter()
            start = ground.cell_of((x, y))
            cm = costmap_bfs(ground, start, cfg.step_cost)
            reach = cm.reachable
            dist = np.hypot(centres[..., 0] - x, centres[..., 1] - y)
            not_robot = np.ones(ground.shape, bool)
            not_robot[start[0], start[1]] = False
            cand_mask = base_cand & reach & (dist <= cfg.search_range) & not_robot
            pool = frontier & reach & not_robot if policy.goals == "frontier" else cand_mask
            reason = None
            if not pool.any():
                reason = f"no {policy.goals}: random candidate"
                pool = cand_mask
                if not pool.any():
                    raise PlanningError(
                        f"no NBV candidate around ({x:.2f}, {y:.2f}): no reachable free cell within "
                        f"--search-range {cfg.search_range:g} m with all 8 neighbours free, {cfg.margin:g} m "
                        "inside the box"
                    )
            ij = np.argwhere(pool)
            pc = cm.cost[ij[:, 0], ij[:, 1]]
            cost = pc / (cfg.step_cost * cfg.search_range / C)
            cells = ij + ground.origin
            gain = np.full(len(ij), np.nan)
            nvis = np.zeros(len(ij), np.int64)
            vis_sets = None
            lidar_z = None if heights is None else heights.at(cells) + geom.mount_height
            path_state = None
            if needs_gain and reason is None and cfg.gain == "path":
                assert G is not None and blocking is not None  # set above when a gain is needed
                gain, nvis, vis_sets, path_state = self._path_gains(
                    G, ground, cm, ij, cells, (x, y), blocking, grid.res, cell_box, stencil, occ_cuboids,
                    heights, stencils,
                )  # fmt: skip
            elif needs_gain and reason is None:
                assert G is not None and blocking is not None  # set above when a gain is needed
                if heights is None:
                    _, vis = visible_cuboids(
                        blocking, grid.res, cells, geom, C, stats.z_offset, cell_box, stencil
                    )
                    step_stencil = stencil
                else:  # each candidate's lidar at its own ground + mount height
                    step_stencil, vis = _visible_at_heights(
                        blocking, grid.res, cells, geom, C, stats.z_offset, cell_box, lidar_z, stencils
                    )
                gain, nvis, vis_sets = self._gains(G, cells, vis, step_stencil, (x, y), occ_cuboids, lidar_z)
            util = gain - cfg.alpha * cost
            decision = Decision(gain, util, pc, dist[ij[:, 0], ij[:, 1]], rng)
            if reason is not None:  # no goal of the policy's kind
                pick, random_choice, reason = decision.random(reason)
            else:
                pick, random_choice, reason = policy.choose(decision)
            gx, gy = ground.centre(ij[pick])
            heading = math.atan2(gy - y, gx - x) if (gx, gy) != (x, y) else yaw
            chosen = np.zeros(len(ij), bool)
            chosen[pick] = True
            table = {
                "x": ground.centre(ij)[:, 0],
                "y": ground.centre(ij)[:, 1],
                "ix": cells[:, 0],
                "iy": cells[:, 1],
                "path_cost": pc,
                "cost": cost,
                "gain": gain,
                "utility": util,
                "n_visible": nvis,
                "chosen": chosen,
            }
            if lidar_z is not None:
                table["ground_z"] = lidar_z - geom.mount_height
            step = PlanStep(
                k,
                (x, y, yaw),
                (float(gx), float(gy), float(heading)),
                (int(cells[pick, 0]), int(cells[pick, 1])),
                float(gain[pick]),
                float(cost[pick]),
                float(util[pick]),
                float(pc[pick]),
                cm.path_length(ij[pick], C),
                int(nvis[pick]),
                random_choice,
                reason,
                table,
                cm,
                visible_cells=None if vis_sets is None else vis_sets[pick],
                ground_z=None if lidar_z is None else float(lidar_z[pick] - geom.mount_height),
                goal_visible_cells=None if path_state is None else path_state.goal_sets[pick],
            )
            if path_state is not None and k + 1 < steps:
                path_state.apply(G, pick)
            elif G is not None and k + 1 < steps and vis_sets is not None:
                goal_z = None if lidar_z is None else float(lidar_z[pick])
                self._apply_expected(G, vis_sets[pick], (gx, gy), (x, y), goal_z)
            step.seconds = time.perf_counter() - ts
            out.append(step)
            x, y, yaw = float(gx), float(gy), float(heading)
        params = {"planner": cfg.as_dict(), "bbox": box.tolist(), "steps": int(steps)}
        if heights is not None:
            params["ground"] = heights.summary()
        return Plan(out, ground, params, time.perf_counter() - t0)

    # ------------------------------------------------------------------ gains
    def _gains(self, G: StatsGrid, cells, vis, stencil, robot_xy, occ_cuboids, lidar_z=None):
        """The policy's gain per candidate (`Policy.score`) from each candidate's visible
        cuboids (less the excluded ones) and their predicted statistics; also the counts and sets.
        ``lidar_z``: each candidate's lidar height (default: the plane's ``sensor_z``)."""
        cfg = self.config
        geom = cfg.sensor
        n_obs_all = G.acc.reshape(-1, RECORD)[:, 0]
        nvis = np.zeros(len(cells), np.int64)
        sets, visible = [], []
        for k in range(len(cells)):
            target = np.column_stack([cells[k] + stencil[vis[k], :2], stencil[vis[k], 2]])
            if self._excluded.any():
                fl, ins = G.local(target)
                target = target[~(ins & self._excluded[fl])]
            sets.append(target)
            nvis[k] = len(target)
            if not len(target):
                continue
            sz = geom.sensor_z if lidar_z is None else float(lidar_z[k])
            origin = np.array([(cells[k, 0] + 0.5) * G.cuboid, (cells[k, 1] + 0.5) * G.cuboid, sz])
            extra = None
            if self.policy.swept_sectors:
                extra = swept_sector_mask(G.centre(target), robot_xy, origin[:2], G.sectors)
            pred = predicted_statistics(G, target, origin, extra)
            flat, inside = G.local(target)
            visible.append(Visible(k, target, flat, inside & (n_obs_all[flat] > 0), pred))
        ctx = ScoreContext(G, geom.sensor_range, occ_cuboids, self.model, cfg.model_group)
        return self.policy.score(visible, len(cells), ctx), nvis, sets

    def _path_gains(
        self, G, ground, cm, ij, cells, robot_xy, blocking, res, cell_box, stencil, occ, heights, stencils
    ):  # fmt: skip
        """The path gain per candidate (``gain="path"``, `mapqual.core.nbv.paths`): its cuboids
        are the union over the sweeps along its costmap path and at the goal, their predicted
        statistics add every one of those observations. Returns ``(gains, counts, union sets,
        _PathState)``."""
        cfg = self.config
        geom = cfg.sensor
        C = G.cuboid
        spacing = cfg.speed * cfg.sweep_period
        vp_cells, ptr, vp, mult, goal = path_viewpoints(ground, cm, ij, robot_xy, spacing)
        if heights is None:
            st = stencil
            _, vis = visible_cuboids(blocking, res, vp_cells, geom, C, G.z_offset, cell_box, st)
            vp_z = np.full(len(vp_cells), geom.sensor_z)
        else:  # each viewpoint's lidar at its own ground + mount height
            vp_z = heights.at(vp_cells) + geom.mount_height
            st, vis = _visible_at_heights(
                blocking, res, vp_cells, geom, C, G.z_offset, cell_box, vp_z, stencils
            )
        m = merge_path_views(vis, st, vp_cells, vp_z, ptr, vp, mult, goal, cell_box, G, self._excluded)
        rec = G.acc.reshape(-1, RECORD)
        f = m["flat"]
        n_now = rec[f, N_OBS]
        n_hat = n_now + m["n_add"]
        mask = rec.view(np.uint64)[f, MASK] | m["mask"]
        if self.policy.swept_sectors and m["goal"].any():  # the move R -> T, as the point gain
            g = m["goal"]
            end = (cells[m["owner"][g]] + 0.5) * C
            mask[g] |= swept_sector_mask(G.centre(m["cells"][g]), robot_xy, (end[:, 0], end[:, 1]), G.sectors)
        su = rec[f, UX : UZ + 1] + m["su"]
        with np.errstate(invalid="ignore", divide="ignore"):
            sig = np.where(n_hat > 1, 1.0 - np.linalg.norm(su, axis=1) / n_hat, 0.0)
        pred_all = {
            "n_obs": n_hat,
            "r_min": np.minimum(rec[f, R_MIN], m["r_min"]),
            "n_omega": popcount(mask),
            "sigma_theta": np.clip(sig, 0.0, 1.0),
            "inside": np.ones(len(f), bool),
        }
        observed = n_now > 0
        bounds = np.r_[0, np.cumsum(m["counts"])]
        visible, sets, goal_sets = [], [], []
        for k in range(len(cells)):
            a, b = int(bounds[k]), int(bounds[k + 1])
            target = m["cells"][a:b]
            sets.append(target)
            goal_sets.append(target[m["goal"][a:b]])
            if b > a:
                pred = {name: v[a:b] for name, v in pred_all.items()}
                visible.append(Visible(k, target, f[a:b], observed[a:b], pred))
        ctx = ScoreContext(G, geom.sensor_range, occ, self.model, cfg.model_group)
        gains = self.policy.score(visible, len(cells), ctx)
        state = _PathState(bounds, f, pred_all, su, mask, goal_sets)
        return gains, m["counts"].copy(), sets, state

    def _apply_expected(self, G: StatsGrid, target: np.ndarray, goal_xy, robot_xy, goal_z=None) -> None:
        """The predicted state: one observation of ``target`` from the goal (its lidar at
        ``goal_z``, default the plane's), plus the swept sectors."""
        if not len(target):
            return
        z = self.config.sensor.sensor_z if goal_z is None else goal_z
        origin = np.array([goal_xy[0], goal_xy[1], z])
        add_observation(G, target, origin)
        flat, inside = G.local(target)
        swept = swept_sector_mask(G.centre(target), robot_xy, goal_xy, G.sectors)
        bits = G.acc.reshape(-1, RECORD).view(np.uint64)
        bits[flat[inside], 7] |= swept[inside]


@dataclass
class _PathState:
    """The path gain's predicted statistics of every (candidate, cuboid) pair, to make the chosen
    candidate's the predicted state of the next greedy step."""

    bounds: np.ndarray
    flat: np.ndarray
    pred: dict
    su: np.ndarray  # the predicted Σu (N, 3)
    mask: np.ndarray
    goal_sets: list

    def apply(self, G: StatsGrid, k: int) -> None:
        """Candidate ``k``'s path observed: its cuboids take their predicted n_obs, r_min, Σu
        and sectors (r_sum and r_max, which no gain reads, keep their values)."""
        a, b = int(self.bounds[k]), int(self.bounds[k + 1])
        f = self.flat[a:b]
        rec = G.acc.reshape(-1, RECORD)
        rec[f, N_OBS] = self.pred["n_obs"][a:b]
        rec[f, R_MIN] = self.pred["r_min"][a:b]
        rec[f, UX : UZ + 1] = self.su[a:b]
        rec.view(np.uint64)[f, MASK] = self.mask[a:b]


def _visible_at_heights(blocking, res, cells, geom, cuboid, z_offset, cell_box, lidar_z, stencils):
    """`visible_cuboids` for candidates whose lidars sit at their own heights ``lidar_z``: one
    call per distinct height (its stencil cached in ``stencils``), the results on the union of
    the stencils. Returns ``(union stencil (M, 3), visible (K, M) bool)``."""
    from dataclasses import replace

    key = np.round(np.asarray(lidar_z, dtype=np.float64), 9)
    groups = {}
    for h in np.unique(key):
        g = replace(geom, ground_z=float(h) - geom.mount_height)
        if h not in stencils:
            stencils[h] = offset_stencil(g, cuboid, z_offset, (cell_box[4], cell_box[5]))
        groups[h] = g
    union = np.unique(np.concatenate([stencils[h] for h in groups] + [np.zeros((0, 3), np.int64)]), axis=0)
    vis = np.zeros((len(cells), len(union)), bool)
    for h, g in groups.items():
        rows = np.flatnonzero(key == h)
        st = stencils[h]
        if not len(st):
            continue
        _, v = visible_cuboids(blocking, res, cells[rows], g, cuboid, z_offset, cell_box, st)
        cols = _rows_in(union, st)
        vis[np.ix_(rows, cols)] = v
    return union, vis


def _rows_in(union: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Index in ``union`` (unique rows) of each row of ``rows``."""
    where = {tuple(r): i for i, r in enumerate(union.tolist())}
    return np.array([where[tuple(r)] for r in rows.tolist()], dtype=np.int64)


def _occupied_cuboids(grid: VoxelGrid, G: StatsGrid) -> np.ndarray:
    """Flat (over G's block) mask of cuboids holding an occupied voxel (p > 0.5) of the map."""
    occ = grid.occupied(0.5)
    idx = np.argwhere(occ)
    out = np.zeros(int(np.prod(G.shape)), bool)
    if len(idx):
        centres = grid.centers(idx)
        flat, inside = G.local(G.cell_of(centres))
        out[flat[inside]] = True
    return out
