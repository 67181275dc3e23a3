"""The closed exploration loop of the thesis' NBV experiments (TELEPORT, §6.3.1).

`run_exploration(world, config)`: from a start pose (given, or a seeded random free pose),
repeat — ``scans_per_stop`` sweeps of the in-process simulator at the current pose
(`mapqual.core.sim.lidar`, range noise of Table 3.1 and localisation noise of Table 3.2 on
the mapping pose), insert them in the occupancy map (`OccupancyMapper`) and the
viewpoint statistics (`ViewpointStats`), measure the discovered ratio of the ground plane
and Q against the world's reference grid (`mapqual.core.nbv.map_quality`), choose the
next goal (`NBVPlanner`) and teleport there — until the discovered ratio reaches
``discovered`` (0.7) or ``max_goals`` (100) goals were reached, or no goal is left.

``motion="drive"`` (the thesis' NAVIGATION experiments) drives instead: along the decision's
BFS path (`mapqual.core.nbv.paths.path_waypoints`) at ``speed``, one sweep every
``sweep_every`` sensor periods on the way (`paths.sample_along`, at rest during each sweep,
heading along the segment), each inserted in the map and the statistics like a stop's; the
stop's sweeps start at the first sensor tick after the arrival. Every sweep's stamp lies on
the sensor clock (``start + tick · period``); in a teleport run the ticks are the sweeps.

Seeds follow the simulator: the range noise and the localisation noise come from the same
streams as `mapqual simulate` (``SeedSequence([seed, 31337, 1|2])``, one draw per sweep
in order), so replaying the visited poses of a teleport run with ``mapqual simulate
--experiment stops goals.txt --seed S`` reproduces the same scans; the start pose and the
planner's random choices use streams 10 and 11 of the same seed.

One row per stop (the table of `ExplorationResult.table`): the stop and the pose scanned,
the discovered ratio and Q after its scans, then the decision taken there — goal, gain,
cost, utility, path length (BFS path, m), number of candidates, whether it was a random
choice and why, decision time — the travelled distance so far (drive: the driven length),
``path_sweeps`` (sweeps on the way to the stop) and ``time`` (s on the sensor clock at the
stop's first sweep). Q's columns: ``Q``, ``Q_occ``, ``Q_empty``, ``Q_observed`` (over the
observed cuboids only), ``observed_fraction``, ``observed_cuboids`` and the raw terms of
`map_quality.TERM_COLUMNS`; Q's cuboids tile from ``z_offset`` (default one voxel above the
ground; the statistics grid keeps z = 0), and with ``q_norm="thesis"`` Q is min–max
normalised over the run's steps once the run ends (`map_quality.normalise_table`; a study
renormalises over all its runs).

The map is read through a fixed dense view of the exploration box that is refilled from
the mapper's blocks (known voxels never become unknown, so no clearing is needed), and Q
can be evaluated every ``q_stride`` stops (always at the last one).

``skip_missed`` (on by default; beyond the thesis' text): after the scans at a goal, the
cuboids the planner predicted visible from it but that received no observation while their
line of sight stays clear in the updated map (`hidden_after_scan`) — sky above the crowns
returns no echo, so no ray ever crosses it — are left out of later visible sets (with a
drive, those predicted only from the path are left out without that check); without it
(``False``, the thesis' literal gain) the statistics policies keep chasing such unobservable
cuboids (a cuboid never observed weighs log(1/1e−3) ≈ 6.9 in the mean gain, each candidate
sees about the same ring of them) and can oscillate between two neighbouring goals for ever
(docs/nbv.md).

Before anything is allocated, `check_dense_grids` refuses a ``res`` too fine for the box: the
reference, Q's ground truth and the map view are dense over the exploration box (with a
cuboid of margin), at least `DENSE_BYTES_PER_VOXEL` bytes per voxel, which must fit in the
memory left (``/proc/meminfo`` and a cgroup limit, as the mapper's block pools), and the box
must lie within OctoMap's keys (±32768 voxels of ``res`` around the origin).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapqual.core.base.errors import ConfigError, PlanningError
from mapqual.core.base.grid import VoxelGrid
from mapqual.core.mapping.mapper import OccupancyMapper
from mapqual.core.nbv.config import ExploreConfig
from mapqual.core.nbv.grids import check_bbox, discovered_ratio, ground_grid
from mapqual.core.nbv.map_quality import MapQuality, normalise_table, quality_cells, term_columns
from mapqual.core.nbv.paths import path_length, path_waypoints, sample_along
from mapqual.core.nbv.planner import NBVPlanner, PlannerConfig
from mapqual.core.nbv.visibility import SensorGeometry
from mapqual.core.stats.viewpoint_stats import ViewpointStats

GROUND_PAD_VOXELS = 2  # map voxel layers kept below the first cuboid layer (ground returns)
# dense bytes per voxel of the exploration box: the reference (uint8), Q's ground truth (bool),
# the map view (float32) and the float32 copy Q reads from it
DENSE_BYTES_PER_VOXEL = 10


def check_dense_grids(box, res: float, cuboid: float) -> None:
    """Refuse a ``res`` whose dense grids over the exploration ``box`` (module docstring)
    would not fit in the memory left or beyond OctoMap's key range, before allocating them
    (numpy would raise ``array is too big`` or the kernel kill the process). Invalid ``res``
    or ``cuboid`` values are left to the checks that name them."""
    from mapqual.core.base.grid import KEY_OFFSET
    from mapqual.core.mapping.block_store import _available_bytes

    res, C = float(res), float(cuboid)
    if not (math.isfinite(res) and res > 0 and math.isfinite(C) and C > 0):
        return
    b = np.asarray(box, dtype=np.float64)
    lo, hi = (np.floor(b[:3] / C) - 1) * C, (np.ceil(b[3:] / C) + 1) * C  # a cuboid of margin
    voxels = float(np.prod(np.ceil((hi - lo) / res)))
    need = voxels * DENSE_BYTES_PER_VOXEL
    avail = _available_bytes()
    if avail is not None and need > avail:
        raise ConfigError(
            f"{{parameter}} {res:g} m is too fine for the {'x'.join(f'{v:g}' for v in b[3:] - b[:3])} m "
            f"exploration box: {voxels:,.3g} voxels, about {need / 2**30:,.3g} GiB of dense grids, and "
            f"the machine has {avail / 2**30:.1f} GiB available; use a coarser --res (or a smaller --bbox)",
            parameter="res",
        )
    reach = float(np.max(np.abs(np.r_[lo, hi])))
    if reach / res >= KEY_OFFSET:
        raise ConfigError(
            f"{{parameter}} {res:g} m: OctoMap's keys reach ±{KEY_OFFSET * res:g} m at this resolution and "
            f"the exploration box reaches {reach:g} m; use a coarser --res",
            parameter="res",
        )


def sim_stream(seed: int, stream: int) -> np.random.Generator:
    """The simulator's random streams (`mapqual.core.sim.experiments`): 1 range noise, 2 pose noise."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 31337, int(stream)]))


