"""`mapqual gen-world` and `mapqual simulate`: simulated worlds and lidar runs written as real bags."""

from __future__ import annotations

import time
from pathlib import Path

import click

from mapqual.core.sim.config import ExperimentConfig  # light: no numpy
from mapqual_cli import CONTEXT_SETTINGS, ui
from mapqual_cli.options import config_option, rosbag2_version_option
from mapqual_cli.plots.previews import render_preview


# gen-world --------------------------------------------------------------------------------
@click.command("gen-world", context_settings=CONTEXT_SETTINGS)
@click.option("--asset", default="trees", show_default=True, help="rect | cross | helicoid | trees | mixed.")
@click.option(
    "--count",
    default=50,
    show_default=True,
    type=int,
    help="Number of assets (sparsity; the thesis used 50 and 100).",
)
@click.option("--size", default=60.0, show_default=True, type=float, help="Side of the square world (m).")
@click.option(
    "--distribution", default="poisson-cluster", show_default=True, help="poisson-cluster | uniform | grid."
)
@click.option("--seed", default=0, show_default=True, type=int, help="Random seed (same seed = same world).")
@click.option(
    "--wall-height", default=6.0, show_default=True, type=float, help="Height of the enclosing walls (m)."
)
@click.option(
    "--suite",
    default=None,
    help="'thesis': the 24 worlds (3 distributions x 4 assets x 50/100 assets) in -o/<name>/.",
)
@click.option(
    "--preview",
    type=click.Path(dir_okay=False),
    default=None,
    help="Top-down picture (PNG); with --suite, this file name inside every world folder.",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(file_okay=False),
    help="World folder (or the parent folder with --suite).",
)
def gen_world(asset, count, size, distribution, seed, wall_height, suite, preview, output):
    """Generate a simulation world: ground, walls and assets placed by a point process.

    Writes OUTPUT/world.ply (mesh), placements.csv (asset, model, x, y, z, yaw, sx, sy, sz,
    footprint) and world.json (parameters, seed, provenance).
    """
    from mapqual.core.base.errors import SimulationError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.sim import world as sim_world
    from mapqual.core.sim.world import generate_world, thesis_suite
    from mapqual.formats.files.atomic import write_json
    from mapqual.formats.products.world_folder import save_world
    from mapqual_cli import ui

    out = Path(output)
    if preview:
        ui.check_picture_path(out / Path(preview).name if suite is not None else preview, "--preview")
    if suite is not None:
        if suite != "thesis":
            raise SimulationError(f"--suite {suite!r}; the only suite is 'thesis'")
        ctx = click.get_current_context()
        given = [
            f"--{n.replace('_', '-')}"
            for n in ("asset", "count", "distribution", "wall_height")
            if ctx.get_parameter_source(n) == click.core.ParameterSource.COMMANDLINE
        ]
        if given:
            raise SimulationError(
                f"--suite thesis sets the assets, counts and distributions itself; {', '.join(given)} "
                "cannot apply: leave " + ("it" if len(given) == 1 else "them") + " out"
            )
        sim_world.check_world_size(size)  # before the bar: no bar is drawn above an error line
        total = len(sim_world.DISTRIBUTIONS) * len(sim_world.THESIS_COUNTS) * len(sim_world.ASSET_KINDS)
        with ui.progress_bar("generating the thesis worlds", total) as advance:
            worlds = thesis_suite(seed=seed, size=size, progress=advance)
        rows = []
        for w in ui.track(worlds, "writing worlds"):
            folder = save_world(
                w, out / w.name, provenance(parameters=w.parameters), [Path(preview).name] if preview else ()
            )
            if preview:
                render_preview(w, folder / Path(preview).name)
            rows.append((w.name, len(w.placements), w.mesh.n_triangles))
        write_json(
            out / "suite.json",
            {
                "suite": "thesis",
                "worlds": [r[0] for r in rows],
                "provenance": provenance(parameters={"seed": seed, "size": size}),
            },
        )
        ui.summary_table(f"thesis suite in {out}", rows, ("world", "assets", "triangles"), key="worlds")
        return
    world = generate_world(asset, count, size, distribution, seed, wall_height)
    inside = bool(preview) and Path(preview).resolve().parent == out.resolve()
    save_world(world, out, provenance(parameters=world.parameters), [Path(preview).name] if inside else ())
    if preview:
        render_preview(world, Path(preview))
    ui.summary_table(
        f"world {world.name}",
        [
            ("folder", out),
            ("assets", len(world.placements)),
            ("triangles", world.mesh.n_triangles),
            ("size", ui.num(size, "g", "m")),
            ("preview", ui.Value(preview, preview or "-")),
        ],
        outputs=[preview],
    )


