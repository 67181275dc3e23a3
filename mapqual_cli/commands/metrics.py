"""``mapqual eval-metrics``, ``mapqual extract-cuboids``, ``mapqual show-cuboid`` (thesis ch. 4, SPEC §5–6).

eval-metrics compares a map with a reference cuboid by cuboid (Algorithm 1) and writes a
result folder; extract-cuboids writes the aligned cuboid arrays for other tools;
show-cuboid draws one cuboid of a result (or of a cuboids file).
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from mapqual_cli import CONTEXT_SETTINGS

RESULT_FILES = ("cuboids.csv", "cuboids.parquet", "summary.json")


# --------------------------------------------------------------------------- loading
def load_map(path) -> VoxelGrid:  # noqa: F821
    """A map: ``.npz`` dense grid, or OctoMap ``.ot``/``.bt``."""
    from mapqual.core.base.errors import ConfigError, FormatError

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".npz":
        from mapqual.core.quality.cuboids import is_cuboids_file
        from mapqual.formats.products.grid_npz import load_grid_npz

        if is_cuboids_file(p):
            raise ConfigError(f"--map {p}: is a cuboids file; pass it as --reference instead")
        return load_grid_npz(p)
    if suffix in (".ot", ".bt"):
        try:
            from mapqual.formats.octomap.tree_files import read_octree
        except ImportError as err:  # pragma: no cover - depends on the tree
            raise FormatError(
                f"--map {p}: reading OctoMap files needs mapqual.formats.octomap.tree_files ({err})"
            ) from err
        grid = read_octree(p)
        if grid.metadata.get("trailing_bytes"):
            from mapqual_cli import ui

            ui.warn(
                f"--map {p}: {grid.metadata['trailing_bytes']} bytes after the OctoMap tree ignored "
                "(a damaged file, or several trees in one file?)"
            )
        return grid
    raise ConfigError(
        f"--map {p}: unknown map format {suffix!r}; expected .npz (dense grid), .ot or .bt (OctoMap)"
    )


def load_reference(path, res: float | None, method: str = "exact", min_points: int = 1, bbox=None):
    """A reference grid (``.npz``), a cuboids file (returns a CuboidSet), or a mesh / world
    folder / point cloud voxelised on the fly at ``res`` (cropped to ``bbox``, the map's box)."""
    from mapqual.core.base.errors import ConfigError

    p = Path(path)
    if p.suffix.lower() == ".npz":
        from mapqual.core.quality.cuboids import is_cuboids_file, load_cuboids
        from mapqual.formats.products.grid_npz import load_grid_npz

        return load_cuboids(p) if is_cuboids_file(p) else load_grid_npz(p)
    if res is None:
        raise ConfigError(
            f"--reference {p}: building a reference on the fly needs the map's resolution; give --map"
        )
    try:
        from mapqual.core.reference.reference_grid import reference_from_path
    except ImportError as err:  # pragma: no cover - depends on the tree
        raise ConfigError(
            f"--reference {p}: on-the-fly references need mapqual.core.reference.reference_grid ({err}); "
            "run `mapqual build-reference` first"
        ) from err
    from mapqual.core.base.errors import ReferenceError_
    from mapqual.core.reference.reference_grid import source_kind

    try:
        ref = reference_from_path(p, res, method=method, min_points=min_points, crop=bbox)
    except ReferenceError_ as err:
        if bbox is None or not str(err).startswith("--crop "):
            raise
        from mapqual_cli.ui import span

        raise ReferenceError_(
            f"--reference {p}: nothing of it lies in the map's box ({span(bbox[:3], bbox[3:])}): "
            "not the same frame, or not the same units (metres)?"
        ) from None
    if bbox is not None:
        _warn_on_scale(p, ref.metadata.get("reference", {}).get("source_bbox"), bbox)
    if bbox is not None and source_kind(p) in ("mesh", "world"):
        ref = _pad_to_box(ref, bbox)  # a mesh describes all space: off the surface is empty
    return ref


UNITS_RATIO = 100.0  # a source this many times larger (or smaller) than the map: mm vs m?


def _warn_on_scale(path, source_bbox, bbox) -> None:
    """Warn when an on-the-fly reference source and the map differ in size by more than
    `UNITS_RATIO` (largest extent): most likely different units (mm, cm, ft vs m)."""
    import numpy as np

    if not source_bbox:
        return
    src = float(np.max(np.subtract(source_bbox[1], source_bbox[0])))
    box = np.asarray(bbox, dtype=np.float64)
    mp = float(np.max(box[3:] - box[:3]))
    if src > 0 and mp > 0 and not (1.0 / UNITS_RATIO <= src / mp <= UNITS_RATIO):
        from mapqual_cli import ui

        ui.warn(
            f"--reference {path} spans {src:.4g} m, the map {mp:.4g} m ({src / mp:.3g}x): different units "
            "(mm, cm, ft vs m)? Only the part inside the map's box is compared"
        )


def _pad_to_box(grid, bbox):
    """The grid enlarged with empty (0) voxels to cover ``bbox`` (voxel boundaries)."""
    import numpy as np

    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid

    lo = np.minimum(np.round(np.asarray(bbox[:3]) / grid.res).astype(np.int64) + KEY_OFFSET, grid.origin_key)
    hi = np.maximum(
        np.round(np.asarray(bbox[3:]) / grid.res).astype(np.int64) + KEY_OFFSET, grid.origin_key + grid.shape
    )
    v = np.zeros(tuple(hi - lo), np.float32)
    o = grid.origin_key - lo
    v[o[0] : o[0] + grid.shape[0], o[1] : o[1] + grid.shape[1], o[2] : o[2] + grid.shape[2]] = np.nan_to_num(
        grid.values
    )
    return VoxelGrid(
        v, grid.res, lo, "binary", grid.frame_id, dict(grid.metadata) | {"padded_to": list(map(float, bbox))}
    )


def make_cuboids(map_path, ref_path, cuboid: float, z_offset: float, crop, method="exact", min_points=1):
    """The CuboidSet for (MAP, REF) as eval-metrics and extract-cuboids understand them."""
    from mapqual.core.base.errors import ConfigError, GridError
    from mapqual.core.quality.cuboids import CuboidSet, attach_map, extract_cuboids, extract_reference_cuboids

    grid = load_map(map_path) if map_path else None
    box = None if grid is None else (*grid.bbox_min, *grid.bbox_max)
    ref = load_reference(ref_path, grid.res if grid is not None else None, method, min_points, box)
    if isinstance(ref, CuboidSet):
        _check_cuboids_file_options(ref_path, ref, cuboid, z_offset)
        if not len(ref):
            raise ConfigError(f"--reference {ref_path}: the cuboids file holds no cuboid")
        if grid is None:
            return ref
        try:
            return attach_map(ref, grid)
        except GridError as err:  # name the files and their extents
            from mapqual_cli.ui import span

            lo = ref.min_corner.min(axis=0)
            hi = ref.min_corner.max(axis=0) + ref.cuboid
            raise GridError(
                f"--map {map_path} ({span(grid.bbox_min, grid.bbox_max)}) vs --reference {ref_path} "
                f"({span(lo, hi)}): {err}"
            ) from None
    if ref.kind in ("probability", "logodds"):
        from mapqual_cli import ui

        ui.warn(
            f"--reference {ref_path} is an occupancy map (kind {ref.kind!r}), not a reference grid (binary, from "
            "build-reference): its voxels above 0.5 count as the reference's occupied ones"
            + ("" if grid is None else "; --map and --reference swapped?")
        )
    if grid is None:
        return extract_reference_cuboids(ref, cuboid, z_offset, crop)
    if getattr(ref, "frame_id", None) and grid.frame_id != ref.frame_id:
        from mapqual_cli import ui

        ui.warn(
            f"--map {map_path} is in frame {grid.frame_id!r}, --reference {ref_path} in {ref.frame_id!r}; "
            "compared as if they were the same frame"
        )
    try:
        cs = extract_cuboids(grid, ref, cuboid, z_offset, crop)
    except GridError as err:  # name the files and their extents (non-overlap, resolution)
        from mapqual_cli.ui import span

        raise GridError(
            f"--map {map_path} ({span(grid.bbox_min, grid.bbox_max)}) vs --reference {ref_path} "
            f"({span(ref.bbox_min, ref.bbox_max)}): {err}"
        ) from None
    cs.metadata["inputs"] = {"map": str(Path(map_path).resolve()), "reference": str(Path(ref_path).resolve())}
    if cs.rec is None:  # pragma: no cover
        raise ConfigError("no reconstruction")
    return cs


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


def input_fingerprint(path) -> dict | None:
    """Size and modification time of an input file (None for a folder or a missing path):
    recorded in summary.json so show-cuboid can tell when a file changed since."""
    p = Path(path)
    if not p.is_file():
        return None
    st = p.stat()
    return {"bytes": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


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


def _set_workers(workers: int | None) -> None:
    if workers is None:
        return
    import numba

    from mapqual.core.base.errors import ConfigError

    if workers < 1:
        raise ConfigError(f"--workers must be >= 1; got {workers}")
    numba.set_num_threads(min(int(workers), numba.config.NUMBA_NUM_THREADS))


def cuboid_table(cset, metrics: dict) -> dict:
    """The cuboids.csv columns: identification, set, observed, counts, then the metrics."""
    import numpy as np

    corner = cset.min_corner
    t = {
        "cuboid_id": cset.ids,
        "ix": cset.index[:, 0],
        "iy": cset.index[:, 1],
        "iz": cset.index[:, 2],
        "x": corner[:, 0],
        "y": corner[:, 1],
        "z": corner[:, 2],
        "set": cset.set_labels,
        "observed": cset.observed.astype(bool),
        "n_gt": np.asarray(metrics["n_gt"]),
    }
    t.update({k: v for k, v in metrics.items() if k.startswith("n_rec@")})
    t.update({k: v for k, v in metrics.items() if k != "n_gt" and not k.startswith("n_rec@")})
    return t


# --------------------------------------------------------------------------- eval-metrics
def _crop_option(f):
    return click.option(
        "--crop",
        nargs=6,
        type=float,
        default=None,
        metavar="XMIN YMIN ZMIN XMAX YMAX ZMAX",
        help="Keep only whole cuboids inside this box (m).",
    )(f)


def _tiling_options(f):
    f = _crop_option(f)
    f = click.option(
        "--z-offset",
        type=float,
        default=0.0,
        show_default=True,
        help="Height where the cuboid z tiling starts (m, a multiple of res).",
    )(f)
    f = click.option(
        "--cuboid",
        type=float,
        default=1.0,
        show_default=True,
        help="Cuboid edge RES (m); RES/res must be an integer >= 2.",
    )(f)
    f = click.option(
        "--ref-method",
        type=click.Choice(["exact", "slices"]),
        default="exact",
        show_default=True,
        help="Mesh voxelisation when REF is a mesh or world folder.",
    )(f)
    f = click.option(
        "--min-points",
        type=int,
        default=1,
        show_default=True,
        help="Points per occupied voxel when REF is a cloud.",
    )(f)
    return f


@click.command("eval-metrics", context_settings=CONTEXT_SETTINGS)
@click.option(
    "--map",
    "map_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Map: .npz dense grid or OctoMap .ot/.bt (optional when REF is a cuboids file with rec).",
)
@click.option(
    "--reference",
    "ref_path",
    required=True,
    type=click.Path(),
    help="Reference grid .npz, cuboids .npz (extract-cuboids), or a mesh / world folder / TLS cloud.",
)
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path), help="Result folder."
)
@_tiling_options
@click.option(
    "--occ-threshold",
    "occ",
    multiple=True,
    default=("0.8",),
    show_default=True,
    help="p̂ (strict >); repeat or comma list.",
)
@click.option(
    "--reg-dist",
    "reg",
    multiple=True,
    default=("0.05",),
    show_default=True,
    help="d_r in metres; repeat or comma list.",
)
@click.option(
    "--metrics",
    "metric_names",
    default="cov,acc,ahd,kap,dkl,wd,l1",
    show_default=True,
    help="Comma list of cov,acc,ahd,kap,dkl,wd,l1 and extras fscore,ahd_dkl,uwd; or 'all'.",
)
@click.option(
    "--uwd-reg-m",
    type=float,
    default=1.0,
    show_default=True,
    help="Marginal KL penalty of the unbalanced WD.",
)
@click.option(
    "--wd-accelerate",
    is_flag=True,
    help="Over-relaxed Sinkhorn: fewer iterations where the plain one converges slowly but steadily "
    "(about half the time on benchmarks/bench_metrics.py's tree map). Solves that do not converge "
    "are redone as POT; values differ from POT's sinkhorn2 only where POT stops unconverged after "
    "1000 iterations and the accelerated solve converged.",
)
@click.option(
    "--workers", type=int, default=None, help="Threads for the metric kernels [default: all cores]."
)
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
    workers,
    ply_metric,
    save_cuboids,
    no_plots,
):
    """Local map quality: every metric per cuboid, map against reference (thesis Algorithm 1).

    Writes OUTPUT/cuboids.csv (+ .parquet), summary.json, cuboids_<metric>.ply and, for the
    first p̂ / d_r pair, heatmap_<metric>.png, distributions.png and correlation.png.
    """
    from mapqual.formats.files.atomic import check_result_dir

    check_result_dir(output, "eval-metrics", [map_path, ref_path])  # before any work: never lose a file
    import numpy as np

    from mapqual.core.base.errors import ConfigError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.quality import metrics as M
    from mapqual.core.quality.cuboids import save_cuboids as write_cuboids_file  # not the flag's name
    from mapqual.formats.files.atomic import atomic_dir, write_json
    from mapqual.formats.products.study_table import parquet_available, write_table_csv, write_table_parquet
    from mapqual_cli import ui

    t0 = time.perf_counter()
    _set_workers(workers)
    ps, ds = _floats(occ, "--occ-threshold"), _floats(reg, "--reg-dist")
    ms = M.check_metrics(metric_names)
    columns = M.metric_columns(ms, ps, ds)
    if ply_metric is not None and ply_metric not in columns:
        raise ConfigError(f"--ply-metric {ply_metric!r}: no such column; expected one of {columns}")
    if map_path is None and not ref_path.lower().endswith(".npz"):
        raise ConfigError(
            "eval-metrics needs --map (or a cuboids file with the reconstruction as --reference)"
        )
    cset = make_cuboids(map_path, ref_path, cuboid, z_offset, crop, ref_method, min_points)
    if cset.rec is None:
        raise ConfigError(
            f"--reference {ref_path}: reference-only cuboids; give the map to compare with --map"
        )
    params = {
        "map": map_path,
        "reference": ref_path,
        "cuboid": cset.cuboid,
        "z_offset": cset.z_offset,
        "crop": crop,
        "occ_thresholds": ps,
        "reg_dists": ds,
        "metrics": ms,
        "uwd_reg_m": uwd_reg_m,
        "wd_accelerate": wd_accelerate,
        "res": cset.res,
        "n": cset.n,
        "ref_method": ref_method,
        "min_points": min_points,
        "workers": workers,
    }
    with ui.progress_bar("metrics per cuboid", len(cset)) as advance:
        table = M.evaluate_cuboids(
            cset, ps, ds, ms, progress=advance, uwd_reg_m=uwd_reg_m, wd_accelerate=wd_accelerate
        )
    stats = M.summarize({c: table[c] for c in columns}, cset.occ, cset.observed)
    rows = cuboid_table(cset, table)
    prov = provenance(params)
    producer = f"mapqual {prov['versions'].get('mapqual', '')} eval-metrics"
    occ_obs = cset.occ & cset.observed
    first_nrec = np.asarray(table[f"n_rec@{M.fmt(ps[0])}"])
    counts = {
        "cuboids": len(cset),
        "u_occ": int(cset.occ.sum()),
        "u_empty": int((~cset.occ).sum()),
        "observed_u_occ": int(occ_obs.sum()),
        "observed_u_empty": int((~cset.occ & cset.observed).sum()),
        "observed_u_occ_n_rec_0": int((occ_obs & (first_nrec == 0)).sum()),
        "n": cset.n,
    }
    capped = {
        c: int((occ_obs & (np.asarray(table[c]) >= M.WD_MAX_ITER)).sum())
        for c in M.WD_ITER_COLUMNS
        if c in table
    }
    counts.update({f"observed_u_occ_{c[:-5]}_at_iteration_cap": v for c, v in capped.items()})
    inputs = {
        "map": str(Path(map_path).resolve()) if map_path else None,
        "reference": str(Path(ref_path).resolve()),
        "fingerprints": {
            k: input_fingerprint(v) for k, v in (("map", map_path), ("reference", ref_path)) if v
        },
    }
    output = Path(output)
    files = []
    with atomic_dir(output, command="eval-metrics", inputs=[map_path, ref_path], parameters=params) as tmp:
        write_table_csv(rows, tmp / "cuboids.csv", prov)
        files.append("cuboids.csv")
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
            occ_cols = [c for c in primary if c != "l1"]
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
            "statistics_scope": "observed U_occ cuboids (l1: observed U_empty)",
            "correlation": corr,
            "grids": cset.metadata,
            "files": files + ["summary.json"],
            "seconds": round(time.perf_counter() - t0, 3),
            "provenance": prov,
        }
        write_json(tmp / "summary.json", summary)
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
    )
    for c, v in capped.items():
        if v:
            ui.note(
                f"{c[:-5]}: {v} of {counts['observed_u_occ']} observed U_occ cuboids stopped at Sinkhorn's "
                f"{M.WD_MAX_ITER}-iteration cap (unconverged, as POT's sinkhorn2); column {c} in cuboids.csv"
            )


