"""``mapqual build-map SOURCE -o MAP`` and ``mapqual convert IN OUT`` (thesis §3.1.1).

build-map reads any scan source (scan log, ROS1/ROS2 bag or MCAP ingested on the fly with
the ingest options, OctoMap ``.graph``), inserts every scan with OctoMap's exact semantics
(``--engine native``, mapqual's parallel mapper, or ``--engine octomap``, the real library)
and writes ``.ot`` (log-odds tree), ``.bt`` (max-likelihood tree) or ``.npz`` (dense grid, or
with ``--sparse`` the known voxels only), chosen by the output's suffix. convert turns any of
the three into another.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

import mapqual.maps as api
import mapqual.tiled_maps as tiled_api
from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.commands.ingest import ingest_options, options_from_kwargs, summary_rows
from mapqual_cli.options import api_option, bbox_option

if TYPE_CHECKING:
    from mapqual.core.base.grid import VoxelGrid
    from mapqual.formats.octomap.tree_files import OctreeLeaves


def _check_map_path(path: Path, flag: str) -> str:
    from mapqual.formats.products.maps import map_suffix

    return map_suffix(path, flag)


@click.command("build-map", context_settings=CONTEXT_SETTINGS)
@click.argument("source", type=click.Path())
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Map to write: .ot (OctoMap, log-odds), .bt (OctoMap, max-likelihood) or .npz (dense grid; "
    "with --sparse the known voxels only); with --tile a folder (MAP.tiles/).",
)
@api_option(api.build_map, "res", "--res", help="Voxel edge (m).")
@api_option(
    api.build_map,
    "max_range",
    "--max-range",
    help="Rays longer than this only clear space up to it (m); 20 in simulation, 10 on the real robot.",
)
@api_option(
    api.build_map,
    "z_range",
    "--z-range",
    nargs=2,
    type=float,
    metavar="ZMIN ZMAX",
    help="Drop points (with their rays) whose z in the fixed frame is outside [ZMIN, ZMAX], "
    "as octomap_server's pointcloud_min_z/max_z.",
)
@api_option(api.build_map, "prob_hit", "--prob-hit", help="Sensor model: P(occupied | hit).")
@api_option(api.build_map, "prob_miss", "--prob-miss", help="Sensor model: P(occupied | miss).")
@api_option(api.build_map, "clamp_min", "--clamp-min", help="Lower clamping probability.")
@api_option(api.build_map, "clamp_max", "--clamp-max", help="Upper clamping probability.")
@api_option(
    api.build_map,
    "engine",
    "--engine",
    type=click.Choice(["native", "octomap"]),
    help="native: mapqual's parallel mapper; octomap: the real OctoMap library (pyoctomap), same result.",
)
@api_option(
    api.build_map,
    "threads",
    "--threads",
    type=int,
    help="Threads of the native engine (default: all; used in powers of two). OctoMap runs on one.",
)
@click.option(
    "--preview",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    metavar="PNG",
    help="Also write a top-down picture of the map.",
)
@click.option(
    "--sparse",
    is_flag=True,
    help="With -o MAP.npz: store only the known voxels (keys + log-odds) instead of the dense grid "
    "over their box; every command reads both.",
)
@click.option(
    "--max-dense-gb",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    metavar="GB",
    help="Refuse a dense -o MAP.npz larger than this (estimated from the map's box before it is built) "
    "[default: a quarter of the available memory].",
)
@click.option(
    "--tile",
    type=float,
    default=None,
    metavar="M",
    help="Map in square tiles of M metres (a multiple of 8 voxels) on Dask, one task per tile, into the "
    "folder -o MAP.tiles/ (index.json and one .ot per tile); the same map, bit for bit. See docs/maps.md.",
)
@api_option(
    tiled_api.build_tiled_map,
    "workers",
    "--workers",
    help="With --tile: local worker processes [default: cores].",
)
@api_option(
    tiled_api.build_tiled_map,
    "scheduler",
    "--scheduler",
    help="With --tile: Dask scheduler address tcp://HOST:PORT (default: a local cluster).",
)
@ingest_options
def build_map(
    source,
    output,
    res,
    max_range,
    z_range,
    prob_hit,
    prob_miss,
    clamp_min,
    clamp_max,
    engine,
    threads,
    preview,
    sparse,
    max_dense_gb,
    tile,
    workers,
    scheduler,
    **kwargs,
):
    """Build an occupancy map from every scan of SOURCE, exactly as OctoMap's insertPointCloud.

    Per scan: each voxel updated once, occupied wins over free, rays beyond --max-range
    clear space up to it; log-odds as OctoMap (float32, same constants, same clamping).
    SOURCE may be one point cloud (PCD/PLY/LAS/LAZ/E57/PTX/XYZ/.bin, a scan per station) or
    a folder of them: the origin is the file's (PCD VIEWPOINT, E57/PTX station), --origin, or --pose.
    """
    import mapqual
    from mapqual.core.base.errors import ConfigError
    from mapqual.formats.files.atomic import atomic_set
    from mapqual_cli import ui

    if tile is not None or workers is not None or scheduler is not None:  # tiled on Dask: its own module
        from mapqual_cli.commands.tiled_maps import build_tiled

        mapper = {"res": res, "max_range": max_range, "z_range": z_range, "prob_hit": prob_hit}
        mapper.update(prob_miss=prob_miss, clamp_min=clamp_min, clamp_max=clamp_max)
        refused = {"--engine octomap": engine != "native", "--threads": threads is not None}
        refused.update({"--preview": preview is not None, "--sparse": sparse, "--max-dense-gb": max_dense_gb})
        return build_tiled(source, output, tile, workers, scheduler, mapper, refused, kwargs)
    suffix = _check_map_path(output, "-o")
    if sparse and suffix != ".npz":
        raise ConfigError(f"-o {output}: --sparse applies to .npz maps; .ot and .bt are sparse already")
    ui.check_output_place(output, "-o", inputs=[source])
    from mapqual.formats.files.ownership import check_replaceable_map

    check_replaceable_map(output, "-o")
    if preview is not None:
        ui.check_picture_path(preview, "--preview")
    if Path(source).exists() and output.exists() and output.resolve() == Path(source).resolve():
        raise ConfigError(f"-o {output}: the output would overwrite the source")
    options = options_from_kwargs(kwargs)
    with ui.api_progress() as progress:
        built = mapqual.build_map(
            source,
            res=res,
            max_range=max_range,
            z_range=z_range,
            prob_hit=prob_hit,
            prob_miss=prob_miss,
            clamp_min=clamp_min,
            clamp_max=clamp_max,
            engine=engine,
            threads=threads,
            ingest=options,
            progress=progress,
            on_warning=ui.warn,
        )
    mapper, src, st, prov, elapsed = built.mapper, built.source, built.stats, built.provenance, built.seconds
    preview_grid = (
        mapper.to_grid() if preview is not None else None
    )  # before .bt turns OctoMap's tree max-likelihood
    t1 = time.perf_counter()
    with atomic_set() as stage:  # the map and its preview: both published, or neither
        counts = write_map(mapper, stage(output), suffix, prov, sparse=sparse, max_dense_gb=max_dense_gb)
        t_write = time.perf_counter() - t1
        written = [str(output)]
        if preview is not None:
            from mapqual_cli.plots.map_preview import write_preview

            write_preview(
                preview_grid, stage(preview), f"{Path(source).name} — {engine}, res {res:g} m", prov
            )
            written.append(str(preview))
    if built.loss_note:  # shown with --quiet too: the output misses these scans
        ui.warn(f"{source}: {built.loss_note}")
    num, Value = ui.num, ui.Value  # cells: shown formatted, numbers in --json
    rows = summary_rows(src.summary, getattr(src, "notes", {}), getattr(src, "recentring", None)) + [
        ("engine", Value(engine, f"{engine} ({mapper.threads} thread{'s' if mapper.threads > 1 else ''})")),
        ("threads", mapper.threads),
        ("scans mapped", st.scans),
        ("points inserted", num(st.points_inserted, ",")),
        ("  dropped: not finite", st.points_nonfinite),
        ("  dropped: outside --z-range", st.points_outside_z),
        ("  skipped: beyond the key range", st.points_outside_keys),
        ("  rays cut at --max-range", num(st.rays_truncated, ",")),
        ("voxels known", num(counts["known"], ",")),
        ("voxels occupied (p > 0.5)", num(counts["occupied"], ",", key="voxels_occupied")),
        ("voxels free", num(counts["free"], ",")),
        ("map memory", num(mapper.memory_bytes() / 2**20, ".1f", "MiB")),
        ("time (mapping)", num(st.seconds, ".2f", "s")),
        ("time (with reading)", num(elapsed, ".2f", "s")),
        ("time (writing)", num(t_write, ".2f", "s")),
        ("points/s (mapping)", num(st.points_inserted / max(st.seconds, 1e-9), ",.0f", key="points_per_s")),
        ("written", Value(written, ", ".join(written))),
    ]
    ui.summary_table(f"build-map {source} -> {output}", rows, ("", ""), outputs=written)


def write_map(
    mapper, output: Path, suffix: str, prov: dict, sparse: bool = False, max_dense_gb: float | None = None
) -> dict:
    """Write the mapper's map by suffix (``.npz``: dense, or ``sparse``); returns its voxel counts.

    A dense ``.npz`` is refused before it is built when the grid over the map's key box would
    exceed ``max_dense_gb`` (default: a quarter of the available memory)."""
    from mapqual.formats.files.atomic import atomic_path
    from mapqual.formats.octomap import tree_files as octomap_io
    from mapqual.formats.products.grid_npz import save_grid_npz, save_sparse_grid_npz

    if suffix == ".npz" and sparse:
        keys, values = mapper.to_octree_nodes()
        meta = {
            "engine": "octomap" if hasattr(mapper, "tree") else "native",  # as to_grid() records it
            "parameters": mapper.parameters,
            "stats": mapper.stats.as_dict(),
            "provenance": prov,
        }
        save_sparse_grid_npz(keys, values, mapper.res, output, "logodds", mapper.frame_id, meta)
        return mapper.counts()
    if suffix == ".npz":
        _check_dense_size(mapper, output, max_dense_gb)
        try:
            grid = mapper.to_grid(metadata={"provenance": prov})
        except MemoryError as err:
            from mapqual.core.base.errors import MappingError

            raise MappingError(
                f"-o {output.name}: the map's dense .npz grid does not fit in memory ({err}); write .ot or "
                ".bt (sparse) instead, or use a coarser --res or a --z-range"
            ) from None
        save_grid_npz(grid, output)
        del grid
        return mapper.counts()  # not grid.counts(): its float64 probabilities take 4x the grid again
    if hasattr(mapper, "tree"):  # --engine octomap: OctoMap's own serialisers
        counts = mapper.counts()
        data = mapper.ot_bytes() if suffix == ".ot" else mapper.bt_bytes()
        with atomic_path(output) as tmp:
            tmp.write_bytes(octomap_io.add_provenance(data, prov))
        return counts
    leaves = mapper.to_octree_nodes()
    writer = octomap_io.write_ot if suffix == ".ot" else octomap_io.write_bt
    writer(output, leaves, res=mapper.res, provenance=prov)
    return mapper.counts()


def _check_dense_size(mapper, output: Path, max_dense_gb: float | None) -> None:
    """Refuse a dense grid above ``--max-dense-gb`` (default a quarter of the available memory)."""
    from mapqual.core.base.errors import MappingError
    from mapqual.core.mapping.block_store import _available_bytes
    from mapqual.formats.products.grid_npz import dense_bytes

    if hasattr(mapper, "key_bbox"):
        box = mapper.key_bbox()
    else:  # --engine octomap: the tree's leaves
        keys, _ = mapper.to_octree_nodes()
        box = (keys.min(axis=0), keys.max(axis=0) + 1) if len(keys) else None
    if box is None:
        return
    need = dense_bytes(*box)
    if max_dense_gb is not None:
        limit, what = max_dense_gb * 1e9, f"--max-dense-gb {max_dense_gb:g}"
    else:
        avail = _available_bytes()
        if avail is None:
            return
        limit, what = avail / 4, f"a quarter of the available memory ({avail / 4e9:.1f} GB; --max-dense-gb)"
    if need > limit:
        shape = [int(h) - int(lo) for lo, h in zip(*box, strict=True)]
        raise MappingError(
            f"-o {output.name}: the dense .npz grid over the map's box {shape} would take "
            f"{need / 1e9:.3g} GB, above {what}; write .ot (-o MAP.ot) or the sparse .npz (--sparse), "
            "or raise --max-dense-gb"
        )


@click.command("convert", context_settings=CONTEXT_SETTINGS)
@click.argument("input_path", metavar="IN", type=click.Path(path_type=Path))
@click.argument("output", metavar="OUT", type=click.Path(dir_okay=False, path_type=Path))
@bbox_option("Keep only voxels inside this box (m); needed for dense grids of huge pruned trees.")
@click.option(
    "--occ-threshold",
    type=float,
    default=None,
    help="Cloud OUT only: export the voxels with p above this [default: 0.5, the occupied test].",
)
@click.option(
    "--recentre",
    type=click.Choice(["restore", "keep"]),  # mapqual.formats.products.maps.CLOUD_RECENTRE
    default=None,
    help="Cloud OUT of a recentred map (build-map/build-reference --recentre): restore = add the stored "
    "shift back (survey coordinates: float64 PLY/PCD, LAS at 1 mm with the CRS VLR); keep = map "
    "coordinates, the shift in the provenance [default: restore] (docs/real-data.md).",
)
def convert(input_path, output, bbox, occ_threshold, recentre):
    """Convert a map between .ot, .bt and .npz (also OctoMap files from octomap_server), or
    export its occupied voxels as a point cloud (OUT .ply, .pcd, .las, .laz, .xyz). IN may be a
    tiled map folder (build-map --tile): its tiles are merged into one map.

    .ot keeps log-odds; .bt keeps occupied/free only (OctoMap's max-likelihood, pruned);
    reading a .bt gives occupied voxels the upper and free ones the lower clamping log-odds.
    A cloud holds the centres of the voxels with p > --occ-threshold, each with its
    probability as the float field `probability` (for CloudCompare, PDAL), in the survey's
    coordinates when the map was recentred (--recentre).
    """
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.base.provenance import provenance
    from mapqual.formats.octomap import tree_files as octomap_io
    from mapqual.formats.products.grid_npz import load_grid_npz, save_grid_npz
    from mapqual.formats.products.maps import CLOUD_EXPORT_SUFFIXES, is_cloud_export
    from mapqual_cli import ui

    if is_cloud_export(output):
        return _export_cloud(
            input_path, output, bbox, 0.5 if occ_threshold is None else occ_threshold, recentre or "restore"
        )
    from mapqual.core.base.errors import FormatError
    from mapqual.formats.kinds import MAP_SUFFIXES

    if output.suffix.lower() not in MAP_SUFFIXES:
        raise FormatError(
            f"OUT {output}: unknown output type {output.suffix.lower() or 'no suffix'!r}; expected a map "
            f"(.ot, .bt, .npz) or a cloud of its occupied voxels ({', '.join(CLOUD_EXPORT_SUFFIXES)})"
        )
    if occ_threshold is not None or recentre is not None:
        flag = "--occ-threshold" if occ_threshold is not None else "--recentre"
        raise ConfigError(
            f"{flag} applies to a cloud OUT ({', '.join(CLOUD_EXPORT_SUFFIXES)}); OUT {output} is a map"
            + (" (a converted map keeps its stored shift)" if flag == "--recentre" else "")
        )
    tiled = input_path.is_dir()  # build-map --tile's folder: its tiles merged into one tree
    s_in = ".ot" if tiled else _check_map_path(input_path, "IN")
    s_out = _check_map_path(output, "OUT")
    ui.check_output_place(output, "OUT", inputs=[input_path])
    from mapqual.formats.files.ownership import check_replaceable_map

    check_replaceable_map(output, "OUT")
    if output.exists() and input_path.exists() and output.resolve() == input_path.resolve():
        raise ConfigError(f"OUT {output}: the output would overwrite the input")
    t0 = time.perf_counter()
    src: VoxelGrid | OctreeLeaves
    if s_in == ".npz":
        src = load_grid_npz(input_path)
        if bbox:
            src = _crop(src, bbox)
        source_prov = src.metadata.get("provenance")
        res = src.res
    else:
        leaves: octomap_io.OctreeLeaves
        if tiled:
            from mapqual.formats.products.tiled_map import read_tiled_leaves

            leaves = read_tiled_leaves(input_path, "IN")
        else:
            leaves = octomap_io.read_octree_leaves(input_path)
        source_prov = leaves.provenance
        res = leaves.res
        src = leaves
    prov = provenance(
        parameters={"input": str(input_path), "bbox": list(bbox) if bbox else None},
        source=str(input_path),
        source_provenance=source_prov,
    )
    empty_crop = ConfigError(
        f"--bbox {' '.join(f'{v:g}' for v in bbox or ())}: holds no known voxel of {input_path}; "
        "nothing written"
    )
    if s_out == ".npz":
        if isinstance(src, octomap_io.OctreeLeaves):  # read from .ot/.bt
            kmin, kmax = octomap_io.metric_box_keys(bbox, res) if bbox else (None, None)
            grid = src.to_grid(kmin, kmax, name=str(input_path))
        else:
            grid = src
        grid.metadata = {**grid.metadata, "provenance": prov}
        counts = grid.counts()
        if bbox and counts["known"] == 0:
            raise empty_crop
        save_grid_npz(grid, output)
    else:
        if isinstance(src, octomap_io.OctreeLeaves) and bbox:  # read from .ot/.bt
            box = octomap_io.metric_box_keys(bbox, res)
            src = octomap_io.OctreeLeaves.from_grid(src.to_grid(*box, name=str(input_path)))
        if bbox and (
            len(src.keys) == 0 if isinstance(src, octomap_io.OctreeLeaves) else src.counts()["known"] == 0
        ):
            raise empty_crop
        writer = octomap_io.write_ot if s_out == ".ot" else octomap_io.write_bt
        writer(output, src, res=res, provenance=prov)
        counts = octomap_io.describe_octree(output)
        counts = {k: counts[f"voxels_{k}"] for k in ("known", "occupied", "free")}
    rows = [
        ("input", str(input_path)),
        ("output", str(output)),
        ("resolution", ui.num(res, "g", "m")),
        ("voxels known", ui.num(counts["known"], ",")),
        ("voxels occupied", ui.num(counts["occupied"], ",")),
        ("voxels free", ui.num(counts["free"], ",")),
        ("time", ui.num(time.perf_counter() - t0, ".2f", "s")),
    ]
    ui.summary_table(f"convert {input_path} -> {output}", rows, ("", ""))


def _export_cloud(input_path: Path, output: Path, bbox, threshold: float, recentre: str) -> None:
    """convert MAP CLOUD: the occupied voxel centres with their probability (`export_occupied_cloud`)."""
    from mapqual.core.base.errors import ConfigError
    from mapqual.formats.files.ownership import check_replaceable
    from mapqual.formats.products.maps import export_occupied_cloud
    from mapqual_cli import ui

    _check_map_path(input_path, "IN")
    ui.check_output_place(output, "OUT", inputs=[input_path])
    check_replaceable(output, "OUT", "mapqual-cloud")
    if not input_path.exists():
        raise ConfigError(f"IN {input_path}: no such file")
    t0 = time.perf_counter()
    out = export_occupied_cloud(input_path, output, threshold, bbox, option="IN", recentre=recentre)
    probability = [out["probability_min"], out["probability_max"]]
    rows = [
        ("input", str(input_path)),
        ("output", str(output)),
        ("resolution", ui.num(out["res"], "g", "m")),
        (f"points (voxels with p > {threshold:g})", ui.num(out["points"], ",", key="points")),
        ("threshold", threshold),
        ("probability", ui.Value(probability, "{:.4g}..{:.4g} (field 'probability')".format(*probability))),
    ]
    if any(out["shift"]):  # a recentred map: say which coordinates the cloud holds
        from mapqual.formats.clouds.georef import crs_name, shift_text

        how = "added back (survey coordinates)" if out["restored"] else "kept (map coordinates)"
        rows.append(("recentring shift (m)", ui.Value(out["shift"], f"{shift_text(out['shift'])} {how}")))
        if out["restored"]:
            rows.append(("CRS", crs_name(out["crs"])))
    rows.append(("time", ui.num(time.perf_counter() - t0, ".2f", "s")))
    ui.summary_table(f"convert {input_path} -> {output}", rows, ("", ""))


def _crop(grid: VoxelGrid, bbox) -> VoxelGrid:
    from mapqual.formats.octomap.tree_files import metric_box_keys

    kmin, kmax = metric_box_keys(bbox, grid.res)
    return grid.crop_keys(kmin, kmax)
