"""``mapqual eval-metrics``, ``mapqual extract-cuboids``, ``mapqual show-cuboid`` (thesis ch. 4).

eval-metrics compares a map with a reference cuboid by cuboid (Algorithm 1) and writes a
result folder; extract-cuboids writes the aligned cuboid arrays for other tools;
show-cuboid draws one cuboid of a result (or of a cuboids file).
"""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path

import click

from mapqual.core.quality.registry import DEFAULT_METRICS, EXTRA_METRICS, WD_SOLVERS  # light: no numpy
from mapqual.quality import evaluate  # light: numpy loads when it runs
from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.options import api_option

RESULT_FILES = ("cuboids.csv", "cuboids.parquet", "summary.json")


# --------------------------------------------------------------------------- loading
# The readers live in the API (`mapqual.inputs`); these print its warnings.
def load_reference(path, res: float | None, method: str = "exact", min_points: int = 1, bbox=None):
    """`mapqual.inputs.load_reference`, its warnings printed."""
    from mapqual.inputs import load_reference as read_reference
    from mapqual_cli import ui

    return read_reference(path, res, method, min_points, bbox, ui.warn)


def make_cuboids(
    map_path, ref_path, cuboid: float, z_offset: float, crop, method="exact", min_points=1, **read
):
    """`mapqual.inputs.make_cuboids`, its warnings printed, a cuboids file's tiling checked
    against the flags given (`_check_cuboids_file_options`); ``read``: its reading keywords
    (``classes``, ``returns``)."""
    from mapqual.inputs import make_cuboids as cuboids_of
    from mapqual_cli import ui

    return cuboids_of(
        map_path,
        ref_path,
        cuboid,
        z_offset,
        crop,
        method,
        min_points,
        warn=ui.warn,
        check_cuboids_file=cuboids_file_check(cuboid, z_offset),
        **read,
    )


def cuboids_file_check(cuboid: float, z_offset: float):
    """The ``check_cuboids_file`` hook of `mapqual.inputs.make_cuboids` for this command."""
    return lambda ref_path, ref: _check_cuboids_file_options(ref_path, ref, cuboid, z_offset)


def _check_cuboids_file_options(ref_path, ref, cuboid: float, z_offset: float) -> None:
    """A cuboids file brings its own tiling: options that would change it (or build a
    reference) cannot apply; refuse those given on the command line, unless they agree."""
    import math

    from mapqual.core.base.errors import ConfigError

    ctx = click.get_current_context(silent=True)
    if ctx is None:
        return

    def given(name: str) -> bool:
        src = ctx.get_parameter_source(name)
        return src is not None and src.name not in ("DEFAULT", "DEFAULT_MAP")

    bad = [
        f"--{n.replace('_', '-')}"
        for n in ("crop", "ref_method", "min_points")
        if n in ctx.params and given(n)
    ]
    if (
        "cuboid" in ctx.params
        and given("cuboid")
        and not math.isclose(float(cuboid), ref.cuboid, rel_tol=1e-9)
    ):
        bad.insert(0, f"--cuboid {cuboid:g}")
    if (
        "z_offset" in ctx.params
        and given("z_offset")
        and not math.isclose(float(z_offset), ref.z_offset, abs_tol=1e-9)
    ):
        bad.insert(1 if bad and bad[0].startswith("--cuboid") else 0, f"--z-offset {z_offset:g}")
    if bad:
        raise ConfigError(
            f"--reference {ref_path}: a cuboids file keeps its own tiling (cuboid {ref.cuboid:g} m, "
            f"z offset {ref.z_offset:g} m); {', '.join(bad)} cannot apply: leave "
            f"{'it' if len(bad) == 1 else 'them'} out, or extract the cuboids again with them"
        )


def _floats(values, what: str) -> tuple[float, ...]:
    from mapqual.core.base.errors import ConfigError

    out = []
    for v in values:
        for t in str(v).split(","):
            if t.strip():
                try:
                    out.append(float(t))
                except ValueError:
                    raise ConfigError(f"{what} {t!r}: expected a number") from None
    return tuple(out)


