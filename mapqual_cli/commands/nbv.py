"""`mapqual plan-nbv`, `mapqual explore`, `mapqual compare-policies`: next-best-view exploration
(thesis ch. 6)."""

from __future__ import annotations

import json
from pathlib import Path

import click

import mapqual.nbv as api
from mapqual.core.nbv.config import (  # light: no numpy
    GAINS,
    MOTIONS,
    ExploreConfig,
    PlannerConfig,
    SensorGeometry,
)
from mapqual.core.nbv.policies import ALPHA_POLICIES, POLICIES  # light: no numpy
from mapqual_cli import CONTEXT_SETTINGS, ui
from mapqual_cli.options import (
    api_option,
    apply_options,
    bbox_option,
    config_file_option,
    config_option,
    field_default,
    rosbag2_version_option,
    write_config,
)

POLICY_HELP = " | ".join(POLICIES) + "."  # the policy registry, in its order
# compare-policies' default: the thesis' seven (statistics policies and baselines; quality needs --model)
THESIS_POLICIES = tuple(n for n, p in POLICIES.items() if not p.needs_predictor)
GOAL_TOPIC = "/nbv/goal"


def planner_options(fn, with_policy: bool = True):
    """Options shared by plan-nbv, explore and compare-policies (the planner's parameters).

    Defaults: `PlannerConfig` and `SensorGeometry` (what plan-nbv builds); `ExploreConfig`
    holds the same values (tests/cli/test_options.py checks that they agree).
    """
    opts = [
        click.option(
            "--model",
            type=click.Path(exists=True),
            default=None,
            help="quality policy: model file from train-predictor.",
        ),
        click.option(
            "--model-group",
            default=None,
            help="quality policy: group of the model file to use (if it has several).",
        ),
        # default None, not PlannerConfig.alpha: a run records alpha null ("the planner's weight")
        config_option(
            PlannerConfig,
            "alpha",
            "--alpha",
            default=None,
            show_default=False,
            help="Weight of the normalised path cost in E[I] - alpha*cost "
            f"[default: {PlannerConfig.alpha:g}, from the alpha sweep].",
        ),
        config_option(
            PlannerConfig,
            "search_range",
            "--search-range",
            help="Candidates within this distance of the robot (m).",
        ),
        config_option(
            SensorGeometry, "sensor_range", "--sensor-range", help="Cuboids visible up to this distance (m)."
        ),
        config_option(PlannerConfig, "robot_radius", "--robot-radius", help="Obstacle inflation (m)."),
        config_option(
            PlannerConfig, "step_cost", "--step-cost", help="BFS cost of one move to a neighbour cell."
        ),
        config_option(
            PlannerConfig,
            "height_band",
            "--height-band",
            metavar="LOW HIGH",
            help="Heights above the ground where occupied voxels are obstacles (m).",
        ),
        config_option(
            SensorGeometry, "mount_height", "--mount-height", help="Lidar height above the ground (m)."
        ),
        config_option(ExploreConfig, "seed", "--seed", help="Seed of the random choices (and of the run)."),
        config_option(
            PlannerConfig,
            "gain",
            "--gain",
            type=click.Choice(GAINS),
            help="point = the goal's view (thesis eq. 6.1-6.2); path = also every sweep along the costmap "
            "path to it, each cuboid counted once (docs/nbv.md). The baselines have no gain.",
        ),
        config_option(
            PlannerConfig,
            "speed",
            "--speed",
            help="Robot speed along a path (m/s): the path gain's sweep spacing, and explore --motion drive.",
        ),
    ]
    if with_policy:
        opts.insert(0, config_option(PlannerConfig, "policy", "--policy", help=POLICY_HELP))
    return apply_options(fn, opts)


def study_planner_options(fn):
    return planner_options(fn, with_policy=False)


def _load_model(path):
    if path is None:
        return None
    from mapqual.formats.products.predictor_file import load_predictor

    return load_predictor(path)


