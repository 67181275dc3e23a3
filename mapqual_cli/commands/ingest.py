"""``mapqual ingest SOURCE -o LOG``: any recording -> mapqual's scan log.

Also the shared ingest options: commands that read scans on the fly (build-map, stats, ...)
decorate themselves with `ingest_options` and call `options_from_kwargs(kwargs)` so that
every command accepts exactly the same flags with the same meaning.
"""

from __future__ import annotations

import click

from mapqual.formats.sources.base import DESKEW, STAMPS, IngestOptions
from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.options import apply_options, config_option, field_default

INGEST_KEYS = (
    "cloud_topic",
    "fixed_frame",
    "pose",
    "extrinsics",
    "start",
    "end",
    "every",
    "max_pose_gap",
    "stamp",
    "motion_filter",
    "min_translation",
    "min_rotation",
    "max_yaw_rate",
    "pose_noise_level",
    "noise_axes",
    "seed",
    "transform",
    "origin",
    "classes",
    "returns",
    "recentre",
    "deskew",
    "point_time",
)
NOISE_AXES = {False: "yaw", True: "rpy"}  # --noise-axes value of IngestOptions.noise_all_axes


def ingest_options(fn):
    """Click decorator adding the ingest options (thesis §3.1.1, §3.2.2, Table 3.2; issue 2) to a command."""
    opts = [
        config_option(
            IngestOptions,
            "cloud_topic",
            "--cloud-topic",
            metavar="TOPIC",
            help="PointCloud2 topic (default: the bag's only PointCloud2 topic).",
        ),
        config_option(
            IngestOptions,
            "fixed_frame",
            "--fixed-frame",
            help="Frame the scans are expressed in; the clouds' own frame needs no TF (identity pose).",
        ),
        config_option(
            IngestOptions,
            "pose",
            "--pose",
            metavar="SOURCE",
            help="Sensor pose source: tf | odom:TOPIC | pose:TOPIC | tum:FILE | kitti:FILE[,TIMES] | "
            "static[:'x y z qx qy qz qw'] (one pose for every scan, identity when bare).",
        ),
        config_option(
            IngestOptions,
            "extrinsics",
            "--extrinsics",
            metavar="T",
            help="Sensor->base override: a transform file, 'x y z qx qy qz qw' or 'x y z roll pitch yaw'.",
        ),
        config_option(
            IngestOptions,
            "start",
            "--start",
            metavar="S",
            help="Skip scans before S seconds from the first message.",
        ),
        config_option(
            IngestOptions, "end", "--end", metavar="S", help="Stop after S seconds from the first message."
        ),
        config_option(IngestOptions, "every", "--every", help="Keep one scan in N."),
        config_option(
            IngestOptions,
            "max_pose_gap",
            "--max-pose-gap",
            metavar="S",
            help="Largest gap between the two poses a scan's pose is interpolated from.",
        ),
        config_option(
            IngestOptions,
            "stamp",
            "--stamp",
            type=click.Choice(list(STAMPS)),
            help="Scan time: the cloud's header stamp (its log time when zero) or the bag's log time.",
        ),
        config_option(
            IngestOptions,
            "motion_filter",
            "--motion-filter/--no-motion-filter",
            help="Keep a scan only if the sensor moved or turned enough since the last kept one.",
        ),
        config_option(
            IngestOptions,
            "min_translation",
            "--min-translation",
            metavar="M",
            help="Motion filter: minimum translation (m).",
        ),
        config_option(
            IngestOptions,
            "min_rotation",
            "--min-rotation",
            metavar="RAD",
            help="Motion filter: minimum rotation (rad).",
        ),
        config_option(
            IngestOptions,
            "max_yaw_rate",
            "--max-yaw-rate",
            metavar="RAD/S",
            help="Turning filter: drop scans whose yaw rate exceeds this.",
        ),
        config_option(
            IngestOptions,
            "pose_noise_level",
            "--pose-noise-level",
            type=click.IntRange(0, 2),
            help="Localisation noise (thesis Table 3.2): 0 none, 1 = 5 mm/0.005 rad, 2 = 5 cm/0.01 rad.",
        ),
        # noise_all_axes as a choice: its default follows the field (False -> yaw)
        config_option(
            IngestOptions,
            "noise_all_axes",
            "--noise-axes",
            default=NOISE_AXES[field_default(IngestOptions, "noise_all_axes")],
            type=click.Choice(list(NOISE_AXES.values())),
            help="Orientation noise on yaw only (reference code) or roll, pitch and yaw.",
        ),
        config_option(IngestOptions, "seed", "--seed", help="Seed of the localisation noise."),
        config_option(
            IngestOptions,
            "transform",
            "--transform",
            type=click.Path(dir_okay=False),
            metavar="FILE",
            help="Rigid transform (4x4 text or JSON, e.g. from mapqual align) applied to poses and points.",
        ),
        config_option(
            IngestOptions,
            "origin",
            "--origin",
            nargs=3,
            type=float,
            metavar="X Y Z",
            help="Cloud files: sensor origin of every scan; points as stored, the file's own pose ignored.",
        ),
        config_option(
            IngestOptions,
            "classes",
            "--classes",
            type=str,
            metavar="C1,C2,...",
            help="LAS/LAZ cloud files: keep only these classification codes (e.g. 2,3,4,5).",
        ),
        config_option(
            IngestOptions,
            "returns",
            "--returns",
            type=click.Choice(["all", "first", "last"]),  # mapqual.formats.clouds.survey.RETURNS
            help="LAS/LAZ cloud files: keep every return, only first or only last returns.",
        ),
        config_option(
            IngestOptions,
            "recentre",
            "--recentre",
            metavar="auto|none|'X Y Z'|FILE",
            help="Subtract a shift from every point and pose (UTM surveys): auto = the LAS offset or the "
            "bounding-box minimum rounded to 1 m, only beyond 10 km or half the key range; FILE = the shift "
            "stored in a grid or scan log of the same survey (docs/real-data.md).",
        ),
        config_option(
            IngestOptions,
            "deskew",
            "--deskew",
            type=click.Choice(list(DESKEW)),
            help="Bags: move each point by the pose at its own time (motion compensation); auto = when the "
            "clouds carry per-point times and the pose moves during a sweep (docs/real-data.md).",
        ),
        config_option(
            IngestOptions,
            "point_time",
            "--point-time",
            metavar="FIELD[:UNIT]",
            help="Bags: the per-point time field (unit s|ms|us|ns); default: the drivers' fields t, time, "
            "timestamp, offset_time, time_sec/time_nsec.",
        ),
    ]
    return apply_options(fn, opts)