# --------------------------------------------------------------------------- eval-metrics
# Options that are keywords of `mapqual.evaluate` take their defaults from its signature
# (`api_option`); extract-cuboids shares the tiling options, so its cuboids are eval-metrics'.
def _crop_option(f):
    return api_option(
        evaluate,
        "crop",
        "--crop",
        nargs=6,
        type=float,
        metavar="XMIN YMIN ZMIN XMAX YMAX ZMAX",
        help="Keep only whole cuboids inside this box (m).",
    )(f)


def _las_filter_options(f):
    """--classes / --returns (as build-reference's) for a LAS/LAZ --map or --reference."""
    f = api_option(
        evaluate,
        "returns",
        "--returns",
        type=click.Choice(["all", "first", "last"]),  # mapqual.formats.clouds.survey.RETURNS
        help="LAS/LAZ --map or --reference: keep every return, only first or only last returns.",
    )(f)
    return api_option(
        evaluate,
        "classes",
        "--classes",
        type=str,
        metavar="C1,C2,...",
        help="LAS/LAZ --map or --reference: keep only these classification codes (e.g. 2,3,4,5).",
    )(f)


def _tiling_options(f):
    f = _crop_option(f)
    f = api_option(
        evaluate,
        "z_offset",
        "--z-offset",
        help="Height where the cuboid z tiling starts (m, a multiple of res).",
    )(f)
    f = api_option(
        evaluate, "cuboid", "--cuboid", help="Cuboid edge RES (m); RES/res must be an integer >= 2."
    )(f)
    f = api_option(
        evaluate,
        "ref_method",
        "--ref-method",
        type=click.Choice(["exact", "slices"]),
        help="Mesh voxelisation when REF is a mesh or world folder.",
    )(f)
    f = api_option(
        evaluate, "min_points", "--min-points", help="Points per occupied voxel when REF is a cloud."
    )(f)
    return f