def write_goals(
    folder: Path,
    steps,
    frame_id: str,
    ground_z,
    prov: dict,
    extra: dict | None = None,
    rosbag2_version: int | None = None,
) -> None:
    """goals.json, goals.mcap (PoseStamped on /nbv/goal) and stops.txt (for simulate --experiment stops)."""
    import math

    from mapqual.core.base.transforms import euler_to_quat
    from mapqual.formats.files.atomic import atomic_path, write_json
    from mapqual.formats.recordings.bag_writer import DEFAULT_ROSBAG2_VERSION, BagWriter

    rows = [s.row() for s in steps]
    write_json(
        folder / "goals.json", {"goals": rows, "frame_id": frame_id, **(extra or {}), "provenance": prov}
    )
    version = DEFAULT_ROSBAG2_VERSION if rosbag2_version is None else rosbag2_version
    writer = BagWriter(folder / "goals.mcap", format="ros2", version=version)
    with writer:
        for i, s in enumerate(steps):
            writer.write_pose(
                GOAL_TOPIC,
                1_000_000_000 * (i + 1),
                frame_id,
                [s.goal[0], s.goal[1], ground_z if s.ground_z is None else s.ground_z],
                euler_to_quat(0.0, 0.0, s.goal[2]),
            )
    with atomic_path(folder / "stops.txt") as tmp:
        lines = [
            f"# mapqual NBV goals: {json.dumps({'command': prov.get('command'), 'frame_id': frame_id})}",
            "# x y yaw",
        ]
        lines += [
            f"{s.goal[0]:.6f} {s.goal[1]:.6f} {s.goal[2]:.6f}" for s in steps if math.isfinite(s.goal[0])
        ]
        tmp.write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------ plan-nbv
class _GroundZ(click.ParamType):
    """``--ground-z``: a height in metres, or ``auto`` (a height per cell from the map)."""

    name = "ground_z"

    def convert(self, value, param, ctx):
        if isinstance(value, (int, float)):
            return float(value)
        if str(value).strip().lower() == "auto":
            return "auto"
        try:
            return float(value)
        except ValueError:
            self.fail(f"{value!r} is neither a height in metres nor 'auto'", param, ctx)


GROUND_Z = _GroundZ()


@click.command("plan-nbv", context_settings=CONTEXT_SETTINGS)
@click.option(
    "--map",
    "map_path",
    required=True,
    type=click.Path(exists=True, path_type=Path),  # a folder: a tiled map (build-map --tile), merged
    help="Occupancy map: OctoMap .ot/.bt or mapqual .npz grid.",
)
@click.option(
    "--stats",
    "stats_path",
    default=None,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Viewpoint-statistics grid (.npz from mapqual stats); not needed by "
    + ", ".join(n for n, p in POLICIES.items() if not p.needs_stats)
    + " (their ground grid then has 1 m cells).",
)
@click.option(
    "--pose", nargs=3, type=float, required=True, metavar="X Y YAW", help="Robot pose in the map frame."
)
@planner_options
@api_option(
    api.plan_nbv, "steps", "--steps", help="Plan K goals greedily (each assumes the previous ones observed)."
)
@config_option(
    SensorGeometry,
    "vfov",
    "--vfov",
    metavar="LOW HIGH",
    help="Vertical field of view of the lidar (degrees).",
)
@config_option(
    PlannerConfig,
    "sweep_period",
    "--sweep-period",
    help="--gain path: seconds between the sweeps counted along a path (the lidar's period).",
)
@bbox_option("Exploration box (default: the map's box from --ground-z up; goals stay 1 m inside).")
@config_option(
    SensorGeometry,
    "ground_z",
    "--ground-z",
    "--ground",
    "ground_z",
    type=GROUND_Z,
    metavar="Z|auto",
    help="Height of the ground plane (m); auto = a ground height per cell from the map's lowest occupied "
    "voxels, for uneven ground (docs/nbv.md).",
)
@rosbag2_version_option("PLAN/goals.mcap")
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path), help="PLAN folder."
)
def plan_nbv(
    map_path,
    stats_path,
    pose,
    policy,
    model,
    model_group,
    alpha,
    search_range,
    sensor_range,
    robot_radius,
    step_cost,
    height_band,
    mount_height,
    seed,
    gain,
    speed,
    steps,
    vfov,
    sweep_period,
    bbox,
    ground_z,
    rosbag2_version,
    output,
):
    """Choose the next best view(s) from a map and its viewpoint statistics.

    Writes PLAN/goals.json, goals.mcap (geometry_msgs/PoseStamped), stops.txt (for
    `mapqual simulate --experiment stops`), candidates_stepK.csv (gain, cost, utility per
    candidate) and nbv_stepK.png (thesis Fig. 6.1).
    """
    from mapqual.formats.files.atomic import check_result_dir

    check_result_dir(output, "plan-nbv", [map_path, stats_path, model])  # before any work: never lose a file
    from mapqual.formats.files.folder_lock import lock_beside

    click.get_current_context().with_resource(lock_beside(output))  # one run into -o at a time, until the end
    import mapqual
    from mapqual.formats.files.atomic import atomic_dir
    from mapqual.formats.products.study_table import write_table_csv
    from mapqual_cli.plots.nbv import plot_decision

    res = mapqual.plan_nbv(
        map_path,
        stats_path,
        tuple(pose),
        policy=policy,
        model=model,
        model_group=model_group,
        alpha=alpha,
        search_range=search_range,
        sensor_range=sensor_range,
        robot_radius=robot_radius,
        step_cost=step_cost,
        height_band=tuple(height_band),
        mount_height=mount_height,
        seed=seed,
        steps=steps,
        vfov=tuple(vfov),
        bbox=bbox,
        ground_z=ground_z,
        gain=gain,
        speed=speed,
        sweep_period=sweep_period,
        on_warning=ui.warn,
    )
    grid, plan, params, prov = res.map, res.plan, res.parameters, res.provenance
    with atomic_dir(
        output, command="plan-nbv", inputs=[map_path, stats_path, model], parameters=params
    ) as tmp:
        extra = {"decision_seconds": plan.seconds}
        write_goals(tmp, plan.steps, grid.frame_id, ground_z, prov, extra, rosbag2_version)
        for s in plan.steps:
            write_table_csv(
                s.candidates, tmp / f"candidates_step{s.step}.csv", {"step": s.step, "provenance": prov}
            )
            plot_decision(tmp / f"nbv_step{s.step}.png", plan.ground, s, f"{policy}: {map_path.name}")
    V = ui.Value  # cells: shown formatted, numbers in --json
    rows = [
        (
            s.step,
            V(list(s.goal), f"({s.goal[0]:.1f}, {s.goal[1]:.1f})"),
            V(s.gain, f"{s.gain:.4g}"),
            V(s.cost, f"{s.cost:.3g}"),
            V(s.utility, f"{s.utility:.4g}"),
            V(s.path_length, f"{s.path_length:.1f}"),
            len(s.candidates["x"]),
            s.reason,
        )
        for s in plan.steps
    ]
    ui.result(policy=policy, decision_seconds=plan.seconds, rosbag2_version=rosbag2_version)
    ui.summary_table(
        f"plan-nbv {policy} -> {output} ({plan.seconds:.2f} s)",
        rows,
        ("step", "goal", "gain", "cost", "utility", "path m", "candidates", "choice"),
        key="steps",
    )