@dataclass
class ExplorationResult:
    table: dict  # one row per stop (module docstring)
    stop_reason: str
    mapper: OccupancyMapper
    stats: ViewpointStats
    map_grid: VoxelGrid  # the final map over the exploration box (log-odds)
    true_poses: list  # 4x4 per sweep
    mapping_poses: list
    stamps_ns: list
    frames: list = field(default_factory=list)  # SimFrame per sweep when keep_frames
    last_plan: object = None
    quality: object = None
    parameters: dict = field(default_factory=dict)
    seconds: float = 0.0


class MapView:
    """A dense log-odds view of the mapper over a fixed key box, refilled in place."""

    def __init__(self, mapper: OccupancyMapper, key_lo, shape) -> None:
        self.mapper = mapper
        self.key_lo = np.asarray(key_lo, np.int64)
        self.values = np.full(tuple(int(s) for s in shape), np.nan, np.float32)

    def refresh(self) -> VoxelGrid:
        self.mapper.flush()  # queued scans first
        self.mapper.store.fill_dense(self.key_lo, self.values)
        return VoxelGrid(
            self.values, self.mapper.res, self.key_lo, kind="logodds", frame_id=self.mapper.frame_id
        )


def hidden_after_scan(
    grid: VoxelGrid, cells, goal_cell, geom: SensorGeometry, cuboid: float, z_offset: float
):
    """For cuboids ``cells`` (K, 3) predicted visible from ground cell ``goal_cell`` and not observed
    by its scans: True where the line of sight from the goal's lidar is blocked in ``grid``, the
    map after those scans (an occluder they revealed, `mapqual.core.nbv.visibility`'s test); False
    where it is still clear — the lidar looked through known-free or unknown space and got no echo
    (sky): ``skip_missed`` drops only those."""
    from mapqual.core.nbv.visibility import blocking_mask, visible_cuboids

    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    if not len(cells):
        return np.zeros(0, bool)
    gc = np.asarray(goal_cell, dtype=np.int64).reshape(1, 2)
    offsets = np.ascontiguousarray(np.column_stack([cells[:, :2] - gc, cells[:, 2]]))
    big = np.iinfo(np.int32).max
    box = np.array([-big, big, -big, big, -big, big], dtype=np.int64)
    _, vis = visible_cuboids(blocking_mask(grid), grid.res, gc, geom, cuboid, z_offset, box, offsets)
    return ~vis[0]