@click.command("eval-metrics", context_settings=CONTEXT_SETTINGS)
@click.option(
    "--map",
    "map_path",
    type=click.Path(),  # a folder: a tiled map (build-map --tile), its tiles merged
    multiple=True,
    help="Map: .npz dense grid or OctoMap .ot/.bt, or a point cloud voxelised 0/1 at the reference's res "
    "(optional when REF is a cuboids file with rec). Repeat to score several maps on one common cuboid "
    "set (one table with a 'map' column; docs/quality.md).",
)
@click.option(
    "--reference",
    "ref_path",
    required=True,
    type=click.Path(),
    help="Reference grid .npz/.ot/.bt (build-reference), cuboids .npz (extract-cuboids), or a mesh / world "
    "folder / TLS cloud.",
)
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path), help="Result folder."
)
@_tiling_options
@api_option(
    evaluate,
    "occ_thresholds",
    "--occ-threshold",
    "occ",
    multiple=True,
    type=str,  # each value may be a comma list (`_floats`)
    help="p̂ (strict >); repeat or comma list.",
)
@api_option(
    evaluate,
    "reg_dists",
    "--reg-dist",
    "reg",
    multiple=True,
    type=str,
    help="d_r in metres; repeat or comma list.",
)
@api_option(
    evaluate,
    "metrics",
    "--metrics",
    "metric_names",
    default=",".join(DEFAULT_METRICS),  # evaluate's None = these, named in --help and the run's record
    help=f"Comma list of {','.join(DEFAULT_METRICS)} and extras {','.join(EXTRA_METRICS)}; or 'all'.",
)
@api_option(evaluate, "uwd_reg_m", "--uwd-reg-m", help="Marginal KL penalty of the unbalanced WD.")
@api_option(
    evaluate,
    "wd_accelerate",
    "--wd-accelerate",
    is_flag=True,
    help="Over-relaxed Sinkhorn: fewer iterations where the plain one converges slowly but steadily "
    "(about half the time on benchmarks/bench_metrics.py's tree map). Solves that do not converge "
    "are redone as POT; values differ from POT's sinkhorn2 only where POT stops unconverged after "
    "1000 iterations and the accelerated solve converged.",
)
@api_option(
    evaluate,
    "wd_solver",
    "--wd-solver",
    type=click.Choice(WD_SOLVERS),
    help="Wasserstein solver: 'pot' = POT's sinkhorn2 iteration with its 1000-iteration cap (the "
    "thesis' numbers; summary.json counts the capped solves); 'converged' = log-domain Sinkhorn run "
    "to POT's tolerance (marginal error 1e-9) without the cap (slower; iterations in wd_*_iter). "
    "See docs/quality.md.",
)
@api_option(
    evaluate,
    "workers",
    "--workers",
    help="Threads for the metric kernels [default: all cores]; with a tiled --map (build-map --tile): "
    "local Dask workers of one thread, one task per tile (docs/quality.md, \"Tiled maps\").",
)
@click.option(
    "--scheduler",
    default=None,
    help="With a tiled --map: Dask scheduler address tcp://HOST:PORT, one task per tile (default: a "
    "local cluster of --workers).",
)
@api_option(
    evaluate,
    "recentre",
    "--recentre",
    metavar="auto|none|'X Y Z'|FILE",
    help="Geo-referenced inputs: auto = map and reference must carry the same stored shift and CRS (a "
    "cloud takes the grid's); 'X Y Z' or FILE (its stored shift) = every input moved into that frame by "
    "whole voxels; none = compare as stored (docs/real-data.md).",
)
@_las_filter_options
@click.option(
    "--ply-metric", default=None, help="Colour the cuboid-centre PLY by this column [default: ahd@first p̂]."
)
@click.option(
    "--save-cuboids", is_flag=True, help="Also store the cuboid arrays (cuboids.npz) in the result."
)
@click.option("--no-plots", is_flag=True, help="Skip the PNG figures and the PLY.")
def eval_metrics(
    map_path,
    ref_path,
    output,
    cuboid,
    z_offset,
    crop,
    ref_method,
    min_points,
    occ,
    reg,
    metric_names,
    uwd_reg_m,
    wd_accelerate,
    wd_solver,
    workers,
    scheduler,
    recentre,
    classes,
    returns,
    ply_metric,
    save_cuboids,
    no_plots,
):
    """Local map quality: every metric per cuboid, map against reference (thesis Algorithm 1).

    Writes OUTPUT/cuboids.csv (+ .parquet), summary.json, cuboids_<metric>.ply and, for the
    first p̂ / d_r pair, heatmap_<metric>.png, distributions.png and correlation.png. With
    several --map, one table for all (a 'map' column), comparison.png and a PLY per map.
    """
    from mapqual.formats.files.atomic import check_result_dir

    maps = tuple(map_path)  # several --map: one common cuboid set (`mapqual.evaluate` given a list)
    map_path = maps[0] if len(maps) == 1 else None
    check_result_dir(output, "eval-metrics", [*maps, ref_path])  # before any work: never lose a file
    import numpy as np

    import mapqual
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.quality import metrics as M
    from mapqual.formats.files.atomic import atomic_dir, write_json
    from mapqual.formats.products.cuboid_file import save_cuboids as write_cuboids_file  # not the flag's name
    from mapqual.formats.products.study_table import parquet_available, write_table_csv, write_table_parquet
    from mapqual.quality import set_workers
    from mapqual_cli import ui

    t0 = time.perf_counter()
    set_workers(workers)  # checked first, as always; evaluate sets it again (the same)
    ps, ds = _floats(occ, "--occ-threshold"), _floats(reg, "--reg-dist")
    ms = M.check_metrics(metric_names)
    columns = M.metric_columns(ms, ps, ds)
    if ply_metric is not None and ply_metric not in columns:
        raise ConfigError(f"--ply-metric {ply_metric!r}: no such column; expected one of {columns}")
    tiled = _tiled_run(maps, workers, scheduler, save_cuboids, classes, returns)
    evaluate_fn = partial(_evaluate_tiled, scheduler=scheduler) if tiled else mapqual.evaluate
    with ui.api_progress() as progress:
        result = evaluate_fn(
            map_path if len(maps) < 2 else list(maps),
            ref_path,
            cuboid=cuboid,
            z_offset=z_offset,
            crop=crop,
            ref_method=ref_method,
            min_points=min_points,
            occ_thresholds=ps,
            reg_dists=ds,
            metrics=metric_names,
            uwd_reg_m=uwd_reg_m,
            wd_accelerate=wd_accelerate,
            wd_solver=wd_solver,
            workers=workers,
            recentre=recentre,
            classes=classes,
            returns=returns,
            progress=progress,
            on_warning=ui.warn,
            check_cuboids_file=cuboids_file_check(cuboid, z_offset),
        )
    if len(maps) > 1:
        args = (columns, ps, ds, ply_metric, save_cuboids, no_plots, t0)
        return _write_comparison(result, output, ref_path, *args)
    cset, rows, table = result.cuboids, result.table, result.table
    params, prov, counts = result.parameters, result.provenance, result.counts
    stats, inputs = result.statistics, result.inputs
    producer = f"mapqual {prov['versions'].get('mapqual', '')} eval-metrics"
    occ_obs = cset.occ & cset.observed
    first_nrec = np.asarray(table[f"n_rec@{M.fmt(ps[0])}"])
    output = Path(output)
    files = []
    with atomic_dir(output, command="eval-metrics", inputs=[map_path, ref_path], parameters=params) as tmp:
        write_table_csv(rows, tmp / "cuboids.csv", prov)
        files += ["cuboids.csv", "cuboids.csv.json"]  # the table and its provenance sidecar
        if parquet_available():
            write_table_parquet(rows, tmp / "cuboids.parquet", prov, categorical=("set",))
            files.append("cuboids.parquet")
        if save_cuboids:
            write_cuboids_file(cset, tmp / "cuboids.npz", params)
            files.append("cuboids.npz")
        corr = None
        if not no_plots and len(cset):
            from mapqual_cli.plots import metrics as P

            tag, tag2 = f"@{M.fmt(ps[0])}", f"@{M.fmt(ps[0])}@{M.fmt(ds[0])}"
            primary = [
                c
                for c in columns
                if "@" not in c or c.endswith(tag2) or c.endswith(tag) and c.count("@") == 1
            ]
            occ_cols = [c for c in primary if getattr(M.metric_of_column(c), "cuboid_set", None) == "occ"]
            files += [
                p.name
                for p in P.heatmaps(table, cset.index, primary, tmp, producer, cset.cuboid, cset.z_offset)
            ]
            if occ_cols and occ_obs.any():
                P.distributions(
                    table,
                    occ_obs,
                    occ_cols,
                    first_nrec,
                    np.asarray(table["n_gt"]),
                    tmp / "distributions.png",
                    producer,
                )
                corr = P.correlation(
                    table, occ_obs & (first_nrec > 0), occ_cols, tmp / "correlation.png", producer
                )
                files += ["distributions.png", "correlation.png"]
            metric = ply_metric or next((c for c in columns if c.startswith("ahd@")), columns[0])
            safe = metric.replace("@", "_at_")
            P.write_metric_ply(tmp / f"cuboids_{safe}.ply", cset.centers, rows[metric], metric, prov)
            files.append(f"cuboids_{safe}.ply")
        summary = {
            "inputs": inputs,
            "parameters": params,
            "counts": counts,
            "statistics": stats,
            "statistics_scope": result.summary["statistics_scope"],
            "occ_threshold_check": result.summary["occ_threshold_check"],
            "warnings": list(result.warnings),
            **({"tiled": result.summary["tiled"]} if "tiled" in result.summary else {}),  # per tile
            "correlation": corr,
            "grids": cset.metadata,
            "files": files + ["summary.json"],
            "seconds": round(time.perf_counter() - t0, 3),
            "provenance": prov,
        }
        write_json(tmp / "summary.json", summary)
    ui.result(counts=counts, statistics=stats, warnings=list(result.warnings), seconds=summary["seconds"])
    ui.summary_table(
        f"eval-metrics: {counts['cuboids']} cuboids ({counts['observed_u_occ']}/{counts['u_occ']} U_occ and "
        f"{counts['observed_u_empty']}/{counts['u_empty']} U_empty observed) → {output}",
        [
            (
                c,
                s.get("count", 0),
                *(f"{s[k]:.4g}" if k in s else "-" for k in ("mean", "median", "p10", "p90")),
            )
            for c, s in stats.items()
        ],
        ("metric", "cuboids", "mean", "median", "p10", "p90"),
        key="metrics",  # --json: the statistics at full precision are in "statistics"
    )