# ------------------------------------------------------------------------------- explore
def explore_options(fn):
    """Options of explore and compare-policies that feed `ExploreConfig` (beyond the planner's)."""
    opts = [
        config_option(ExploreConfig, "scans_per_stop", "--scans-per-stop", help="Sweeps at each stop."),
        config_option(
            ExploreConfig,
            "discovered",
            "--discovered",
            help="Stop when this ratio of the ground plane is known.",
        ),
        config_option(ExploreConfig, "max_goals", "--max-goals", help="Stop after this many goals."),
        config_option(ExploreConfig, "sensor", "--sensor", help="Lidar preset or YAML file (as simulate)."),
        config_option(ExploreConfig, "res", "--res", help="Map voxel edge (m)."),
        config_option(ExploreConfig, "cuboid", "--cuboid", help="Cuboid / statistics cell edge RES (m)."),
        config_option(ExploreConfig, "max_range", "--max-range", help="Mapping max range (m)."),
        config_option(
            ExploreConfig,
            "q_metric",
            "--q-metric",
            type=click.Choice(["cov", "ahd"]),
            help="Occupied-cuboid term of Q: COV (thesis) or 1 - AHD/diagonal.",
        ),
        config_option(
            ExploreConfig, "q_stride", "--q-stride", help="Evaluate Q every N stops (and at the last)."
        ),
        config_option(
            ExploreConfig,
            "q_norm",
            "--q-norm",
            type=click.Choice(["thesis", "fixed"]),
            help="Bounds of Q's terms (eq. 6.5): thesis = min-max over all cuboids of the run "
            "(compare-policies: of the study); fixed = COV in [0, 1], L1 in [clamp_min*N, 0.5*N].",
        ),
        config_option(
            ExploreConfig,
            "z_offset",
            "--z-offset",
            show_default="one voxel, --res",
            help="Height where Q's cuboid z tiling starts (m, a multiple of --res; eval-metrics' "
            "--z-offset): above the ground layer.",
        ),
        bbox_option("Exploration box (default: the world square, z from 0 to the wall height)."),
        config_option(
            ExploreConfig,
            "motion",
            "--motion",
            type=click.Choice(MOTIONS),
            help="teleport = jump to each goal (thesis TELEPORT); drive = follow the costmap path at "
            "--speed, sweeping on the way (NAVIGATION).",
        ),
        config_option(
            ExploreConfig,
            "sweep_every",
            "--sweep-every",
            help="--motion drive: one sweep every N sensor periods along the path (1 = every sweep); "
            "also the path gain's spacing.",
        ),
        config_option(
            ExploreConfig,
            "skip_missed",
            "--skip-missed/--no-skip-missed",
            help="Forget cuboids a scan from a viewpoint predicted to see them did not observe through "
            "a clear line of sight (sky: no echo); --no-skip-missed = the thesis' gain, which can "
            "oscillate between two goals (docs/nbv.md).",
        ),
    ]
    return apply_options(fn, opts)