# --------------------------------------------------------------------------- extract-cuboids
@click.command("extract-cuboids", context_settings=CONTEXT_SETTINGS)
@click.option(
    "--map",
    "map_path",
    type=click.Path(dir_okay=False),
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
def extract_cuboids(map_path, ref_path, output, cuboid, z_offset, crop, ref_method, min_points, keep_all):
    """Write the aligned cuboid pairs (C_gt, C_rec as (K, n, n, n) arrays) with indices,
    corners, set and observed flags; with --reference alone, the U_occ reference cuboids."""
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.quality.cuboids import extract_reference_cuboids, is_cuboids_file, save_cuboids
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
    if map_path is None and keep_all:
        ref = load_reference(ref_path, None)
        cset = extract_reference_cuboids(ref, cuboid, z_offset, crop, occupied_only=False)
    else:
        cset = make_cuboids(map_path, ref_path, cuboid, z_offset, crop, ref_method, min_points)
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
    }
    save_cuboids(cset, output, params)
    ui.summary_table(
        f"extract-cuboids → {output}",
        [
            ("cuboids", len(cset)),
            ("n (voxels per edge)", cset.n),
            ("U_occ", int(cset.occ.sum())),
            ("U_empty", int((~cset.occ).sum())),
            ("observed", int(cset.observed.sum()) if cset.rec is not None else "-"),
            ("reconstruction", "yes" if cset.rec is not None else "no (reference only)"),
        ],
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
    from mapqual.core.quality.cuboids import cuboid_cell_index, is_cuboids_file, load_cuboids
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

        if (result / "cuboids.csv").is_file():
            cols, _ = read_table_csv(result / "cuboids.csv")
            ix = np.array([cols[k] for k in ("ix", "iy", "iz")], dtype=np.int64).T.reshape(-1, 3)
            hit = np.flatnonzero((ix == idx).all(axis=1))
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
            prints = inputs.get("fingerprints") if isinstance(inputs.get("fingerprints"), dict) else {}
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
            cset = make_cuboids(mp, rp, cuboid, z_off, (*lo, *(lo + cuboid)), method, min_pts)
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
    title = f"cuboid ({', '.join(str(int(i)) for i in cset.index[r])}) min corner ({', '.join(f'{c:g}' for c in corner)}) m, {cset.set_labels[r]}"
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
