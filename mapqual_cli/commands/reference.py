"""``mapqual build-reference`` (mesh / world / TLS clouds -> binary grid) and ``mapqual align``."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import click

from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.plots.previews import save_preview

GRID_SUFFIXES = (".npz", ".ot", ".bt")


def _save_grid(grid, out: Path) -> None:
    """``.npz`` dense grid, or an OctoMap tree (occupied = upper clamp, empty = lower clamp)."""
    suffix = out.suffix.lower()
    if suffix == ".npz":
        from mapqual.formats.products.grid_npz import save_grid_npz

        save_grid_npz(grid, out)
        return
    from mapqual.formats.octomap.tree_files import write_bt, write_ot

    (write_ot if suffix == ".ot" else write_bt)(out, grid, provenance=grid.metadata.get("provenance"))


@click.command("build-reference", context_settings=CONTEXT_SETTINGS)
@click.argument("sources", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Reference grid to write: .npz (dense grid with metadata), or .ot/.bt.",
)
@click.option(
    "--method",
    type=click.Choice(["exact", "slices"]),
    default="exact",
    show_default=True,
    help="Meshes: exact surface voxelisation, or the thesis' horizontal slices.",
)
@click.option("--res", type=float, default=0.1, show_default=True, help="Voxel edge (m).")
@click.option(
    "--transform",
    "transforms",
    multiple=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Rigid transform file per station (clouds, in file order) or per mesh; replaces PTX/E57 poses.",
)
@click.option(
    "--frame-transform",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="One transform applied to everything afterwards (e.g. written by `mapqual align`).",
)
@click.option(
    "--min-points", type=int, default=1, show_default=True, help="Clouds: points needed to occupy a voxel."
)
@click.option(
    "--crop",
    nargs=6,
    type=float,
    default=None,
    metavar="XMIN YMIN ZMIN XMAX YMAX ZMAX",
    help="Keep the voxels meeting this box (m).",
)
@click.option(
    "--outlier-removal",
    nargs=2,
    type=(int, float),
    default=None,
    metavar="K STD",
    help="Clouds: drop points whose mean distance to K neighbours exceeds mean + STD*std.",
)
@click.option(
    "--classes",
    default=None,
    metavar="C1,C2,...",
    help="LAS/LAZ sources: keep only these classification codes (e.g. 2,3,4,5: ground and vegetation).",
)
@click.option(
    "--returns",
    type=click.Choice(["all", "first", "last"]),  # mapqual.formats.clouds.survey.RETURNS
    default="all",
    show_default=True,
    help="LAS/LAZ sources: keep every return, only first returns or only last returns.",
)
@click.option(
    "--recentre",
    default="auto",
    show_default=True,
    metavar="auto|none|'X Y Z'|FILE",
    help="Subtract a shift after --frame-transform (UTM surveys): auto = the LAS offset or the "
    "bounding-box minimum rounded to 1 m, only beyond 10 km or half the key range; FILE = the shift "
    "stored in a grid of the same survey. Stored in the grid with the CRS (docs/real-data.md).",
)
@click.option("--pad", type=int, default=0, show_default=True, help="Empty voxels added around the grid box.")
@click.option(
    "--frame-id", default="map", show_default=True, help="Name of the reference frame stored in the grid."
)
@click.option(
    "--preview", type=click.Path(dir_okay=False, path_type=Path), help="Write a top-down PNG picture."
)
def build_reference(
    sources,
    output,
    method,
    res,
    transforms,
    frame_transform,
    min_points,
    crop,
    outlier_removal,
    classes,
    returns,
    recentre,
    pad,
    frame_id,
    preview,
):
    """Build a binary reference grid (1 occupied, 0 empty) from SOURCE...

    SOURCE is a mesh (STL/OBJ/PLY/OFF), a simulated world folder, or one or several
    point-cloud files (TLS / total-station stations: LAS/LAZ, E57, PTS, PTX, PCD, PLY, XYZ).
    Voxels follow OctoMap's keys, so the grid lines up with `mapqual build-map` maps.
    """
    from mapqual.core.base.errors import ConfigError, ReferenceError_
    from mapqual.formats.clouds.reference_sources import reference_from_path
    from mapqual.formats.products.transform_file import read_transform
    from mapqual_cli import ui

    if output.suffix.lower() not in GRID_SUFFIXES:
        raise ConfigError(
            f"-o {output}: unknown grid suffix {output.suffix!r}; expected one of {GRID_SUFFIXES}"
        )
    ui.check_output_place(output, "-o", inputs=[*sources, *transforms, frame_transform])
    from mapqual.formats.files.ownership import check_replaceable_map

    check_replaceable_map(output, "-o")
    if preview:
        ui.check_picture_path(preview, "--preview")
    from mapqual.formats.clouds.survey import parse_classes

    class_list = parse_classes(classes)
    Ts = [read_transform(p) for p in transforms]
    F_T = read_transform(frame_transform) if frame_transform else None
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        state: dict = {"advance": None, "done": 0}  # the bar's advance callback, voxels done

        def progress(done, total):  # the bar opens once voxelising starts (after all checks)
            if state["advance"] is None:
                state["advance"] = stack.enter_context(ui.progress_bar("voxelising triangles", total))
            state["advance"](done - state["done"])
            state["done"] = done

        try:
            grid = reference_from_path(
                list(sources),
                res,
                method=method,
                transforms=Ts,
                frame_transform=F_T,
                min_points=min_points,
                crop=crop,
                outlier_removal=outlier_removal,
                pad=pad,
                frame_id=frame_id,
                progress=progress,
                classes=class_list,
                returns=returns,
                warn=ui.warn,
                recentre=recentre,
            )
        except ReferenceError_ as err:  # name the source(s) when the message does not
            names = ", ".join(str(s) for s in sources)
            if not any(str(s) in str(err) for s in sources):
                raise ReferenceError_(f"{names}: {err}") from err
            raise
    elapsed = time.perf_counter() - t0
    from mapqual.core.sim.world import world_asset

    kinds = {world_asset(s) for s in sources}
    if len(kinds) == 1 and None not in kinds:  # simulator worlds of one type: the type travels with the grid
        grid.metadata["world_type"] = kinds.pop()
    grid.metadata["provenance"]["parameters"].update(
        sources=[str(s) for s in sources],
        transforms=[str(p) for p in transforms],
        frame_transform=None if frame_transform is None else str(frame_transform),
        classes=None if class_list is None else list(class_list),
        returns=returns,
        recentre=recentre,
    )
    from mapqual.formats.files.atomic import atomic_set

    with atomic_set() as stage:  # the grid and its preview: both published, or neither
        _save_grid(grid, stage(output))
        if preview:
            save_preview(
                grid,
                stage(preview),
                f"reference {output.name} — {grid.metadata['reference']['kind']}, res {res:g} m",
            )
    info = grid.metadata["reference"]
    d = grid.describe()
    Value = ui.Value  # cells: shown formatted, numbers in --json
    rows = [
        ("sources", Value([str(s) for s in sources], ", ".join(str(s) for s in sources))),
        ("kind", info["kind"]),
        ("method", info.get("method") if info["kind"] == "mesh" else None),
        ("res (m)", Value(res, f"{res:g}")),
        ("grid (voxels)", Value(list(d["shape"]), " x ".join(map(str, d["shape"])) + f" = {d['voxels']:,}")),
        ("voxels", d["voxels"]),
        ("box min (m)", Value(d["bbox_min"], " ".join(f"{v:.3f}" for v in d["bbox_min"]))),
        ("box max (m)", Value(d["bbox_max"], " ".join(f"{v:.3f}" for v in d["bbox_max"]))),
        (
            "occupied voxels",
            Value(d["occupied"], f"{d['occupied']:,} ({100.0 * d['occupied'] / max(d['voxels'], 1):.2f} %)"),
        ),
    ]
    rows = [r for r in rows if r[1] is not None]
    if info["kind"] == "mesh":
        rows.append(("triangles", ui.num(info["triangles"], ",")))
    else:
        rows += [
            ("stations", len(info["stations"])),
            ("points used", ui.num(info["points_used"], ",")),
            ("points cropped", ui.num(info["points_cropped"], ",")),
            ("points outliers", ui.num(info["points_outliers"], ",")),
        ]
        for f in info.get("las_filters", {}).get("files", []):  # what --classes / --returns kept, per file
            kept = [f"{f['points']:,} read"]
            if f["kept_by_classes"] is not None:
                kept.append(f"--classes {classes} kept {f['kept_by_classes']:,}")
            if f["kept_by_returns"] is not None:
                kept.append(f"--returns {returns} kept {f['kept_by_returns']:,}")
            rows.append((f"LAS filters ({f['file']})", ", ".join(kept)))
    geo = grid.metadata.get("georef") or {}
    if geo:  # --recentre: the shift subtracted and the CRS, as stored in the grid
        from mapqual.formats.clouds.georef import crs_name, shift_text

        rows.append(("recentred by (m)", Value(geo["shift"], f"{shift_text(geo['shift'])}: {geo['how']}")))
        rows.append(("CRS", crs_name(geo.get("crs"))))
    rows += [("time (s)", Value(elapsed, f"{elapsed:.2f}")), ("output", str(output))]
    if preview:
        rows.append(("preview", str(preview)))
    ui.summary_table("build-reference", rows, ("", ""), outputs=[preview])


@click.command("align", context_settings=CONTEXT_SETTINGS)
@click.argument("control", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Transform file to write (4x4 text; .json keeps residuals too).",
)
@click.option("--parent", default=None, help="Name of the destination frame, stored in the file.")
@click.option("--child", default=None, help="Name of the source frame, stored in the file.")
def align(control, output, parent, child):
    """Rigid transform (src -> dst) from >= 3 control-point pairs in CONTROL.csv.

    CSV header: name,x_src,y_src,z_src,x_dst,y_dst,z_dst (any order, extra columns
    ignored). Prints each pair's residual and the RMS; writes a transform file that
    ingest, build-map and build-reference accept (--transform / --frame-transform).
    """
    import numpy as np
    from rich.table import Table

    from mapqual.core.base.errors import ReferenceError_
    from mapqual.core.base.provenance import provenance
    from mapqual.core.base.transforms import matrix_to_quat, quat_to_euler
    from mapqual.core.reference.align import align_control_points
    from mapqual.formats.products.control_points import read_control_points
    from mapqual.formats.products.transform_file import write_transform
    from mapqual_cli import ui

    names, src, dst = read_control_points(control)
    try:
        al = align_control_points(names, src, dst)
    except ReferenceError_ as err:
        raise ReferenceError_(f"{control}: {err}") from err
    prov = provenance(parameters={"control": str(control)}, rms=al.rms)
    write_transform(
        output,
        al.transform,
        residuals=al.residuals.tolist(),
        parent=parent,
        child=child,
        provenance=prov,
        rms=al.rms,
        control_points=al.names,
    )
    roll, pitch, yaw = quat_to_euler(matrix_to_quat(al.transform[:3, :3]))
    t = al.transform[:3, 3]
    rpy = [float(np.degrees(v)) for v in (roll, pitch, yaw)]
    ui.result(
        transform=al.transform,
        control_points=[
            {"name": n, "src": src[i], "dst": dst[i], "residual_m": al.residuals[i]}
            for i, n in enumerate(al.names)
        ],
    )
    if ui.quiet() and not ui.json_mode():
        return
    table = Table(title=f"align {control.name}: residual per control point")
    for h in ("name", "src x y z", "dst x y z", "residual (m)"):
        table.add_column(h, justify="right" if h == "residual (m)" else "left")
    worst = int(np.argmax(al.residuals))
    for i, n in enumerate(al.names):
        r = f"{al.residuals[i]:.4f}"
        table.add_row(
            n,
            " ".join(f"{v:.3f}" for v in src[i]),
            " ".join(f"{v:.3f}" for v in dst[i]),
            f"[bold red]{r}[/]" if i == worst and len(names) > 3 else r,
        )
    table.add_row("[bold]RMS[/]", "", "", f"[bold]{al.rms:.4f}[/]")
    if not ui.json_mode():
        ui.console().print(table)
    ui.summary_table(
        "transform",
        [
            ("translation (m)", ui.Value(t, " ".join(f"{v:.4f}" for v in t))),
            ("roll pitch yaw (deg)", ui.Value(rpy, " ".join(f"{v:.4f}" for v in rpy))),
            ("pairs", len(names)),
            ("RMS (m)", ui.Value(al.rms, f"{al.rms:.4f}")),
            ("output", str(output)),
        ],
        ("", ""),
    )