@click.command("explore", context_settings=CONTEXT_SETTINGS)
@config_file_option(written_by_command=True)
@click.option(
    "--world",
    "world_path",
    required=True,
    type=click.Path(exists=True, path_type=Path),
    help="World folder (gen-world) or mesh.",
)
@planner_options
@explore_options
@config_option(
    ExploreConfig,
    "start",
    "--start",
    nargs=3,
    type=float,
    metavar="X Y YAW",
    help="Start pose (default: a seeded random free pose).",
)
@config_option(
    ExploreConfig,
    "pose_noise_level",
    "--pose-noise-level",
    type=click.IntRange(0, 2),
    help="Localisation noise level (thesis Table 3.2).",
)
@config_option(
    ExploreConfig,
    "noise_all_axes",
    "--noise-all-axes",
    is_flag=True,
    help="Perturb roll and pitch too (default: yaw only).",
)
@config_option(
    ExploreConfig, "range_noise", "--range-noise/--no-range-noise", help="Thesis Table 3.1 range noise."
)
@click.option("--bag", is_flag=True, help="Also write the whole run as a ROS 2 bag (RUN/run.mcap).")
@rosbag2_version_option("RUN/run.mcap (--bag)")
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path), help="RUN folder."
)
def explore(world_path, output, start, bag, rosbag2_version, **kw):
    """Explore a simulated world in a closed loop: scan, map, plan, teleport (thesis TELEPORT).

    Writes RUN/map.ot, map.npz, stats.npz, trajectory.tum (true base poses),
    trajectory_mapping.tum (noisy mapping poses), stops.txt (visited poses, for simulate),
    steps.csv, summary.json, q_vs_discovered.png, last_decision.png and, with --bag, run.mcap.
    """
    from mapqual.formats.files.atomic import check_result_dir

    check_result_dir(output, "explore", [world_path, kw.get("model")])  # before any work: never lose a file
    from mapqual.formats.files.folder_lock import lock_beside

    click.get_current_context().with_resource(lock_beside(output))  # one run into -o at a time, until the end
    from mapqual.core.nbv.exploration import ExploreConfig, run_exploration
    from mapqual.formats.products.world_folder import load_world

    world = load_world(world_path)
    model = _load_model(kw.pop("model"))
    cfg = ExploreConfig(start=tuple(start) if start else None, keep_frames=bag, **kw)
    from mapqual.core.nbv.study import check_exploration_setup

    check_exploration_setup(
        world, cfg, model
    )  # every parameter, as compare-policies checks them, before exploring
    total = cfg.max_goals + 1
    with ui.progress_bar(f"exploring {world.name} ({cfg.policy})", total) as advance:
        res = run_exploration(world, cfg, model=model, progress=lambda stop, d: advance(1))
        advance(total - len(res.table["stop"]))  # stopped early: the bar ends full
    save_run(output, world, res, str(world_path), bag, rosbag2_version, config=True)
    if bag:
        ui.result(rosbag2_version=rosbag2_version)
    t = res.table
    ui.summary_table(
        f"explore {cfg.policy} in {world.name} -> {output}",
        [
            ("stop reason", res.stop_reason),
            ("goals", len(t["stop"]) - 1),
            ("discovered", ui.Value(t["discovered"][-1], f"{t['discovered'][-1]:.3f}")),
            (f"Q ({cfg.q_norm})", ui.Value(t["Q"][-1], f"{t['Q'][-1]:.4f}", key="Q")),
            (
                "Q_occ / Q_empty",
                ui.Value(
                    {"Q_occ": t["Q_occ"][-1], "Q_empty": t["Q_empty"][-1]},
                    f"{t['Q_occ'][-1]:.4f} / {t['Q_empty'][-1]:.4f}",
                    key="Q_sets",
                ),
            ),
            (
                "Q observed only",
                ui.Value(
                    t["Q_observed"][-1],
                    f"{t['Q_observed'][-1]:.4f} ({t['observed_fraction'][-1]:.1%} observed)",
                    key="Q_observed",
                ),
            ),
            ("observed fraction", t["observed_fraction"][-1]),
            ("path length", ui.num(t["travelled"][-1], ".1f", "m")),
            (
                "sweeps",
                ui.Value(
                    int(t["sweeps"][-1]),
                    f"{int(t['sweeps'][-1])} ({int(t['path_sweeps'].sum())} on the way, {cfg.motion})",
                    key="sweeps",
                ),
            ),
            ("mean decision", ui.num(_nanmean(t["decision_seconds"]), ".3f", "s")),
            ("wall time", ui.num(res.seconds, ".1f", "s")),
        ],
    )