def _tiled_run(maps, workers, scheduler, save_cuboids, classes, returns) -> bool:
    """Whether eval-metrics runs per tile on Dask: one tiled --map (build-map --tile) with
    --workers or --scheduler (without them the tiles are merged into one grid, as before)."""
    from mapqual.core.base.errors import ConfigError
    from mapqual.formats.products.tiled_map import is_tiled_map

    tiled = len(maps) == 1 and is_tiled_map(maps[0])
    if scheduler is not None and not tiled:
        raise ConfigError("--scheduler applies to one tiled --map (build-map --tile); drop it")
    if not tiled or (workers is None and scheduler is None):
        return False
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers and --scheduler exclude each other (a scheduler has its own workers)")
    bad = [f for f, on in (("--save-cuboids", save_cuboids), ("--classes", classes is not None)) if on]
    bad += ["--returns"] if returns != "all" else []
    if bad:
        raise ConfigError(
            f"{', '.join(bad)}: not with a tiled --map run per tile; drop it, or drop --workers/--scheduler "
            "(the tiles are then merged into one grid)"
        )
    return True


def _evaluate_tiled(map_in, reference, *, scheduler, classes, returns, check_cuboids_file, **kwargs):
    """`mapqual.tiled_maps.evaluate_tiled` called as `mapqual.evaluate` is (the LAS filters and
    the cuboids-file check do not apply: `_tiled_run` refused them, evaluate_tiled refuses a
    cuboids file)."""
    import mapqual.tiled_maps as tiled_api

    return tiled_api.evaluate_tiled(map_in, reference, scheduler=scheduler, **kwargs)


