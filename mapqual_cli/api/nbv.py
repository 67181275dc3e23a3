"""``mapqual.plan_nbv``: the next best view(s) from a map and its viewpoint statistics (thesis ch. 6).

What ``mapqual plan-nbv`` computes before it writes: the map and the statistics grid are
checked against each other (same run, overlapping boxes, the pose inside ``bbox``), the
planner (`mapqual.core.nbv.planner.NBVPlanner`) chooses ``steps`` goals greedily. The CLI
then writes goals.json / goals.mcap / stops.txt, the candidate tables and the figures.
The keyword defaults are `PlannerConfig`'s and `SensorGeometry`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapqual.core.nbv.config import ExploreConfig, PlannerConfig, SensorGeometry  # light: no numpy
from mapqual.progress import Reporter, WarnFn

GROUND_CELL = 1.0  # m: the ground grid's cell without a statistics grid (mapqual stats' default --cuboid)


@dataclass
class PlanResult:
    """A plan with what it was made from: ``plan.steps`` (goal, gain, cost, utility and the
    candidate table per step), ``plan.ground`` (the ground grid), the map and statistics
    grids, ``parameters`` and ``provenance`` for the files the CLI writes."""

    plan: Any  # `mapqual.core.nbv.planner.Plan`
    map: Any  # `VoxelGrid`
    stats: Any  # `StatsGrid`
    parameters: dict
    provenance: dict
    warnings: list[str] = field(default_factory=list)

    @property
    def steps(self) -> list:
        return self.plan.steps

    def goals(self) -> list[dict]:
        """One row per step (goal x y yaw, scores, candidates, why it was chosen)."""
        return [s.row() for s in self.plan.steps]


def _source(meta: dict) -> str:
    """The recording (build-map, stats) or world (explore) a file came from, if it says."""
    prov = meta["provenance"] if isinstance(meta.get("provenance"), dict) else {}
    par = prov["parameters"] if isinstance(prov.get("parameters"), dict) else {}
    src = prov.get("source") or par.get("world_source") or ""
    return src if isinstance(src, str) else ""


def plan_nbv(
    map,
    stats,
    pose: tuple[float, float, float],
    *,
    policy: str = PlannerConfig.policy,
    model=None,
    model_group: str | None = PlannerConfig.model_group,
    alpha: float | None = None,
    search_range: float = PlannerConfig.search_range,
    sensor_range: float = SensorGeometry.sensor_range,
    robot_radius: float = PlannerConfig.robot_radius,
    step_cost: float = PlannerConfig.step_cost,
    height_band: tuple[float, float] = PlannerConfig.height_band,
    mount_height: float = SensorGeometry.mount_height,
    seed: int = ExploreConfig.seed,
    steps: int = 1,
    vfov: tuple[float, float] = SensorGeometry.vfov,
    bbox: tuple[float, ...] | None = PlannerConfig.bbox,
    ground_z: float | str = SensorGeometry.ground_z,
    gain: str = PlannerConfig.gain,
    speed: float = PlannerConfig.speed,
    sweep_period: float = PlannerConfig.sweep_period,
    on_warning: WarnFn | None = None,
) -> PlanResult:
    """Plan ``steps`` next best views from ``pose`` (x, y, yaw); nothing is written or printed.

    ``map``: an OctoMap ``.ot``/``.bt``, a ``.npz`` grid or a `VoxelGrid`; ``stats``: a
    stats grid ``.npz`` (``mapqual stats``) or a `StatsGrid`, None for the policies that use
    no statistics (``needs_stats`` False: the frontier and random baselines; the ground grid's
    cell is then `GROUND_CELL`); ``model``: a model file from train-predictor or a loaded
    predictor (policy ``quality``). ``alpha`` None keeps the planner's default weight of the
    path cost. The default box starts at ``ground_z``; a step at which no candidate sees any
    cuboid is warned about (the ground height or mounting height of another frame?).
    ``ground_z="auto"``: a ground height per ground cell estimated from the map (its lowest
    occupied voxels, `mapqual.core.nbv.ground_height`) instead of one plane: the default
    box starts at the lowest, each candidate's lidar sits at its cell's ground + ``mount_height``
    (docs/nbv.md). ``gain="path"``: a candidate is scored by the sweeps along its costmap path
    too (every ``speed · sweep_period`` m) and at the goal, each cuboid counted once
    (`mapqual.core.nbv.paths`).
    """
    import numpy as np

    from mapqual.core.base.errors import ConfigError, GridError
    from mapqual.core.base.grid import VoxelGrid
    from mapqual.core.base.provenance import provenance
    from mapqual.core.nbv.grids import check_bbox_xy
    from mapqual.core.nbv.planner import NBVPlanner
    from mapqual.core.nbv.policies import POLICIES
    from mapqual.inputs import span

    rep = Reporter(None, on_warning)
    map_path = Path(map) if isinstance(map, (str, Path)) else None
    stats_path = Path(stats) if isinstance(stats, (str, Path)) else None
    if map_path is not None:
        from mapqual.formats.products.maps import read_map

        grid = read_map(map_path, option="--map")
    else:
        grid = map
    chosen = POLICIES.get(policy)
    if stats is None and (chosen is None or chosen.needs_stats):
        if chosen is None:  # the planner names the known policies
            PlannerConfig(policy=policy).check()
        raise ConfigError(
            f"--policy {policy} needs --stats (a viewpoint-statistics grid from mapqual stats); "
            f"the policies without: {', '.join(n for n, p in POLICIES.items() if not p.needs_stats)}"
        )
    if stats_path is not None:
        from mapqual.formats.products.stats_file import load_stats_npz

        stats = load_stats_npz(stats_path)
    map_name = map_path if map_path is not None else "<map>"
    stats_name = stats_path if stats_path is not None else "<stats>"
    no_stats = stats is None
    if no_stats:  # a policy without statistics: an empty grid gives the ground cell and frame
        from mapqual.core.stats.grid import StatsGrid

        stats = StatsGrid.empty(GROUND_CELL, (0, 0, 0), (1, 1, 1), frame_id=grid.frame_id)
    cell = float(stats.cuboid)
    ratio = cell / float(grid.res)
    if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:  # as ground_grid
        what = (
            f"the ground cell ({cell:g} m without --stats)"
            if no_stats
            else f"--stats {stats_name}: its cuboid edge {cell:g} m"
        )
        raise ConfigError(
            f"{what} is not an integer multiple of the resolution {float(grid.res):g} m of --map {map_name}; "
            + ("give --stats" if no_stats else "rebuild the statistics with mapqual stats --cuboid")
        )
    if isinstance(grid, VoxelGrid) and grid.kind == "binary":
        rep.warn(
            f"--map {map_name} is a binary reference grid (build-reference), not an occupancy map: its 0 "
            "voxels count as observed free space"
        )
    src_map, src_stats = _source(grid.metadata), _source(stats.metadata)
    if not no_stats and src_map and src_stats and Path(src_map).resolve() != Path(src_stats).resolve():
        rep.warn(
            f"--map {map_name} was built from {src_map}, --stats {stats_name} from {src_stats}: the same run?"
        )
    s_lo = stats.min_corner(stats.origin_cell)
    s_hi = stats.min_corner(stats.origin_cell + np.array(stats.shape))
    if not no_stats and (np.any(grid.bbox_max <= s_lo) or np.any(grid.bbox_min >= s_hi)):
        raise GridError(
            f"--stats {stats_name} ({span(s_lo, s_hi)}) does not overlap --map {map_name} "
            f"({span(grid.bbox_min, grid.bbox_max)}); statistics of another run or frame?"
        )
    if bbox:  # named here: the planner would only see a robot off its ground grid
        x0, y0, x1, y1 = check_bbox_xy(bbox)
        where = f"x {x0:g}..{x1:g} y {y0:g}..{y1:g} m"
        if (
            grid.bbox_max[0] <= x0
            or grid.bbox_min[0] >= x1
            or grid.bbox_max[1] <= y0
            or grid.bbox_min[1] >= y1
        ):
            raise ConfigError(
                f"--bbox ({where}) does not overlap --map {map_name} "
                f"(x {grid.bbox_min[0]:g}..{grid.bbox_max[0]:g} "
                f"y {grid.bbox_min[1]:g}..{grid.bbox_max[1]:g} m)"
            )
        if not (x0 <= pose[0] <= x1 and y0 <= pose[1] <= y1):
            raise ConfigError(f"--pose {pose[0]:g} {pose[1]:g}: outside --bbox ({where})")
    heights = None
    if isinstance(ground_z, str) and ground_z.strip().lower() == "auto":
        from mapqual.core.nbv.ground_height import estimate_ground

        xy = check_bbox_xy(bbox) if bbox else np.r_[grid.bbox_min[:2], grid.bbox_max[:2]]
        heights = estimate_ground(grid, xy, cell)
        ground_z = float(np.min(heights.z))  # the plane's fields: the lowest ground (recorded, not used)
    elif isinstance(ground_z, str):
        try:
            ground_z = float(ground_z)
        except ValueError:
            raise ConfigError(
                f"{{parameter}} must be a height in metres or 'auto'; got {ground_z!r}", parameter="ground_z"
            ) from None
    cfg = PlannerConfig(
        policy=policy,
        search_range=search_range,
        step_cost=step_cost,
        robot_radius=robot_radius,
        height_band=(float(height_band[0]), float(height_band[1])),
        bbox=tuple(bbox) if bbox else None,
        model_group=model_group,
        sensor=SensorGeometry(sensor_range, (float(vfov[0]), float(vfov[1])), mount_height, ground_z),
        gain=gain,
        speed=speed,
        sweep_period=sweep_period,
    )
    if alpha is not None:
        cfg.alpha = alpha
    model_path = model if isinstance(model, (str, Path)) else None
    if model_path is not None:
        from mapqual.formats.products.predictor_file import load_predictor

        model = load_predictor(model_path)
    groups = getattr(model, "groups", None)
    if chosen is not None and chosen.needs_predictor and model_group is None and isinstance(groups, dict):
        if len(groups) != 1:  # the model file's own message names predict-quality's --group
            raise ConfigError(
                f"--model {model_path or '<model>'}: the model has groups {sorted(groups)}; "
                "choose one with --model-group"
            )
    planner = NBVPlanner(cfg, model)
    plan = planner.plan(
        grid, stats, tuple(pose), steps=steps, rng=np.random.default_rng(seed), heights=heights
    )
    if planner.policy.needs_stats:
        _warn_on_blind_steps(plan, grid, cfg, rep.warn)
    params = {
        "map": str(map_path) if map_path is not None else None,
        "stats": str(stats_path) if stats_path is not None else None,
        "pose": list(pose),
        "seed": seed,
        "model": model_path,
        **plan.parameters,
    }
    return PlanResult(
        plan, grid, None if no_stats else stats, params, provenance(parameters=params), rep.warnings
    )


def _warn_on_blind_steps(plan, grid, cfg: PlannerConfig, warn: WarnFn) -> None:
    """Warn for each step at which no candidate sees a cuboid: every gain is 0 and the goal
    random — mostly the ground height (``--ground-z``) or the lidar's height of another frame."""
    import numpy as np

    box = plan.parameters["bbox"]
    geom = cfg.sensor
    for s in plan.steps:
        n = len(s.candidates["x"])
        if s.reason is not None and s.reason.startswith("no "):  # no goal of the policy's kind: no gains
            continue
        if n and not np.asarray(s.candidates["n_visible"]).any():
            if "ground" in plan.parameters:  # --ground-z auto
                g = plan.parameters["ground"]
                warn(
                    f"plan-nbv step {s.step}: none of the {n} candidates sees a cuboid (box z "
                    f"{box[2]:g}..{box[5]:g} m, lidars at the estimated ground {g['min']:g}..{g['max']:g} m "
                    f"+ --mount-height {geom.mount_height:g}, --vfov {geom.vfov[0]:g} {geom.vfov[1]:g}, "
                    f"--sensor-range {geom.sensor_range:g} m): the goal is a random choice"
                )
                continue
            warn(
                f"plan-nbv step {s.step}: none of the {n} candidates sees a cuboid (box z "
                f"{box[2]:g}..{box[5]:g} m, lidar at z {geom.sensor_z:g} m = --ground-z {geom.ground_z:g} "
                f"+ --mount-height {geom.mount_height:g}, --vfov {geom.vfov[0]:g} {geom.vfov[1]:g}, "
                f"--sensor-range {geom.sensor_range:g} m; map z {float(grid.bbox_min[2]):g}.."
                f"{float(grid.bbox_max[2]):g} m): the goal is a random choice; is --ground-z the ground "
                "of the map's frame (-1.73 in KITTI's)?"
            )