def _nanmean(v) -> float:
    import numpy as np

    v = np.asarray(v, dtype=float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")


def save_run(
    output: Path,
    world,
    res,
    world_source: str,
    bag: bool = False,
    rosbag2_version: int | None = None,
    config: bool = False,
) -> None:
    """Everything `explore` writes, into ``output`` atomically (with ``config``: the running
    command's resolved configuration too, `mapqual_cli.options.write_config`)."""
    import numpy as np

    from mapqual.core.base.provenance import provenance
    from mapqual.formats.files.atomic import atomic_dir, atomic_path, write_json
    from mapqual.formats.octomap.tree_files import write_ot
    from mapqual.formats.products.grid_npz import save_grid_npz
    from mapqual.formats.products.stats_file import save_stats_npz
    from mapqual.formats.products.study_table import write_table_csv
    from mapqual.formats.products.trajectory import Trajectory, write_tum
    from mapqual_cli.plots.nbv import plot_decision, plot_q_vs_discovered

    params = {"world_source": world_source, **res.parameters}
    prov = provenance(parameters=params)
    t = res.table
    with atomic_dir(
        output, command="explore", inputs=[world_source, res.parameters.get("model")], parameters=params
    ) as tmp:
        if config:
            write_config(tmp)
        grid = res.map_grid
        grid.metadata["provenance"] = prov
        save_grid_npz(grid, tmp / "map.npz")
        write_ot(tmp / "map.ot", res.mapper.to_octree_nodes(), res=res.mapper.res, provenance=prov)
        save_stats_npz(res.stats.result(), tmp / "stats.npz", prov)
        st = np.array(res.stamps_ns, dtype=np.int64)
        write_tum(
            tmp / "trajectory.tum", Trajectory.from_matrices(np.stack(res.true_poses), st, "explore"), prov
        )
        write_tum(
            tmp / "trajectory_mapping.tum",
            Trajectory.from_matrices(np.stack(res.mapping_poses), st, "explore"),
            prov,
        )
        with atomic_path(tmp / "stops.txt") as f:
            f.write_text(
                "# mapqual explore: visited poses (x y yaw), replay with simulate --experiment stops\n"
                + "".join(f"{x:.6f} {y:.6f} {yaw:.6f}\n" for x, y, yaw in zip(t["x"], t["y"], t["yaw"]))
            )
        write_table_csv(t, tmp / "steps.csv", {"provenance": prov})
        summary = {
            "stop_reason": res.stop_reason,
            "goals": int(len(t["stop"]) - 1),
            "final_discovered": float(t["discovered"][-1]),
            "final_Q": float(t["Q"][-1]),
            "quality": res.quality.as_dict() if res.quality else None,
            "path_length": float(t["travelled"][-1]),
            "mean_decision_seconds": _nanmean(t["decision_seconds"]),
            "seconds": res.seconds,
            "sweeps": len(res.stamps_ns),
            "provenance": prov,
        }
        write_json(tmp / "summary.json", summary)
        plot_q_vs_discovered(
            tmp / "q_vs_discovered.png", t, f"{res.parameters['explore']['policy']} in {world.name}"
        )
        if res.last_plan is not None:
            plot_decision(
                tmp / "last_decision.png",
                res.last_plan.ground,
                res.last_plan.steps[0],
                f"{res.parameters['explore']['policy']} in {world.name}",
                "mapqual explore",
            )
        if bag:
            from mapqual.core.sim.lidar import LidarSimulator
            from mapqual.formats.recordings.sim_bag import write_simulation_bag

            sim = LidarSimulator(
                world.mesh, res.parameters["explore"]["sensor"], res.parameters["explore"]["mount_height"]
            )
            run = _RecordedRun(sim, res.frames)
            write_simulation_bag(
                tmp / "run.mcap",
                run,
                "ros2",
                None,
                {"producer": "mapqual explore", "provenance": prov},
                rosbag2_version=rosbag2_version,
            )


class _RecordedRun:
    """Recorded sweeps shaped like a `sim_experiments.Experiment` for `write_simulation_bag`."""

    def __init__(self, simulator, frames) -> None:
        self.simulator, self.frames = simulator, frames

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)