def _write_comparison(result, output, ref_path, columns, ps, ds, ply_metric, save_cuboids, no_plots, t0):
    """eval-metrics with several --map (a `mapqual.MapComparison`): one cuboids.csv/.parquet
    for all (a ``map`` column first, the maps' rows in --map order, the same cuboids each),
    summary.json with per-map counts and statistics and the side-by-side medians,
    comparison.png, and per map a PLY (and with --save-cuboids a cuboids file)."""
    import re

    import numpy as np

    from mapqual.core.quality import metrics as M
    from mapqual.formats.files.atomic import atomic_dir, write_json
    from mapqual.formats.products.cuboid_file import save_cuboids as write_cuboids_file
    from mapqual.formats.products.study_table import parquet_available, write_table_csv, write_table_parquet
    from mapqual_cli import ui

    names, params, prov = result.names, result.parameters, result.provenance
    producer = f"mapqual {prov['versions'].get('mapqual', '')} eval-metrics"
    safe = {n: re.sub(r"[^A-Za-z0-9._-]+", "_", n) for n in names}
    files: list[str] = []
    inputs = [*(p for p in params["maps"] if p), ref_path]
    with atomic_dir(output, command="eval-metrics", inputs=inputs, parameters=params) as tmp:
        rows = result.table
        write_table_csv(rows, tmp / "cuboids.csv", prov)
        files += ["cuboids.csv", "cuboids.csv.json"]
        if parquet_available():
            write_table_parquet(rows, tmp / "cuboids.parquet", prov, categorical=("map", "set"))
            files.append("cuboids.parquet")
        for n in names if save_cuboids else ():
            cs = result.results[n].cuboids
            write_cuboids_file(cs, tmp / f"cuboids_{safe[n]}.npz", params | {"map_name": n})
            files.append(f"cuboids_{safe[n]}.npz")
        if not no_plots and len(result.cuboids):
            from mapqual_cli.plots import metrics as P

            tag, tag2 = f"@{M.fmt(ps[0])}", f"@{M.fmt(ps[0])}@{M.fmt(ds[0])}"
            primary = [
                c
                for c in columns
                if "@" not in c or c.endswith(tag2) or c.endswith(tag) and c.count("@") == 1
            ]
            tables = {n: result.results[n].table for n in names}
            sel = {}
            for n in names:
                cs = result.results[n].cuboids
                on = {"occ": cs.occ & cs.observed, "empty": ~cs.occ & cs.observed}
                sel[n] = {
                    c: on.get(getattr(M.metric_of_column(c), "cuboid_set", ""), on["occ"]) for c in primary
                }
            P.comparison(tables, sel, primary, tmp / "comparison.png", producer)
            files.append("comparison.png")
            metric = ply_metric or next((c for c in columns if c.startswith("ahd@")), columns[0])
            for n in names:
                cs = result.results[n].cuboids
                name = f"cuboids_{metric.replace('@', '_at_')}_{safe[n]}.ply"
                P.write_metric_ply(tmp / name, cs.centers, tables[n][metric], metric, prov)
                files.append(name)
        summary = {
            "inputs": result.inputs,
            "parameters": params,
            **result.summary,
            "warnings": list(result.warnings),
            "grids": {n: result.results[n].cuboids.metadata for n in names},
            "files": files + ["summary.json"],
            "seconds": round(time.perf_counter() - t0, 3),
            "provenance": prov,
        }
        write_json(tmp / "summary.json", summary)
    med = result.medians()
    counts = {n: result.results[n].counts for n in names}
    ui.result(
        maps=names,
        common_cuboids=len(result.cuboids),
        outside_map_grid=result.outside,
        counts=counts,
        medians=med,
        warnings=list(result.warnings),
        seconds=summary["seconds"],
    )
    ui.summary_table(
        f"eval-metrics: {len(names)} maps on {len(result.cuboids)} common cuboids → {output}; medians over "
        "each map's observed cuboids",
        [
            ("observed U_occ", *(counts[n]["observed_u_occ"] for n in names)),
            ("outside the map's grid", *(result.outside[n] for n in names)),
            *((c, *(f"{med[c][n]:.4g}" if np.isfinite(med[c][n]) else "-" for n in names)) for c in columns),
        ],
        ("metric", *names),
        key="medians_table",  # --json: the medians at full precision are in "medians"
    )