def _rows_in(rows, subset) -> np.ndarray:
    """Mask over ``rows`` (N, 3) int of the rows that also occur in ``subset`` (M, 3)."""
    rows = np.ascontiguousarray(np.asarray(rows, dtype=np.int64).reshape(-1, 3))
    subset = np.ascontiguousarray(np.asarray(subset, dtype=np.int64).reshape(-1, 3))
    v = np.dtype((np.void, 24))
    return np.isin(rows.view(v).ravel(), subset.view(v).ravel())


def _q_columns(q) -> dict:
    """The per-stop columns of one `MapQuality.evaluate` (fixed bounds; `normalise_table` redoes
    Q, Q_occ, Q_empty and Q_observed for the thesis' bounds from the raw terms)."""
    return {
        "Q": q.Q,
        "Q_occ": q.Q_occ,
        "Q_empty": q.Q_empty,
        "Q_observed": q.Q_observed,
        "observed_fraction": q.observed_fraction,
        "observed_cuboids": q.observed,
        **term_columns(q),
    }


def exploration_box(world, bbox=None) -> np.ndarray:
    if bbox is None:
        h = world.half
        return np.array([-h, -h, 0.0, h, h, float(world.wall_height)])
    b = check_bbox(bbox, (0.0, float(world.wall_height)))
    h = float(world.half)
    if b[3] <= -h or b[0] >= h or b[4] <= -h or b[1] >= h:
        raise ConfigError(f"--bbox {b.tolist()} does not overlap the world (x and y from {-h:g} to {h:g} m)")
    return b


def planner_config(cfg: ExploreConfig, model_l, box) -> PlannerConfig:
    """The planner's configuration of an exploration run (sensor: the lidar's vertical
    field of view unless ``cfg.vfov``)."""
    vfov = cfg.vfov or (
        float(np.degrees(min(model_l.elevations))),
        float(np.degrees(max(model_l.elevations))),
    )
    pconf = PlannerConfig(
        policy=cfg.policy,
        search_range=cfg.search_range,
        step_cost=cfg.step_cost,
        robot_radius=cfg.robot_radius,
        bbox=tuple(box),
        height_band=(cfg.height_band[0], cfg.height_band[1]),
        sensor=SensorGeometry(cfg.sensor_range, (vfov[0], vfov[1]), cfg.mount_height, 0.0),
        model_group=cfg.model_group,
        gain=cfg.gain,
        speed=cfg.speed,
        sweep_period=model_l.period_ns * 1e-9 * int(cfg.sweep_every),  # the sweeps a drive takes
    )
    if cfg.alpha is not None:
        pconf.alpha = float(cfg.alpha)
    return pconf