# ----------------------------------------------------------------------- compare-policies
def _floats(text: str, what: str) -> list[float]:
    from mapqual.core.base.errors import ConfigError

    try:
        return [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ConfigError(f"{what} must be a comma-separated list of numbers; got {text!r}") from None


@click.command("compare-policies", context_settings=CONTEXT_SETTINGS)
@config_file_option()
@click.option(
    "--world",
    "worlds",
    multiple=True,
    type=click.Path(exists=True),
    help="A world folder or mesh (repeatable).",
)
@click.option(
    "--suite",
    default=None,
    help="Generated worlds: 'thesis' (3 distributions x 4 assets) or 'small' (poisson-cluster x 4 assets).",
)
@click.option(
    "--count",
    type=int,
    default=50,
    show_default=True,
    help="Suite: assets per world (the thesis' sparse worlds).",
)
@click.option("--size", type=float, default=60.0, show_default=True, help="Suite: world side (m).")
@click.option("--world-seed", type=int, default=0, show_default=True, help="Suite: world generation seed.")
@click.option(
    "--policies",
    default=None,
    help="Comma-separated policies [default: the thesis' seven, " + ",".join(THESIS_POLICIES) + ", and "
    "quality with --model].",
)
@click.option(
    "--gains",
    default=None,
    help="Comma-separated gains the gain policies run with, point and/or path: each gain is a "
    "policy variant (POLICY+path in the tables) [default: --gain's].",
)
@click.option("--noise-levels", default="0,1,2", show_default=True, help="Localisation noise levels.")
@click.option(
    "--seeds",
    "--runs",
    "runs",
    type=int,
    default=3,
    show_default=True,
    help="Runs (start pose and noise seeds) per (world, noise level, policy); tests.csv pairs them.",
)
@click.option(
    "--alpha-sweep",
    default="0,0.1,0.5,1",
    show_default=True,
    help="alpha values tried for the statistics policies.",
)
@study_planner_options
@explore_options
@click.option(
    "--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT (default: a local cluster)."
)
@click.option(
    "--workers", type=int, default=None, help="Local cluster worker processes (default: one per core)."
)
@click.option("--serial", is_flag=True, help="Run in this process, without Dask.")
@click.option(
    "--dashboard",
    is_flag=True,
    help="Run the local cluster's Dask dashboard (on 127.0.0.1 only) and print its address.",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="STUDY folder (resumable).",
)
def compare_policies(
    worlds,
    suite,
    count,
    size,
    world_seed,
    policies,
    gains,
    noise_levels,
    runs,
    alpha_sweep,
    scheduler,
    workers,
    serial,
    dashboard,
    output,
    **kw,
):
    """Compare exploration policies: Q against discovered space (thesis Fig. 6.2), resumable.

    Writes STUDY/study.json and tasks/ (the runner), runs.csv, curves.csv,
    path_curves.csv, policy_table.csv, tests.csv (each policy against each baseline, paired
    over seeds, worlds and noise levels: AUC differences, bootstrap interval, p-value),
    alpha_sweep.csv, q_vs_discovered.png, q_vs_path.png, alpha_sweep.png, summary.json.
    """
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.nbv.planner import DEFAULT_ALPHA
    from mapqual.core.nbv.study import policy_tasks, world_entries
    from mapqual.core.runner import run_tasks, unsaved_tasks
    from mapqual.formats.products.study_folder import StudyFolder
    from mapqual.formats.products.study_inputs import check_policy_tasks, exploration_task, policy_inputs

    if serial and dashboard:
        raise ConfigError("--serial runs without Dask, so it has no dashboard: drop --dashboard or --serial")
    model = kw.pop("model")
    model_group = kw.pop("model_group")
    if policies is None:
        pols = list(THESIS_POLICIES) + [n for n, p in POLICIES.items() if p.needs_predictor and model]
    else:
        pols = [p.strip() for p in policies.split(",") if p.strip()]
    gain = kw.pop("gain", "point")  # --gain (explore's option): the study's gain unless --gains
    gain_list = [g.strip() for g in gains.split(",") if g.strip()] if gains is not None else [gain]
    needing = [p for p in pols if p in POLICIES and POLICIES[p].needs_predictor]
    if needing and model is None:
        raise ConfigError(f"--policies includes {needing[0]!r}: give --model")
    alpha = kw.pop("alpha")
    default_alpha = DEFAULT_ALPHA if alpha is None else alpha
    levels = [int(v) if float(v).is_integer() else v for v in _floats(noise_levels, "--noise-levels")]
    alphas = _floats(alpha_sweep, "--alpha-sweep") if alpha_sweep.strip() else []
    seed = kw.pop("seed")
    explore = {k: (list(v) if isinstance(v, tuple) else v) for k, v in kw.items()}
    for k in ("motion", "gain", "speed", "sweep_every"):  # at their defaults: the digests of studies
        if explore.get(k) == field_default(ExploreConfig, k):  # made before these options stay
            del explore[k]
    if model is not None:
        explore["model"] = str(Path(model).resolve())
    if model_group is not None:  # only when given: the digests of studies without it stay as they were
        explore["model_group"] = model_group
    entries = world_entries(worlds, suite, count, size, world_seed)
    tasks = policy_tasks(
        entries, pols, levels, runs, alphas, default_alpha, explore, seed, check=False, gains=gain_list
    )
    params = {
        "worlds": entries,
        "policies": pols,
        **({"gains": gain_list} if gain_list != ["point"] else {}),  # absent: the digests of older studies
        "noise_levels": levels,
        "runs": runs,
        "alphas": alphas,
        "default_alpha": default_alpha,
        "explore": explore,
        "seed": seed,
    }
    todo = unsaved_tasks(tasks, StudyFolder(output), params)  # a resume reads and checks what is left
    inputs = policy_inputs(todo)  # the world folders and model, read here: sent to the workers
    check_policy_tasks(todo, inputs)
    with ui.progress_bar(f"compare-policies: {len(tasks)} runs", len(tasks)) as advance:
        state = {"done": None}

        def progress(done, total):
            if state["done"] is None:
                advance(done)
            else:
                advance(done - state["done"])
            state["done"] = done

        results = run_tasks(
            tasks,
            exploration_task,
            StudyFolder(output),
            parameters=params,
            scheduler=scheduler,
            workers=workers,
            serial=serial,
            progress=progress,
            dashboard=ui.note if dashboard else None,
            inputs=inputs,
            on_warning=ui.warn,
        )
    if results.replaced:
        ui.warn(
            f"{len(results.replaced)} task files in {output} belonged to another study and were recomputed"
        )
    write_study_outputs(output, results, default_alpha, params)


def write_study_outputs(output: Path, results, default_alpha: float, params: dict) -> None:
    import numpy as np

    from mapqual.core.base.provenance import provenance
    from mapqual.core.nbv.significance import paired_tests
    from mapqual.core.nbv.study import (
        D_GRID,
        best_alpha,
        curve_bands,
        path_grid,
        policy_summary,
        run_rows,
        study_tables,
    )
    from mapqual.formats.files.atomic import write_json
    from mapqual.formats.products.study_table import write_table_csv
    from mapqual_cli.plots.nbv import plot_alpha_sweep, plot_policy_bands

    prov = provenance(parameters=params)
    q_norm = params.get("explore", {}).get("q_norm", "thesis")
    tables, q_bounds = study_tables(results, q_norm)
    by_path = path_grid(tables.values())
    rows = run_rows(results, q_norm, by_path)
    scalar = [k for k in rows[0] if k not in ("curve", "path_curve")]
    write_table_csv(
        {k: np.array([r[k] for r in rows]) for k in scalar}, output / "runs.csv", {"provenance": prov}
    )
    curves = {
        "task": np.repeat([r["task"] for r in rows], len(D_GRID)),
        "discovered": np.tile(D_GRID, len(rows)),
        "Q": np.concatenate([r["curve"] for r in rows]),
    }
    write_table_csv(curves, output / "curves.csv", {"provenance": prov})
    path_curves = {
        "task": np.repeat([r["task"] for r in rows], len(by_path)),
        "path_length": np.tile(by_path, len(rows)),
        "Q": np.concatenate([r["path_curve"] for r in rows]),
    }
    write_table_csv(path_curves, output / "path_curves.csv", {"provenance": prov})
    tests = paired_tests(tables, results.meta, default_alpha)
    if tests:  # no row without a baseline and another policy in the study
        write_table_csv(
            {k: np.array([r[k] for r in tests]) for k in tests[0]}, output / "tests.csv", {"provenance": prov}
        )
    summary = policy_summary(rows)

    def swept(r) -> bool:  # a statistics policy (any gain), whose alpha compare-policies sweeps
        return r["policy"].split("+")[0] in ALPHA_POLICIES

    main = [r for r in summary if not swept(r) or np.isclose(r["alpha"], default_alpha)]
    cols = list(summary[0])
    write_table_csv(
        {k: np.array([r[k] for r in main]) for k in cols}, output / "policy_table.csv", {"provenance": prov}
    )
    sweep = [r for r in summary if swept(r)]
    if sweep:
        write_table_csv(
            {k: np.array([r[k] for r in sweep]) for k in cols},
            output / "alpha_sweep.csv",
            {"provenance": prov},
        )
        plot_alpha_sweep(output / "alpha_sweep.png", summary)
    bands = curve_bands(rows, default_alpha)
    plot_policy_bands(output / "q_vs_discovered.png", bands, D_GRID)
    path_bands = curve_bands(rows, default_alpha, key="path_curve")
    plot_policy_bands(output / "q_vs_path.png", path_bands, by_path, xlabel="travelled path length (m)")
    best, per_alpha = best_alpha(summary)
    write_json(
        output / "summary.json",
        {
            "runs": len(rows),
            "q_norm": q_norm,
            "q_bounds": q_bounds,  # thesis: eq. 6.5's min and max of each term over the study
            "default_alpha": default_alpha,
            "best_alpha": best,
            "mean_auc_per_alpha": {f"{a:g}": v for a, v in sorted(per_alpha.items())},
            "computed": len(results.computed),
            "reused": len(results.reused),
            "replaced": len(results.replaced),  # task files of another study, recomputed
            "table": main,
            "tests": tests,  # tests.csv's rows
            "provenance": prov,
        },
    )
    ui.result(best_alpha=best, policy_table=main)
    ui.summary_table(
        f"compare-policies -> {output} (best alpha {best})",
        [
            (
                r["type"],
                r["policy"],
                "" if np.isnan(r["alpha"]) else f"{r['alpha']:g}",
                r["runs"],
                *(f"{r[k]:.4f}" for k in ("Q@30", "Q@50", "Q@70", "auc")),
                f"{r['goals']:.1f}",
                f"{r['path_length']:.0f}",
            )
            for r in main
            if r["type"] == "all"
        ],
        ("type", "policy", "alpha", "runs", "Q@30", "Q@50", "Q@70", "AUC", "goals", "path m"),
        key="policies",  # --json: all of policy_table.csv's rows are in "policy_table"
    )
    if tests:
        top = "all" if any(r["world_type"] == "all" for r in tests) else None
        ui.summary_table(
            f"{output}/tests.csv: paired AUC differences (p: exact sign-flip up to 16 pairs, else Wilcoxon)",
            [
                (
                    r["world_type"],
                    r["policy"],
                    r["baseline"],
                    r["n_pairs"],
                    ui.Value(r["auc_diff"], f"{r['auc_diff']:+.4f}"),
                    ui.Value(r["p_value"], f"{r['p_value']:.3g}"),
                    ui.Value(r["auc_by_path_diff"], f"{r['auc_by_path_diff']:+.4f}"),
                    ui.Value(r["auc_by_path_p_value"], f"{r['auc_by_path_p_value']:.3g}"),
                )
                for r in tests
                if top is None or r["world_type"] == top
            ],
            ("type", "policy", "baseline", "pairs", "AUC diff", "p", "AUC diff by path", "p by path"),
            key="tests",
        )