# --------------------------------------------------------------------------- extract-cuboids
@click.command("extract-cuboids", context_settings=CONTEXT_SETTINGS)
@click.option(
    "--map",
    "map_path",
    type=click.Path(),  # a folder: a tiled map (build-map --tile), its tiles merged
    default=None,
    help="Map (.npz, .ot, .bt); omit for reference-only cuboids.",
)
@click.option(
    "--reference",
    "ref_path",
    required=True,
    type=click.Path(),
    help="Reference grid .npz, or a mesh / world folder / cloud (needs --map).",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Cuboids file (.npz).",
)
@_tiling_options
@click.option(
    "--all", "keep_all", is_flag=True, help="Reference-only: keep U_empty cuboids too (default: U_occ only)."
)
@api_option(
    evaluate,
    "recentre",
    "--recentre",
    metavar="auto|none|'X Y Z'|FILE",
    help="Geo-referenced inputs, as eval-metrics: auto = map and reference must carry the same stored "
    "shift; 'X Y Z' or FILE = both moved into that frame; none = as stored.",
)
@_las_filter_options
def extract_cuboids(
    map_path,
    ref_path,
    output,
    cuboid,
    z_offset,
    crop,
    ref_method,
    min_points,
    keep_all,
    recentre,
    classes,
    returns,
):
    """Write the aligned cuboid pairs (C_gt, C_rec as (K, n, n, n) arrays) with indices,
    corners, set and observed flags; with --reference alone, the U_occ reference cuboids."""
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.quality.cuboids import extract_reference_cuboids
    from mapqual.formats.products.cuboid_file import is_cuboids_file, save_cuboids
    from mapqual_cli import ui

    if output.suffix.lower() != ".npz":
        raise ConfigError(f"-o {output}: cuboids files end in .npz")
    ui.check_output_place(output, "-o", inputs=[map_path, ref_path])
    from mapqual.formats.files.ownership import check_replaceable

    check_replaceable(output, "-o", "mapqual-cuboids")
    if map_path is None and str(ref_path).lower().endswith(".npz") and is_cuboids_file(Path(ref_path)):
        raise ConfigError(
            f"--reference {ref_path}: already a cuboids file (give --map to pair it with a map)"
        )
    from mapqual.inputs import las_filter_keywords

    las = las_filter_keywords([map_path, ref_path], classes, returns)
    if map_path is None and keep_all:
        ref = load_reference(ref_path, None)
        cset = extract_reference_cuboids(ref, cuboid, z_offset, crop, occupied_only=False)
    else:
        cset = make_cuboids(
            map_path, ref_path, cuboid, z_offset, crop, ref_method, min_points, recentre=recentre, **las
        )
    if not len(cset):
        raise ConfigError(
            f"--reference {ref_path}: no U_occ cuboid (no occupied reference voxel) in "
            f"{'the --crop box' if crop else 'the tiled box'}; nothing written"
        )
    params = {
        "map": map_path,
        "reference": ref_path,
        "cuboid": cset.cuboid,
        "z_offset": cset.z_offset,
        "crop": crop,
        "reference_only": cset.rec is None,
        "all": keep_all,
        "ref_method": ref_method,
        "min_points": min_points,
        **las,
    }
    save_cuboids(cset, output, params)
    ui.summary_table(
        f"extract-cuboids → {output}",
        [
            ("cuboids", len(cset)),
            ("n (voxels per edge)", cset.n),
            ("U_occ", int(cset.occ.sum())),
            ("U_empty", int((~cset.occ).sum())),
            ("observed", int(cset.observed.sum()) if cset.rec is not None else ui.Value(None, "-")),
            (
                "reconstruction",
                ui.Value(cset.rec is not None, "yes" if cset.rec is not None else "no (reference only)"),
            ),
        ],
    )