def run_exploration(
    world, config: ExploreConfig, reference: VoxelGrid | None = None, model=None, progress=None
) -> ExplorationResult:
    """Explore ``world`` (a `sim_world.World`) with ``config``; ``progress(stop, discovered)`` per stop."""
    from mapqual.core.base.transforms import euler_to_quat, make_pose
    from mapqual.core.reference.reference_grid import voxelize_mesh
    from mapqual.core.sim.experiments import SimFrame
    from mapqual.core.sim.lidar import LidarSimulator, load_sensor
    from mapqual.core.sim.noise import RangeNoise, perturb_pose, pose_noise_sigmas

    t_start = time.perf_counter()
    cfg = config
    cfg.check()
    pose_noise_sigmas(cfg.pose_noise_level)
    model_l = load_sensor(cfg.sensor)
    sim = LidarSimulator(world.mesh, model_l, cfg.mount_height)
    box = exploration_box(world, cfg.bbox)
    check_dense_grids(box, cfg.res, cfg.cuboid)
    C = float(cfg.cuboid)
    cells = np.r_[np.floor(box[:3] / C + 1e-9), np.ceil(box[3:] / C - 1e-9)].astype(np.int64)
    zo = cfg.q_z_offset
    q_cells = quality_cells(box, C, zo)  # Q's cuboids: z tiled from z_offset (map_quality)
    z_lo = min(cells[2] * C, q_cells[2] * C + zo)
    z_hi = max(cells[5] * C, q_cells[5] * C + zo)
    if reference is None:
        reference = voxelize_mesh(
            world.mesh.vertices,
            world.mesh.triangles,
            cfg.res,
            bbox=(cells[0] * C, cells[1] * C, z_lo, cells[3] * C, cells[4] * C, z_hi),
            source=world.name,
        )
    quality = MapQuality(reference, q_cells, C, zo, cfg.p_hat, cfg.d_r, cfg.q_metric)
    mapper = OccupancyMapper(res=cfg.res, max_range=cfg.max_range, threads=cfg.threads)
    stats = ViewpointStats(
        cuboid=C,
        sectors=cfg.sectors,
        max_range=cfg.max_range,
        extent=tuple(np.r_[cells[:3] * C, cells[3:] * C]),
    )
    # the map view: the statistics box and Q's box (z from the lower floor, GROUND_PAD_VOXELS below it)
    key_lo = quality.voxel_lo.copy()
    key_lo[2] = quality.voxel_lo[2] + int(round((z_lo - (q_cells[2] * C + zo)) / cfg.res)) - GROUND_PAD_VOXELS
    key_hi = quality.voxel_lo + np.array(quality.voxel_shape)
    key_hi[2] = max(key_hi[2], quality.voxel_lo[2] + int(round((z_hi - (q_cells[2] * C + zo)) / cfg.res)))
    view = MapView(mapper, key_lo, key_hi - key_lo)
    dz = int(quality.voxel_lo[2] - key_lo[2])  # Q's box inside the view
    q_window = np.s_[:, :, dz : dz + quality.voxel_shape[2]]
    pconf = planner_config(cfg, model_l, box)
    planner = NBVPlanner(pconf, model)
    range_rng, pose_rng = sim_stream(cfg.seed, 1), sim_stream(cfg.seed, 2)
    start_rng, plan_rng = sim_stream(cfg.seed, 10), sim_stream(cfg.seed, 11)
    noise = RangeNoise() if cfg.range_noise else None
    if cfg.start is None:
        xy = world.random_free_positions(1, start_rng, cfg.robot_radius, wall_margin=pconf.margin + 0.5)[0]
        pose: tuple[float, ...] = (float(xy[0]), float(xy[1]), float(start_rng.uniform(-math.pi, math.pi)))
    else:
        pose = tuple(float(v) for v in cfg.start)
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ConfigError(f"--start must be three finite numbers x y yaw; got {cfg.start!r}")
        if not world.is_free(np.array(pose[:2]), cfg.robot_radius)[0]:
            raise ConfigError(
                f"--start ({pose[0]:g}, {pose[1]:g}) is not free for a {cfg.robot_radius} m robot in "
                f"{world.name}"
            )
    period = model_l.period_ns
    period_s = period * 1e-9
    start_ns = 1_000_000_000
    rows: list[dict] = []
    true_poses, mapping_poses, stamps, frames = [], [], [], []
    travelled, sweep, goals = 0.0, 0, 0
    tick = 0  # the sensor clock: sweep periods since the start (teleport: one per sweep)
    stop_reason, last_plan, q = "", None, None
    stop = 0
    missed = np.zeros(int(np.prod(stats.grid.shape)), bool)  # over the fixed statistics block
    predicted, n_before = None, None
    goal_mask, goal_cell = None, None  # which of ``predicted`` the goal's lidar is predicted to see
    route = None  # drive: the waypoints to the next stop (`paths.path_waypoints`)

    def take_sweep(T, at_tick: int) -> None:
        nonlocal sweep
        sw = sim.scan(T, noise, range_rng)
        Tm = perturb_pose(T, cfg.pose_noise_level, pose_rng, cfg.noise_all_axes)
        L = sim.lidar_pose(Tm)
        pts = (sw.valid_points().astype(np.float64) @ L[:3, :3].T + L[:3, 3]).astype(np.float32)
        stamp = start_ns + at_tick * period
        mapper.insert_points(pts, L[:3, 3])
        stats.update_points(L[:3, 3], pts)
        true_poses.append(T)
        mapping_poses.append(Tm)
        stamps.append(stamp)
        if cfg.keep_frames:
            frames.append(SimFrame(sweep, stamp, stop, T, Tm, sw))
        sweep += 1

    while True:
        ts = time.perf_counter()
        if predicted is not None:
            p_flat, p_in = stats.grid.local(predicted)
            n_before = stats.grid.acc.reshape(-1, 8)[p_flat, 0].copy()
        path_sweeps, driven = 0, 0.0
        if route is not None:  # drive: a sweep every sweep_every periods along the path, at rest each
            e = int(cfg.sweep_every)
            pos, heading = sample_along(route, cfg.speed * period_s * e)
            depart = tick - 1  # the last sweep of the previous stop
            for k in range(len(pos)):
                Tk = make_pose([pos[k, 0], pos[k, 1], 0.0], euler_to_quat(0.0, 0.0, float(heading[k])))
                take_sweep(Tk, depart + (k + 1) * e)
            path_sweeps, driven = len(pos), path_length(route)
            arrive = depart + int(math.ceil(driven / (cfg.speed * period_s) - 1e-9))
            tick = max(arrive, depart + len(pos) * e + 1)  # the first sensor tick at the goal
            route = None
        stop_time = tick * period_s
        T = make_pose([pose[0], pose[1], 0.0], euler_to_quat(0.0, 0.0, pose[2]))
        for _ in range(cfg.scans_per_stop):
            take_sweep(T, tick)
            tick += 1
        travelled += driven
        scan_s = time.perf_counter() - ts
        grid = view.refresh()
        if predicted is not None and cfg.skip_missed:
            seen = stats.grid.acc.reshape(-1, 8)[p_flat, 0] > n_before
            new = p_in & ~seen
            check = new & goal_mask  # hidden by geometry this scan revealed: still a target elsewhere
            if check.any():
                new[check] = ~hidden_after_scan(
                    grid, predicted[check], goal_cell, pconf.sensor, C, stats.grid.z_offset
                )
            missed[p_flat[new]] = True
        ground = ground_grid(grid, box[[0, 1, 3, 4]], C, cfg.robot_radius, pconf.height_band, 0.0)
        assert ground.masks is not None  # ground_grid keeps the fine masks
        disc = discovered_ratio(ground.masks, box[[0, 1, 3, 4]])
        done = disc >= cfg.discovered or goals >= cfg.max_goals
        row = {
            "stop": stop,
            "x": pose[0],
            "y": pose[1],
            "yaw": pose[2],
            "sweeps": sweep,
            "path_sweeps": path_sweeps,
            "time": stop_time,
            "discovered": disc,
            "Q": math.nan,
            "Q_occ": math.nan,
            "Q_empty": math.nan,
            "Q_observed": math.nan,
            "observed_fraction": math.nan,
            "observed_cuboids": -1,
            **term_columns(None),
            "travelled": travelled,
            "missed_cuboids": int(missed.sum()),
            "scan_seconds": scan_s,
        }
        if stop % cfg.q_stride == 0 or done:
            q = quality.evaluate(view.values[q_window])
            row.update(_q_columns(q))
        decision: dict[str, Any] = {
            "goal_x": math.nan,
            "goal_y": math.nan,
            "goal_yaw": math.nan,
            "gain": math.nan,
            "cost": math.nan,
            "utility": math.nan,
            "path_length": math.nan,
            "n_candidates": 0,
            "n_visible": 0,
            "random_choice": False,
            "reason": "",
            "decision_seconds": math.nan,
        }
        if disc >= cfg.discovered:
            stop_reason = f"discovered {disc:.3f} >= {cfg.discovered:g}"
        elif goals >= cfg.max_goals:
            stop_reason = f"max goals {cfg.max_goals} reached"
        else:
            try:
                exclude = None
                if cfg.skip_missed and missed.any():
                    exclude = np.argwhere(missed.reshape(stats.grid.shape)) + stats.grid.origin_cell
                last_plan = planner.plan(grid, stats.grid, pose, rng=plan_rng, ground=ground, exclude=exclude)
            except PlanningError as err:
                stop_reason = f"no goal: {err}"
                q = quality.evaluate(view.values[q_window])
                row.update(_q_columns(q))
            else:
                st = last_plan.steps[0]
                drive = cfg.motion == "drive"
                # the cuboids the scans to come are predicted to see: with a teleport only the goal's
                predicted = (
                    st.visible_cells if drive or st.goal_visible_cells is None else st.goal_visible_cells
                )
                goal_set = st.visible_cells if st.goal_visible_cells is None else st.goal_visible_cells
                goal_mask = None if predicted is None else _rows_in(predicted, goal_set)  # baselines: None
                goal_cell = np.array(st.goal_cell, dtype=np.int64)
                if drive:
                    goal_ij = np.array(st.goal_cell) - last_plan.ground.origin
                    route = path_waypoints(last_plan.ground, st.costmap, goal_ij, pose[:2])
                decision.update(
                    goal_x=st.goal[0],
                    goal_y=st.goal[1],
                    goal_yaw=st.goal[2],
                    gain=st.gain,
                    cost=st.cost,
                    utility=st.utility,
                    path_length=st.path_length,
                    n_candidates=len(st.candidates["x"]),
                    n_visible=st.n_visible,
                    random_choice=st.random_choice,
                    reason=st.reason,
                    decision_seconds=last_plan.seconds,
                )
        row.update(decision)
        rows.append(row)
        if progress:
            progress(stop, disc)
        if stop_reason:
            break
        if cfg.motion == "teleport":
            travelled += decision["path_length"]
        pose = (decision["goal_x"], decision["goal_y"], decision["goal_yaw"])
        goals += 1
        stop += 1
    table = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    table = normalise_table(table, cfg.q_norm)  # thesis: min-max over this run's steps
    if q is not None and cfg.q_norm == "thesis":  # the last Q as the table has it
        for name in ("Q", "Q_occ", "Q_empty", "Q_observed"):
            setattr(q, name, float(table[name][-1]))
    params = {
        "explore": cfg.as_dict(),
        "planner": pconf.as_dict(),
        "box": box.tolist(),
        "world": world.name,
        "world_parameters": world.parameters,
        "sensor": model_l.as_dict(),
    }
    final = VoxelGrid(
        view.values.copy(),
        cfg.res,
        key_lo,
        kind="logodds",
        frame_id=mapper.frame_id,
        metadata={"engine": "native", "parameters": mapper.parameters, "stats": mapper.stats.as_dict()},
    )
    return ExplorationResult(
        table,
        stop_reason,
        mapper,
        stats,
        final,
        true_poses,
        mapping_poses,
        stamps,
        frames,
        last_plan,
        q,
        params,
        time.perf_counter() - t_start,
    )