def options_from_kwargs(kwargs: dict):
    """Pop the ingest options out of a command's ``kwargs`` and return an `IngestOptions`."""
    vals = {k: kwargs.pop(k) for k in INGEST_KEYS if k in kwargs}
    if isinstance(vals.get("classes"), str):  # "2,3,4,5" -> (2, 3, 4, 5)
        from mapqual.formats.clouds.survey import parse_classes

        vals["classes"] = parse_classes(vals["classes"])
    axes = vals.pop("noise_axes", NOISE_AXES[field_default(IngestOptions, "noise_all_axes")])
    return IngestOptions(noise_all_axes=(axes == NOISE_AXES[True]), **vals)


def summary_rows(summary, notes: dict | None = None, recentring=None) -> list[tuple]:
    """Rows of the ingest summary table (used by every command that ingests); ``recentring``
    (the source's, `mapqual.formats.clouds.georef.Recentring`) adds the shift when there is one."""
    from mapqual_cli.ui import Value, num

    s = summary
    rows = [("scans read", s.scans_read), ("scans kept", s.scans_kept)]
    if recentring is not None and (recentring.shifting or recentring.spec.mode != "auto"):
        from mapqual.formats.clouds.georef import crs_name, shift_text

        rec = recentring.record()
        rows.append(("recentred by (m)", Value(rec["shift"], f"{shift_text(rec['shift'])}: {rec['how']}")))
        if rec.get("crs"):
            rows.append(("CRS", crs_name(rec["crs"])))
    rows += [(f"  scans dropped: {k}", v) for k, v in sorted(s.dropped.items())]
    rows += [("points read", s.points_read), ("points kept", s.points_kept)]
    rows += [(f"  points dropped: {k}", v) for k, v in sorted(s.points_dropped.items())]
    if getattr(s, "point_time", ""):  # clouds with per-point times: what deskewing did
        rows += [
            ("sweeps deskewed", Value(s.sweeps_deskewed, f"{s.sweeps_deskewed} of {s.scans_kept}")),
            ("  per-point time", s.point_time),
            ("  largest correction", num(s.deskew_max_correction, ".3f", "m", key="deskew_max_correction_m")),
        ]
    for k, v in (notes or {}).items():
        rows.append((f"note ({k})", v if len(v) < 300 else Value(v, v[:297] + "...")))  # --json: all of it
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
    """Turn a recording (ROS1/ROS2 bag, MCAP, scan graph, cloud file or folder) into a scan log.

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
        f"ingest {source} -> {out}",
        summary_rows(src.summary, getattr(src, "notes", {}), getattr(src, "recentring", None)),
        ("", ""),
    )