def _compared_map(summary: dict, result: Path, map_path):
    """For a result of several --map: (the map's name, its path), the map given as --map by its
    name in the result's ``map`` column or by its file; (None, --map) for a result of one map."""
    from mapqual.core.base.errors import ConfigError

    names = summary.get("maps")
    if not isinstance(names, list):
        return None, map_path
    inputs = summary.get("inputs")
    maps = inputs.get("maps") if isinstance(inputs, dict) else None
    paths: dict = maps if isinstance(maps, dict) else {}
    if map_path is not None and str(map_path) in names:
        return str(map_path), paths.get(str(map_path)) or map_path
    if map_path is not None:
        given = Path(map_path).resolve()
        for n in names:
            if (paths.get(n) and Path(paths[n]).resolve() == given) or given.as_posix().endswith("/" + n):
                return n, map_path
    raise ConfigError(
        f"{result} compares {len(names)} maps ({', '.join(names)}); choose the one to draw with --map (its "
        "name or its file)"
    )


# --------------------------------------------------------------------------- show-cuboid
@click.command("show-cuboid", context_settings=CONTEXT_SETTINGS)
@click.argument("result", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--at", "at", nargs=3, type=float, required=True, metavar="X Y Z", help="A point inside the cuboid (m)."
)
@click.option(
    "-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=Path), help="PNG to write."
)
@click.option(
    "--map",
    "map_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Override the map recorded in RESULT.",
)
@click.option(
    "--reference",
    "ref_path",
    type=click.Path(),
    default=None,
    help="Override the reference recorded in RESULT.",
)
@click.option(
    "--occ-threshold",
    type=float,
    default=None,
    help="p̂ of the thresholded row [default: the result's first].",
)
def show_cuboid(result, at, output, map_path, ref_path, occ_threshold):
    """Draw one cuboid: gt / rec / thresholded rec slices side by side (thesis Fig. 3.2).

    RESULT is an eval-metrics folder (its grids are re-read from the paths in
    summary.json, or from --map/--reference) or a cuboids .npz with a reconstruction.
    """
    import numpy as np

    from mapqual.core.base.errors import ConfigError, FormatError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.quality.cuboids import cuboid_cell_index
    from mapqual.formats.products.cuboid_file import is_cuboids_file, load_cuboids
    from mapqual.inputs import input_fingerprint
    from mapqual_cli import ui
    from mapqual_cli.plots import metrics as P

    ui.check_picture_path(output, "-o")
    if not np.all(np.isfinite(at)):
        raise ConfigError(f"--at {' '.join(map(str, at))}: the point must be finite (m)")
    if occ_threshold is not None:
        from mapqual.core.base.errors import MetricsError
        from mapqual.core.quality.metrics import _check_thresholds

        try:
            _check_thresholds((occ_threshold,), (0.05,))  # 0 < p̂ < 1, as eval-metrics
        except MetricsError as err:
            raise ConfigError(f"--occ-threshold: {err}") from err
    summary, row = {}, None
    if result.is_dir():
        sp = result / "summary.json"
        if not sp.is_file():
            raise ConfigError(f"{result}: not an eval-metrics result folder (no summary.json)")
        from mapqual.formats.files.text_file import read_json_file

        summary = read_json_file(sp, "eval-metrics summary")
        par = summary.get("parameters", {})
        try:
            cuboid, z_off = float(par.get("cuboid", 1.0)), float(par.get("z_offset", 0.0))
        except (AttributeError, TypeError, ValueError):
            raise FormatError(
                f"{sp}: 'parameters' lacks a numeric cuboid / z_offset (damaged summary?)"
            ) from None
        idx = cuboid_cell_index(np.array(at), cuboid, z_off)
        from mapqual.formats.products.study_table import read_table_csv

        name, map_path = _compared_map(summary, result, map_path)  # several --map: the one to draw
        if (result / "cuboids.csv").is_file():
            cols, _ = read_table_csv(result / "cuboids.csv")
            ix = np.array([cols[k] for k in ("ix", "iy", "iz")], dtype=np.int64).T.reshape(-1, 3)
            mine = (np.asarray(cols["map"]) == name) if name is not None and "map" in cols else True
            hit = np.flatnonzero((ix == idx).all(axis=1) & mine)
            if not hit.size:
                lo_m = ix.min(axis=0) * cuboid + np.array([0.0, 0.0, z_off])
                hi_m = (ix.max(axis=0) + 1) * cuboid + np.array([0.0, 0.0, z_off])
                raise ConfigError(
                    f"--at {' '.join(f'{v:g}' for v in at)}: no cuboid of {result} holds this point (its "
                    f"{len(ix)} cuboids span {ui.span(lo_m, hi_m)})"
                )
            row = {k: v[int(hit[0])] for k, v in cols.items()}
        if (result / "cuboids.npz").is_file() and not (map_path or ref_path):
            cset = load_cuboids(result / "cuboids.npz")
        else:
            inputs = summary.get("inputs", {}) if isinstance(summary.get("inputs"), dict) else {}
            mp = map_path or inputs.get("map")
            rp = ref_path or inputs.get("reference")
            if not rp or not (mp or is_cuboids_file(rp)):
                raise ConfigError(
                    f"{result}: summary.json does not name the map and reference; give --map and --reference"
                )
            prints = inputs["fingerprints"] if isinstance(inputs.get("fingerprints"), dict) else {}
            for key, given, path in (("map", map_path, mp), ("reference", ref_path, rp)):
                if not given and path and not Path(path).exists():
                    raise ConfigError(
                        f"{path}: the {key} of {result} no longer exists (moved or deleted?); pass "
                        f"--{key} with its new place"
                    )
                if not given and path and prints.get(key) and prints[key] != input_fingerprint(path):
                    raise ConfigError(
                        f"{path}: the {key} of {result} changed since eval-metrics ran (size or modification "
                        f"time differ); rerun eval-metrics, or pass --{key} to draw with this file anyway"
                    )
            lo = idx * cuboid + np.array([0.0, 0.0, z_off])
            method = par.get("ref_method") if par.get("ref_method") in ("exact", "slices") else "exact"
            min_pts = par.get("min_points") if isinstance(par.get("min_points"), int) else 1
            read = {k: par[k] for k in ("classes", "returns") if par.get(k)}  # the LAS filters it ran with
            cset = make_cuboids(mp, rp, cuboid, z_off, (*lo, *(lo + cuboid)), method, min_pts, **read)
        ps = par.get("occ_thresholds") or [0.8]
    elif is_cuboids_file(result):
        cset = load_cuboids(result)
        ps = [0.8]
    else:
        raise ConfigError(f"{result}: expected an eval-metrics result folder or a cuboids .npz file")
    if cset.rec is None:
        raise ConfigError(f"{result}: reference-only cuboids; nothing reconstructed to show")
    r = cset.find(at)
    p_hat = float(occ_threshold if occ_threshold is not None else ps[0])
    corner = cset.min_corner[r]
    title = (
        f"cuboid ({', '.join(str(int(i)) for i in cset.index[r])}) "
        f"min corner ({', '.join(f'{c:g}' for c in corner)}) m, {cset.set_labels[r]}"
    )
    if row:
        keys = [k for k in row if "@" in k or k in ("dkl", "wd_occ", "l1")]
        title += "\n" + "  ".join(f"{k}={float(row[k]):.3g}" for k in keys[:8] if row[k] != "")
    prov = provenance({"result": str(result), "at": at, "occ_threshold": p_hat})
    P.cuboid_slices(
        cset.gt[r],
        cset.rec[r],
        p_hat,
        output,
        title,
        f"mapqual {prov['versions'].get('mapqual', '')} show-cuboid",
    )
    ui.summary_table(
        f"show-cuboid → {output}",
        [
            ("cuboid index", tuple(int(i) for i in cset.index[r])),
            ("set", cset.set_labels[r]),
            ("observed", bool(cset.observed[r])),
            ("n_gt", int(cset.n_gt[r])),
        ],
    )