def _parse_experiment(experiment: str, file: str | None):
    from mapqual.core.base.errors import SimulationError

    kind, _, inline = experiment.partition(":")
    path = inline or file
    if kind in ("waypoints", "stops") and not path:
        raise SimulationError(
            f"--experiment {kind} needs a FILE: '--experiment {kind} FILE' or '--experiment {kind}:FILE'"
        )
    if kind not in ("waypoints", "stops") and path:
        raise SimulationError(f"--experiment {kind} takes no FILE; got {path!r}")
    return kind, (Path(path) if path else None)


def _world_copy_path(bag: Path) -> Path:
    stem = bag.name[: -len(bag.suffix)] if bag.suffix in (".mcap", ".bag") else bag.name
    return bag.with_name(f"{stem}_world")


@click.command("simulate", context_settings=CONTEXT_SETTINGS)
@click.option(
    "--world",
    "world_path",
    required=True,
    type=click.Path(exists=True),
    help="World folder (gen-world) or mesh file.",
)
@click.option(
    "--sensor", default="os1-16", show_default=True, help="os1-16 | os1-64 | vlp-16 | bpearl | FILE.yaml."
)
@click.option(
    "--mount-height",
    default=0.6,
    show_default=True,
    type=float,
    help="Lidar height above the base frame (m).",
)
@config_option(
    ExperimentConfig, "kind", "--experiment", help="random | waypoints FILE | front | lat | stops FILE."
)
@click.argument("experiment_file", required=False)
@config_option(ExperimentConfig, "stops", "--stops", help="random: number of teleport stops.")
@config_option(
    ExperimentConfig, "scans_per_stop", "--scans-per-stop", help="random/stops: sweeps at each stop."
)
@config_option(ExperimentConfig, "speed", "--speed", help="waypoints/front/lat: driving speed (m/s).")
@config_option(ExperimentConfig, "yaw_rate", "--yaw-rate", help="waypoints: turning rate in place (rad/s).")
@config_option(
    ExperimentConfig, "line_length", "--line-length", help="front/lat: length of the straight line (m)."
)
@config_option(
    ExperimentConfig,
    "clearance",
    "--clearance",
    help="front/lat: closest distance to the asset footprint (m).",
)
@config_option(
    ExperimentConfig,
    "target",
    "--target",
    type=int,
    help="front/lat: asset index (default: the one nearest the centre).",
)
@config_option(
    ExperimentConfig, "robot_radius", "--robot-radius", help="Robot radius for free-space checks (m)."
)
@config_option(
    ExperimentConfig,
    "pose_noise_level",
    "--pose-noise-level",
    help="Localisation noise level 0, 1 or 2 (thesis Table 3.2).",
)
@config_option(
    ExperimentConfig,
    "noise_all_axes",
    "--noise-all-axes",
    is_flag=True,
    help="Perturb roll and pitch too (default: yaw only).",
)
@config_option(
    ExperimentConfig,
    "range_noise",
    "--range-noise/--no-range-noise",
    help="Thesis Table 3.1 range-noise mixture.",
)
@config_option(
    ExperimentConfig,
    "motion_during_sweep",
    "--motion-during-sweep",
    is_flag=True,
    help="Drives: the robot moves while the lidar turns, each column from its own pose (a skewed sweep, "
    "as a real lidar's; /tf records the poses along the sweep).",
)
@config_option(ExperimentConfig, "seed", "--seed", help="Random seed (same seed = byte-identical bag).")
@click.option(
    "--format",
    "fmt",
    default="ros2",
    show_default=True,
    type=click.Choice(["ros2", "ros1"]),
    help="ros2 (MCAP: NAME.mcap or a bag folder NAME) | ros1 (NAME.bag).",
)
@click.option(
    "--cloud-topic", default=None, help="PointCloud2 topic (default per sensor, e.g. /ouster/points)."
)
@rosbag2_version_option("the bag (--format ros2)")
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(),
    help="Bag: NAME.mcap (bare MCAP), NAME (ROS 2 bag folder) or NAME.bag (ROS 1).",
)
def simulate(
    world_path,
    sensor,
    mount_height,
    experiment,
    experiment_file,
    stops,
    scans_per_stop,
    speed,
    yaw_rate,
    line_length,
    clearance,
    target,
    robot_radius,
    pose_noise_level,
    noise_all_axes,
    range_noise,
    motion_during_sweep,
    seed,
    fmt,
    cloud_topic,
    rosbag2_version,
    output,
):
    """Simulate a lidar experiment in a world and write it as a real ROS bag.

    Beside the bag: NAME_world/ (the world, for reference grids) and BAG.json (provenance
    and counts).
    """
    from mapqual.core.base.errors import SimulationError
    from mapqual.core.base.provenance import library_versions, provenance
    from mapqual.core.sim.experiments import Experiment, ExperimentConfig
    from mapqual.core.sim.lidar import LidarSimulator, load_sensor
    from mapqual.formats.files.atomic import atomic_set, write_json
    from mapqual.formats.products.world_folder import load_world, save_world
    from mapqual.formats.recordings.sim_bag import write_simulation_bag

    out = Path(output)
    if fmt == "ros1" and out.suffix != ".bag":
        raise SimulationError(f"-o {out}: --format ros1 writes a ROS 1 bag, which must be named *.bag")
    if fmt == "ros2" and out.suffix == ".bag":
        raise SimulationError(
            f"-o {out}: *.bag means a ROS 1 bag; add --format ros1, or name the ROS 2 bag NAME.mcap or NAME "
            "(a folder)"
        )
    if out.is_dir() and any(out.iterdir()) and not (out / "metadata.yaml").exists():
        raise SimulationError(
            f"{out}: exists and is not a ROS 2 bag folder; refusing to replace it (choose a new -o)"
        )
    copy = _world_copy_path(out)
    if copy.exists() and (not copy.is_dir() or (any(copy.iterdir()) and not (copy / "world.json").exists())):
        raise SimulationError(
            f"{copy}: the world copy would replace a folder that is not a world folder (choose a new -o)"
        )
    if Path(
        str(out) + ".json"
    ).is_dir():  # checked up front: bag, world copy and sidecar are published together
        raise SimulationError(
            f"-o {out}: {out}.json is a folder where simulate writes the bag's sidecar; choose a new -o"
        )
    ins = [world_path, experiment_file, sensor if str(sensor).lower().endswith((".yaml", ".yml")) else None]
    ui.check_output_place(
        Path(str(out) + ".json"), "-o", out, inputs=ins
    )  # its folder exists or can be made, and is writable
    from mapqual.formats.files.ownership import check_replaceable

    check_replaceable(out, "-o", "mapqual-bag")  # never someone's recording
    from mapqual.formats.files.folder_lock import lock_beside

    click.get_current_context().with_resource(lock_beside(out))  # one run into -o at a time, until the end
    kind, file = _parse_experiment(experiment, experiment_file)
    world = load_world(world_path)
    model = load_sensor(sensor)
    cfg = ExperimentConfig(
        kind=kind,
        file=file,
        stops=stops,
        scans_per_stop=scans_per_stop,
        speed=speed,
        yaw_rate=yaw_rate,
        line_length=line_length,
        clearance=clearance,
        target=target,
        robot_radius=robot_radius,
        pose_noise_level=pose_noise_level,
        noise_all_axes=noise_all_axes,
        range_noise=range_noise,
        motion_during_sweep=motion_during_sweep,
        seed=seed,
    )
    params = {
        "world": str(world_path),
        "world_name": world.name,
        "sensor": model.as_dict(),
        "mount_height": mount_height,
        "experiment": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(cfg).items()},
        "format": fmt,
        "cloud_topic": cloud_topic,
        **({"rosbag2_version": rosbag2_version} if fmt == "ros2" else {}),
    }
    exp = Experiment(world, LidarSimulator(world.mesh, model, mount_height), cfg)
    record = {"producer": "mapqual simulate", "parameters": params, "versions": library_versions()}
    t0 = time.perf_counter()
    with atomic_set() as stage:  # bag, world copy and sidecar: all published, or none
        with ui.progress_bar(f"simulating {kind} ({model.name})", len(exp)) as advance:
            counts = write_simulation_bag(
                stage(out), exp, fmt, cloud_topic, record, advance, rosbag2_version=rosbag2_version
            )
        wall = time.perf_counter() - t0
        prov = provenance(parameters=params)
        save_world(world, stage(copy), prov)
        write_json(
            stage(Path(str(out) + ".json")),
            {"bag": out.name, "world": copy.name, **counts, "provenance": prov},
        )
    world_copy = copy
    if fmt == "ros2":
        ui.result(rosbag2_version=rosbag2_version)
    ui.summary_table(
        f"simulated {kind} in {world.name}",
        [
            ("bag", out),
            ("format", ui.Value(fmt, f"{fmt} (rosbag2 version {rosbag2_version})" if fmt == "ros2" else fmt)),
            ("scans", counts["scans"]),
            ("points", counts["points"]),
            ("cloud topic", counts["cloud_topic"]),
            ("sim duration", ui.num(len(exp) / model.rate_hz, ".1f", "s")),
            ("wall time", ui.num(wall, ".1f", "s")),
            ("scans/s", ui.num(counts["scans"] / max(wall, 1e-9), ".0f", key="scans_per_s")),
            ("world copy", world_copy),
        ],
        outputs=[out, world_copy, Path(str(out) + ".json")],
    )
