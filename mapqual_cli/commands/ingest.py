"""``mapqual ingest SOURCE -o LOG``: any recording -> mapqual's scan log.

Also the shared ingest options: commands that read scans on the fly (build-map, stats, ...)
decorate themselves with `ingest_options` and call `options_from_kwargs(kwargs)` so that
every command accepts exactly the same flags with the same meaning.
"""

from __future__ import annotations

import click

from mapqual_cli import CONTEXT_SETTINGS

INGEST_KEYS = (
    "cloud_topic",
    "fixed_frame",
    "pose",
    "extrinsics",
    "start",
    "end",
    "every",
    "max_pose_gap",
    "motion_filter",
    "min_translation",
    "min_rotation",
    "max_yaw_rate",
    "pose_noise_level",
    "noise_axes",
    "seed",
    "transform",
)


def ingest_options(fn):
    """Click decorator adding the ingest options (thesis §3.1.1, §3.2.2, Table 3.2; issue 2) to a command."""
    opts = [
        click.option(
            "--cloud-topic",
            default=None,
            metavar="TOPIC",
            help="PointCloud2 topic (default: the bag's only PointCloud2 topic).",
        ),
        click.option(
            "--fixed-frame", default="map", show_default=True, help="Frame the scans are expressed in."
        ),
        click.option(
            "--pose",
            default="tf",
            show_default=True,
            metavar="SOURCE",
            help="Sensor pose source: tf | odom:TOPIC | pose:TOPIC | tum:FILE | kitti:FILE[,TIMES].",
        ),
        click.option(
            "--extrinsics",
            default=None,
            metavar="T",
            help="Sensor->base override: a transform file, 'x y z qx qy qz qw' or 'x y z roll pitch yaw'.",
        ),
        click.option(
            "--start",
            type=float,
            default=None,
            metavar="S",
            help="Skip scans before S seconds from the first message.",
        ),
        click.option(
            "--end",
            type=float,
            default=None,
            metavar="S",
            help="Stop after S seconds from the first message.",
        ),
        click.option("--every", type=int, default=1, show_default=True, help="Keep one scan in N."),
        click.option(
            "--max-pose-gap",
            type=float,
            default=0.1,
            show_default=True,
            metavar="S",
            help="Largest gap between the two poses a scan's pose is interpolated from.",
        ),
        click.option(
            "--motion-filter/--no-motion-filter",
            default=False,
            show_default=True,
            help="Keep a scan only if the sensor moved or turned enough since the last kept one.",
        ),
        click.option(
            "--min-translation",
            type=float,
            default=0.005,
            show_default=True,
            metavar="M",
            help="Motion filter: minimum translation (m).",
        ),
        click.option(
            "--min-rotation",
            type=float,
            default=0.0043,
            show_default=True,
            metavar="RAD",
            help="Motion filter: minimum rotation (rad).",
        ),
        click.option(
            "--max-yaw-rate",
            type=float,
            default=None,
            metavar="RAD/S",
            help="Turning filter: drop scans whose yaw rate exceeds this.",
        ),
        click.option(
            "--pose-noise-level",
            type=click.IntRange(0, 2),
            default=0,
            show_default=True,
            help="Localisation noise (thesis Table 3.2): 0 none, 1 = 5 mm/0.005 rad, 2 = 5 cm/0.01 rad.",
        ),
        click.option(
            "--noise-axes",
            type=click.Choice(["yaw", "rpy"]),
            default="yaw",
            show_default=True,
            help="Orientation noise on yaw only (reference code) or roll, pitch and yaw.",
        ),
        click.option(
            "--seed", type=int, default=0, show_default=True, help="Seed of the localisation noise."
        ),
        click.option(
            "--transform",
            type=click.Path(dir_okay=False),
            default=None,
            metavar="FILE",
            help="Rigid transform (4x4 text or JSON, e.g. from mapqual align) applied to poses and points.",
        ),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def options_from_kwargs(kwargs: dict):
    """Pop the ingest options out of a command's ``kwargs`` and return an `IngestOptions`."""
    from mapqual.formats.sources.registry import IngestOptions

    vals = {k: kwargs.pop(k) for k in INGEST_KEYS if k in kwargs}
    axes = vals.pop("noise_axes", "yaw")
    return IngestOptions(noise_all_axes=(axes == "rpy"), **vals)


def summary_rows(summary, notes: dict | None = None) -> list[tuple]:
    """Rows of the ingest summary table (used by every command that ingests)."""
    s = summary
    rows = [("scans read", s.scans_read), ("scans kept", s.scans_kept)]
    rows += [(f"  scans dropped: {k}", v) for k, v in sorted(s.dropped.items())]
    rows += [("points read", s.points_read), ("points kept", s.points_kept)]
    rows += [(f"  points dropped: {k}", v) for k, v in sorted(s.points_dropped.items())]
    for k, v in (notes or {}).items():
        rows.append((f"note ({k})", v if len(v) < 300 else v[:297] + "..."))
    return rows


def check_output(source_path, output) -> None:
    """`check_scanlog_output` with the CLI's output-folder check (`ui.check_output_place`)."""
    from pathlib import Path

    from mapqual.formats.sources.ingest import check_scanlog_output
    from mapqual_cli import ui

    check_scanlog_output(
        source_path, output, lambda out: ui.check_output_place(out, "-o", inputs=[Path(source_path)])
    )


@click.command(context_settings=CONTEXT_SETTINGS)
@click.argument("source", type=click.Path())
@click.option(
    "-o", "--output", required=True, type=click.Path(dir_okay=False), help="Scan log to write (.mcap)."
)
@ingest_options
def ingest(source: str, output: str, **kwargs) -> None:
    """Turn a recording (ROS1/ROS2 bag, MCAP, scan graph, cloud folder) into a scan log.

    The scan log is an MCAP file with, per scan, the points in the fixed frame
    (/mapqual/cloud, PointCloud2) and the sensor pose (/mapqual/sensor_pose, PoseStamped).
    """
    from mapqual.formats.sources.ingest import write_source_to_scanlog
    from mapqual.formats.sources.registry import open_scan_source
    from mapqual_cli import ui

    options = options_from_kwargs(kwargs)
    check_output(source, output)
    src = open_scan_source(source, options)
    with ui.progress_bar("ingest", len(src)) as advance:
        out = write_source_to_scanlog(src, output, options, progress=advance)
    if src.summary.loss_note():  # shown with --quiet too: the output misses these scans
        ui.warn(f"{source}: {src.summary.loss_note()}")
    ui.summary_table(
        f"ingest {source} -> {out}", summary_rows(src.summary, getattr(src, "notes", {})), ("", "")
    )
