"""``mapqual.tiled_maps.build_tiled_map``: an exact map cut into tiles, mapped on Dask (thesis §3.1.1).

What ``mapqual build-map SOURCE --tile T -o MAP.tiles/`` does: a first pass streams the
source once and lists, per square column of ``T`` metres, the scans whose range-cut
footprint meets it (`mapqual.core.mapping.tiles.index_scans`); then one Dask task per tile
(`mapqual.formats.products.tiled_task.map_tile_task`, on the study runner
`mapqual.core.runner.run_tasks`: a local cluster of single-threaded workers on 127.0.0.1, or
``scheduler``) re-reads the source, maps the tile's scans with the ordinary mapper and returns
the tile's voxels, which the client writes as one ``.ot`` per tile; ``index.json`` last, the
folder published atomically. Unlike `mapqual.build_map` this writes its output (a tile at a
time, so the client never holds the whole map).
"""

from __future__ import annotations

import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mapqual.core.mapping.config import CLAMP_MAX, CLAMP_MIN, MAX_RANGE, PROB_HIT, PROB_MISS, RES
from mapqual.core.quality.placement import CuboidPlacement
from mapqual.progress import ProgressFn, Reporter, WarnFn

if TYPE_CHECKING:  # numpy loads on use: the CLI reads the defaults at start
    import numpy as np

    from mapqual.core.mapping.mapper import MapperStats
    from mapqual.formats.sources.base import IngestSummary


@dataclass
class TiledMap:
    """What `build_tiled_map` wrote: the index (as written), the source's summary, timings."""

    path: Path
    index: dict
    ingest: IngestSummary  # the first pass's
    seconds_index: float
    seconds_tiles: float
    stats: MapperStats  # the first pass's: the run counted as one mapper counts it
    warnings: list[str] = field(default_factory=list)

    @property
    def tiles(self) -> list[dict]:
        return self.index["tiles"]

    def counts(self) -> dict:
        return {k: sum(int(t[k]) for t in self.tiles) for k in ("known", "occupied", "free")}

    def peak_rss_by_worker(self) -> dict[str, int]:
        """Peak resident memory (bytes) of each worker that ran a tile (getrusage in the task)."""
        out: dict[str, int] = {}
        for t in self.tiles:
            w = t.get("worker")
            if w is not None:
                out[w] = max(out.get(w, 0), int(t.get("worker_peak_rss_bytes", 0)))
        return out


def build_tiled_map(
    source,
    output,
    *,
    tile: float,
    res: float = RES,
    max_range: float | None = MAX_RANGE,
    z_range: tuple[float, float] | None = None,
    prob_hit: float = PROB_HIT,
    prob_miss: float = PROB_MISS,
    clamp_min: float = CLAMP_MIN,
    clamp_max: float = CLAMP_MAX,
    workers: int | None = None,
    scheduler=None,
    ingest=None,
    progress: ProgressFn | None = None,
    on_warning: WarnFn | None = None,
) -> TiledMap:
    """Map ``source`` tile by tile into the folder ``output`` (module docstring); returns its `TiledMap`.

    ``tile``: the tile edge in metres, a whole multiple of 8 voxels. ``workers``/``scheduler``:
    as the studies' (`mapqual.core.runner.run_tasks`). The map equals `mapqual.build_map`'s
    voxel for voxel and bit for bit. The source is re-read by every tile's task at the same
    path: on a cluster, it must be on a file system every worker sees.
    """
    from mapqual.core.base.errors import MappingError, MapqualError, StudyError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.mapping.mapper import check_max_range, check_res, check_sensor_model, check_z_range
    from mapqual.core.mapping.tiles import TileGrid, index_scans
    from mapqual.core.runner import TaskSpec, run_tasks
    from mapqual.formats.files.atomic import atomic_dir, check_result_dir
    from mapqual.formats.products.tiled_map import (
        FORMAT,
        FORMAT_VERSION,
        TileStore,
        tile_name,
        write_index,
    )
    from mapqual.formats.products.tiled_task import map_tile_task, windowed_reading
    from mapqual.formats.sources.registry import IngestOptions, detect_kind, open_scan_source
    from mapqual.maps import check_mapped

    rep = Reporter(progress, on_warning)
    res = check_res(res)
    max_range = check_max_range(max_range)
    check_sensor_model(prob_hit, prob_miss, clamp_min, clamp_max)
    z_range = check_z_range(z_range or None)
    grid = TileGrid.of(tile, res)
    output = Path(output)
    source = Path(source).absolute()  # the tasks re-open it, maybe from another working folder
    check_result_dir(output, "build-map", [source])
    options = ingest if ingest is not None else IngestOptions()
    src = open_scan_source(source, options, res=res)
    frame = getattr(src, "frame_id", None) or options.fixed_frame
    index = index_scans(rep.track(src, "indexing scans by tile", len(src)), grid, max_range, z_range)
    check_mapped(source, index.stats, res, max_range, src, rep)  # build-map's checks, on the first pass
    mapper = {
        "res": res,
        "max_range": max_range,
        "prob_hit": float(prob_hit),
        "prob_miss": float(prob_miss),
        "clamp_min": float(clamp_min),
        "clamp_max": float(clamp_max),
        "z_range": z_range,
    }
    ingest_fields = dict(options.__dict__)
    recentring = getattr(src, "recentring", None)  # set by open_scan_source on every source
    georef = recentring.record() if recentring is not None else None
    windowed = windowed_reading(detect_kind(source), options, georef)  # read only each tile's scans
    log_start = int(getattr(src, "meta", {}).get("_start_ns", 0)) if windowed else None  # a scan log's
    tasks = []
    for (tx, ty), scans in sorted(index.tiles.items()):
        tasks.append(
            TaskSpec(
                tile_name(tx, ty),
                {
                    "source": str(source),
                    "ingest": ingest_fields,
                    "mapper": mapper,
                    "n": grid.n,
                    "tile": [tx, ty],
                    "scans": scans,
                    "stamps": [index.stamps[i] for i in scans],
                    "log_start_ns": log_start,
                },
            )
        )
    parameters = {
        **mapper,
        "engine": "native",
        "tile_m": grid.size,
        "tile_voxels": grid.n,
        "ingest": ingest_fields,
    }
    prov = provenance(
        parameters=parameters,
        source=str(source),
        ingest=src.summary.as_dict(),
        mapping=index.stats.as_dict(),
        georef=georef,
    )
    t0 = time.perf_counter()
    with atomic_dir(output, command="build-map", inputs=[source], parameters=parameters) as tmp:
        store = TileStore(tmp, str(output), res, prov)
        advance = rep.stage("mapping tiles", len(tasks))
        last = [0]

        def task_progress(done: int, total: int) -> None:
            advance(done - last[0])
            last[0] = done

        try:
            run_tasks(
                tasks,
                map_tile_task,
                store,
                parameters=parameters,
                scheduler=scheduler,
                workers=workers,
                progress=task_progress,
                load=False,
            )
        except StudyError as err:  # a tile's own error, without the studies' "rerun to resume"
            if not isinstance(err.__cause__, MapqualError):
                raise
            m = re.search(r"task (\S+) failed", str(err))
            raise MappingError(
                f"{output}: {m.group(1) if m else 'a tile'} failed: {err.__cause__}; nothing written"
            ) from err
        rep.end("mapping tiles", advance, len(tasks))
        entries = [store.tiles[t.task_id] for t in tasks]
        written = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "frame": frame,
            "res": res,
            "tile_m": grid.size,
            "tile_voxels": grid.n,
            "tile_rule": "tile (TX, TY) holds x in [TX*tile_m, (TX+1)*tile_m), y likewise, every z",
            "parameters": parameters,
            "scans": index.scans,
            "points": int(sum(index.points)),
            "mapping": index.stats.as_dict(),
            "tiles": [e for e in entries if e.get("file")],
            "tiles_empty": [e["tile"] for e in entries if not e.get("file")],
            "provenance": prov,
        }
        if not written["tiles"]:
            raise MappingError(f"{source}: {index.scans} scans but no voxel was mapped; nothing written")
        write_index(tmp, written)
    seconds = time.perf_counter() - t0
    if src.summary.loss_note():
        rep.warnings.append(f"{source}: {src.summary.loss_note()}")
    return TiledMap(output, written, src.summary, index.seconds, seconds, index.stats, rep.warnings)


@dataclass
class TiledCuboids(CuboidPlacement):
    """The cuboids of a tiled ``eval-metrics`` run without their voxels (each tile's task held
    those): what `QualityResult.cuboids` offers the writers (`mapqual.core.quality.cuboids.CuboidSet`
    less ``gt``/``rec``)."""

    index: np.ndarray
    occ: np.ndarray
    observed: np.ndarray
    res: float
    cuboid: float
    z_offset: float
    frame_id: str = "map"
    metadata: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.index)

    @property
    def n(self) -> int:
        return int(round(self.cuboid / self.res))

    @property
    def ids(self) -> np.ndarray:
        from mapqual.core.quality.cuboids import cuboid_flat_id

        return cuboid_flat_id(self.index)


def _run_tile_tasks(rep, stage: str, tasks, fn, label: str, scheduler, workers) -> list:
    """Run one task per tile on the studies' runner, results kept in memory in task order,
    with the stage's progress (`mapqual.core.runner.run_tasks`)."""
    from mapqual.core.runner import run_tasks

    store = _MemoryStore(label)
    advance = rep.stage(stage, len(tasks))
    last = [0]

    def task_progress(done: int, total: int) -> None:
        advance(done - last[0])
        last[0] = done

    run_tasks(tasks, fn, store, scheduler=scheduler, workers=workers, progress=task_progress, load=False)
    rep.end(stage, advance, len(tasks))
    return [store.outputs[t.task_id] for t in tasks]


class _MemoryStore:
    """Keeps the tiles' results in memory (a tiled eval-metrics writes nothing per tile)."""

    def __init__(self, name: str) -> None:
        self.name = name  # what the runner's messages name
        self.outputs: dict = {}

    def check(self) -> None:
        pass

    def read_manifest(self) -> dict | None:
        return None

    def saved(self, task_ids, digest: str) -> dict[str, bool]:
        return {}

    def start(self, manifest: dict | None) -> None:
        pass

    def save(self, task_id: str, output, digest: str) -> None:
        self.outputs[task_id] = output

    def load(self, task_id: str):
        return self.outputs[task_id]

    def undo(self) -> None:
        pass

    def finish(self) -> None:
        pass


def evaluate_tiled(
    map_dir,
    reference,
    *,
    cuboid: float = 1.0,
    z_offset: float = 0.0,
    crop: Sequence[float] | None = None,
    ref_method: str = "exact",
    min_points: int = 1,
    occ_thresholds: Sequence[float] = (0.8,),
    reg_dists: Sequence[float] = (0.05,),
    metrics: str | Sequence[str] | None = None,
    uwd_reg_m: float = 1.0,
    wd_accelerate: bool = False,
    wd_solver: str = "pot",
    workers: int | None = None,
    scheduler=None,
    recentre: str = "auto",
    progress: ProgressFn | None = None,
    on_warning: WarnFn | None = None,
):
    """`mapqual.evaluate` of a tiled map (``build-map --tile``), one Dask task per tile.

    The cuboid set is the untiled run's (the whole cuboids of the map's and the reference's
    common box, ``crop`` applied); a tile's task gets the reference's voxels of its cuboids
    (shipped in the task) and reads the tile's ``.ot`` (a path every worker must see, as
    build-map's source). ``cuboid`` must divide the tile edge, so no cuboid crosses a tile
    (a ConfigError otherwise). Tiles of the box without a map tile (no observation: every
    cuboid there is unobserved) are skipped, their cuboids left out of the table and counted
    in ``summary["tiled"]``; every other row, the statistics and the occupancy check equal
    the untiled run's on the merged map. ``workers``/``scheduler``: as `build_tiled_map`'s
    (single-threaded workers). Returns a `mapqual.quality.QualityResult` whose ``cuboids`` is
    a `TiledCuboids`. The reference is read whole on the client (over the map's box).
    """
    import numpy as np

    from mapqual.core.base.errors import ConfigError, GridError
    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
    from mapqual.core.base.provenance import provenance
    from mapqual.core.quality import metrics as M
    from mapqual.core.quality.cuboids import CuboidSet, reference_occupancy, voxels_per_cuboid
    from mapqual.core.runner import TaskSpec
    from mapqual.formats.clouds.georef import ComparisonFrame
    from mapqual.formats.products.tiled_map import read_tiled_index, tile_name
    from mapqual.formats.products.tiled_task import metrics_tile_task
    from mapqual.inputs import input_fingerprint, load_reference, map_sensor_model
    from mapqual.quality import QualityResult, cuboid_table, occupancy_rows, summarize_table

    t0 = time.perf_counter()
    rep = Reporter(progress, on_warning)
    map_dir = Path(map_dir)
    index = read_tiled_index(map_dir, "--map")
    res, nt = float(index["res"]), int(index["tile_voxels"])
    ps, ds = tuple(float(p) for p in occ_thresholds), tuple(float(d) for d in reg_dists)
    ms = M.check_metrics(
        M.DEFAULT_METRICS if metrics is None else metrics if isinstance(metrics, str) else ",".join(metrics)
    )
    if wd_solver not in M.WD_SOLVERS:
        raise ConfigError(
            f"{{parameter}} must be one of {', '.join(M.WD_SOLVERS)}; got {wd_solver!r}",
            parameter="wd_solver",
        )
    columns = M.metric_columns(ms, ps, ds)
    n = voxels_per_cuboid(cuboid, res)
    if nt % n:
        raise ConfigError(
            f"--cuboid {float(cuboid):g}: the tiles of {map_dir} are {index['tile_m']:g} m, not a whole "
            f"number of cuboids, so cuboids would cross tiles; pick a cuboid edge dividing "
            f"{index['tile_m']:g} m, or merge the map first (convert {map_dir} whole.ot)",
            parameter="cuboid",
        )
    zoff = int(round(float(z_offset) / res))
    if abs(float(z_offset) / res - zoff) > 1e-6 * max(1.0, abs(zoff)):
        raise ConfigError(f"--z-offset {z_offset!r} m is not a multiple of the voxel size res={res!r} m")
    tiles = {tuple(int(v) for v in e["tile"][len("tile_x") :].split("_y")): e for e in index["tiles"]}
    if not tiles:
        raise GridError(f"--map {map_dir}: the tiled map holds no tile")
    lo_k = np.min([e["key_min"] for e in tiles.values()], axis=0).astype(np.int64)
    hi_k = np.max([e["key_max"] for e in tiles.values()], axis=0).astype(np.int64)
    meta = {"source_provenance": index.get("provenance") or {}, "source": str(map_dir)}
    probe = VoxelGrid(np.full((1, 1, 1), np.nan, np.float32), res, lo_k, kind="logodds", metadata=meta)
    frame = ComparisonFrame(recentre)
    moved = frame.take(probe, f"--map {map_dir}")
    if not np.array_equal(moved.origin_key, probe.origin_key):
        raise ConfigError(
            f"--recentre {recentre}: moves the tiled map {map_dir}, which a run per tile does not do; "
            f"use --recentre auto/none, or merge the map first (convert {map_dir} whole.ot)",
            parameter="recentre",
        )
    box = (*((lo_k - KEY_OFFSET) * res), *((hi_k - KEY_OFFSET) * res))
    ref_path = str(reference) if isinstance(reference, (str, Path)) else None
    ref = load_reference(reference, res, ref_method, min_points, box, rep.warn, recentre=frame.cloud_spec())
    if isinstance(ref, CuboidSet):
        raise ConfigError(
            f"--reference {ref_path}: a cuboids file with a tiled map; give the reference grid or mesh, "
            f"or merge the map first (convert {map_dir} whole.ot)"
        )
    ref = frame.take(ref, f"--reference {ref_path or '<reference>'}")
    if not np.isclose(ref.res, res, rtol=1e-6, atol=0.0):
        raise GridError(
            f"map and reference resolutions differ: map res={res!r} m, reference res={ref.res!r} m; rebuild "
            "one at the other's resolution"
        )
    r_lo = ref.origin_key - KEY_OFFSET
    lo = np.maximum(lo_k - KEY_OFFSET, r_lo)
    hi = np.minimum(hi_k - KEY_OFFSET, r_lo + np.array(ref.shape))
    if crop is not None:
        c = np.asarray(crop, np.float64).reshape(-1)
        if c.size != 6 or not np.isfinite(c).all() or np.any(c[3:] <= c[:3]):
            raise ConfigError(
                f"--crop must be XMIN YMIN ZMIN XMAX YMAX ZMAX with max > min; got {c.tolist()}"
            )
        lo = np.maximum(lo, np.ceil(c[:3] / res - 1e-9).astype(np.int64))
        hi = np.minimum(hi, np.floor(c[3:] / res + 1e-9).astype(np.int64))
    off = np.array([0, 0, zoff], np.int64)
    q_lo, q_hi = -((-(lo - off)) // n), (hi - off) // n  # whole cuboids of the common box
    if np.any(q_hi <= q_lo):
        raise GridError(
            f"--map {map_dir} and --reference {ref_path}: the grids' bounding boxes overlap by less than one "
            f"whole {cuboid} m cuboid; nothing to compare"
        )
    occ_ref = reference_occupancy(ref)
    per = nt // n  # cuboids per tile edge
    tasks, skipped = [], []
    options = {"uwd_reg_m": uwd_reg_m, "wd_accelerate": wd_accelerate, "wd_solver": wd_solver}
    for tx in range(q_lo[0] // per, (q_hi[0] - 1) // per + 1):
        for ty in range(q_lo[1] // per, (q_hi[1] - 1) // per + 1):
            c0 = np.array([max(q_lo[0], tx * per), max(q_lo[1], ty * per), q_lo[2]])
            c1 = np.array([min(q_hi[0], (tx + 1) * per), min(q_hi[1], (ty + 1) * per), q_hi[2]])
            entry = tiles.get((tx, ty))
            if entry is None:
                skipped.append((tx, ty, int(np.prod(c1 - c0))))
                continue
            v0, v1 = c0 * n + off, c1 * n + off  # voxels from the origin
            a, b = v0 - r_lo, v1 - r_lo
            gt = np.ascontiguousarray(occ_ref[a[0] : b[0], a[1] : b[1], a[2] : b[2]])
            tasks.append(
                TaskSpec(
                    tile_name(tx, ty),
                    {
                        "tile_file": str((map_dir / entry["file"]).absolute()),
                        "res": res,
                        "cuboid": float(cuboid),
                        "z_offset": float(z_offset),
                        "key_lo": (v0 + KEY_OFFSET).tolist(),
                        "gt": gt,
                        "occ_thresholds": list(ps),
                        "reg_dists": list(ds),
                        "metrics": ",".join(ms),
                        "options": options,
                    },
                )
            )
    if not tasks:
        raise GridError(f"--map {map_dir}: no tile of the map meets the common box with the reference")
    del occ_ref
    outs = _run_tile_tasks(
        rep, "metrics per tile", tasks, metrics_tile_task, f"eval-metrics --map {map_dir}", scheduler, workers
    )
    cols = list(outs[0].table)
    merged = {c: np.concatenate([np.asarray(o.table[c]) for o in outs]) for c in cols}
    order = np.lexsort((merged["iz"], merged["iy"], merged["ix"]))  # the untiled run's order
    merged = {c: v[order] for c, v in merged.items()}
    cs = TiledCuboids(
        np.stack([merged.pop(c) for c in ("ix", "iy", "iz")], axis=1).astype(np.int64),
        merged.pop("occ").astype(bool),
        merged.pop("observed").astype(bool),
        res,
        float(cuboid),
        float(z_offset),
        ref.frame_id,
    )
    model = map_sensor_model(probe)
    tops = [o.meta["top"] for o in outs if o.meta.get("top") is not None]
    occ_counts = {
        "occupied": sum(int(o.meta["occupied"]) for o in outs),
        "above": [sum(int(o.meta["above"][i]) for o in outs) for i in range(len(ps))],
        "top": max(tops) if tops else float("nan"),
    }
    occ_check, occ_warnings = occupancy_rows(occ_counts, model, ps)
    for text in occ_warnings:
        rep.warn(text)
    stats, counts, capped = summarize_table(merged, cs.occ, cs.observed, n, ps, columns, wd_solver, rep.warn)
    rss: dict[str, int] = {}
    for o in outs:
        w = o.meta.get("worker")
        rss[w] = max(rss.get(w, 0), int(o.meta.get("worker_peak_rss_bytes", 0)))
    tiled = {
        "tiles_scored": len(tasks),
        "tiles_skipped_no_observation": len(skipped),  # in the box, no map tile: all cuboids unobserved
        "cuboids_skipped_no_observation": sum(k for *_, k in skipped),
        "tiles_skipped_no_reference": len(tiles) - len(tasks),  # map tiles outside the common box
        "workers": len(rss),
        "peak_rss_per_worker_bytes": max(rss.values()) if rss else 0,
    }
    cs.metadata = {
        "map": {"source": str(map_dir), "tiled": True},
        "map_sensor_model": model,
        "georef": frame.result_record(),
    }
    params = {
        "map": str(map_dir),
        "reference": ref_path,
        "cuboid": float(cuboid),
        "z_offset": float(z_offset),
        "crop": crop,
        "occ_thresholds": ps,
        "reg_dists": ds,
        "metrics": ms,
        "uwd_reg_m": uwd_reg_m,
        "wd_accelerate": wd_accelerate,
        "wd_solver": wd_solver,
        "res": res,
        "n": n,
        "ref_method": ref_method,
        "min_points": min_points,
        "workers": workers,
        "tiled": True,
    }
    inputs = {
        "map": str(map_dir.resolve()),
        "reference": str(Path(ref_path).resolve()) if ref_path else None,
        "fingerprints": {"reference": input_fingerprint(ref_path)} if ref_path else {},
    }
    return QualityResult(
        table=cuboid_table(cs, merged),
        columns=list(columns),
        summary={
            "counts": counts,
            "statistics": stats,
            "statistics_scope": "observed U_occ cuboids (l1: observed U_empty)",
            "occ_threshold_check": occ_check,
            "tiled": tiled,
        },
        parameters=params,
        inputs=inputs,
        provenance=provenance(params, recentre=recentre, georef=frame.result_record()),
        cuboids=cs,
        capped=capped,
        warnings=rep.warnings,
        seconds=time.perf_counter() - t0,
    )


def viewpoint_stats_tiled(
    source,
    *,
    tile: float,
    cuboid: float = 1.0,
    sectors: int = 32,
    max_range: float = 20.0,
    z_offset: float = 0.0,
    z_range: tuple[float, float] | None = None,
    extent: tuple[float, float, float, float, float, float] | None = None,
    workers: int | None = None,
    scheduler=None,
    ingest=None,
    progress: ProgressFn | None = None,
    on_warning: WarnFn | None = None,
):
    """`mapqual.viewpoint_stats` cut into tiles of ``tile`` metres, one Dask task per tile.

    A first pass streams the source once and lists the scans whose footprint reaches each
    tile (`mapqual.core.stats.tiled`); each tile's task re-reads the source (at the same path
    on every worker, as `build_tiled_map`'s) and computes its cells; the client puts them
    together. The grid equals `mapqual.viewpoint_stats`' cell for cell, bit for bit.
    ``tile`` must be a whole multiple of ``cuboid``. Returns a `mapqual.stats.StatsResult`
    (``parameters["tiled"]``: tiles, workers, peak RSS per worker).
    """
    import numpy as np

    from mapqual.core.base.errors import StatsError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.runner import TaskSpec
    from mapqual.core.stats.tiled import (
        extent_cells,
        index_stats_scans,
        merge_tile_stats,
        tile_box,
        tile_cells,
    )
    from mapqual.core.stats.viewpoint_stats import ViewpointStats
    from mapqual.formats.products.tiled_map import tile_name
    from mapqual.formats.products.tiled_task import stats_tile_task, windowed_reading
    from mapqual.formats.sources.registry import IngestOptions, detect_kind, open_scan_source
    from mapqual.stats import StatsResult

    rep = Reporter(progress, on_warning)
    options = ingest if ingest is not None else IngestOptions()
    vs = ViewpointStats(
        cuboid=cuboid, sectors=sectors, max_range=max_range, z_offset=z_offset, z_range=z_range or None
    )  # the parameters, checked before the source is read
    m = tile_cells(tile, vs.cuboid)
    ext = extent_cells(extent, vs.cuboid, vs.z_offset) if extent else None
    source = Path(source).absolute()  # the tasks re-open it
    src = open_scan_source(source, options)
    frame = getattr(src, "frame_id", None) or options.fixed_frame
    t0 = time.perf_counter()
    index = index_stats_scans(
        rep.track(src, "indexing scans by tile", len(src)),
        vs.cuboid,
        m,
        vs.max_range,
        vs.z_offset,
        vs.z_range,
    )
    if index.scans == 0:
        raise StatsError(f"{source}: no scan kept{src.summary.why_none()}; nothing written")
    recentring = getattr(src, "recentring", None)  # set by open_scan_source on every source
    georef = recentring.record() if recentring is not None else None
    windowed = windowed_reading(detect_kind(source), options, georef)
    log_start = int(getattr(src, "meta", {}).get("_start_ns", 0)) if windowed else None
    stats_kw = {
        "cuboid": vs.cuboid,
        "sectors": vs.sectors,
        "max_range": vs.max_range,
        "z_offset": vs.z_offset,
        "z_range": list(vs.z_range) if vs.z_range else None,
    }
    ingest_fields = dict(options.__dict__)
    tasks = []
    for t, scans in sorted(index.tiles.items()):
        lo, hi = tile_box(t, m, index.z_lo, index.z_hi, ext)
        if np.any(hi <= lo):  # outside --extent
            continue
        spec = {"source": str(source), "ingest": ingest_fields, "scans": scans, "log_start_ns": log_start}
        spec |= {"stamps": [index.stamps[i] for i in scans], "lo": lo.tolist(), "hi": hi.tolist()}
        tasks.append(TaskSpec(tile_name(*t), spec | {"stats": stats_kw}))
    if not tasks:
        where = f" inside --extent {' '.join(f'{v:g}' for v in extent)}" if extent else ""
        raise StatsError(f"{source}: no cell{where} was reached ({index.scans} scans); nothing written")
    outs = _run_tile_tasks(
        rep, "statistics per tile", tasks, stats_tile_task, f"stats {source}", scheduler, workers
    )
    grid = merge_tile_stats(
        [o.table for o in outs],
        vs.cuboid,
        sectors=vs.sectors,
        max_range=vs.max_range,
        z_offset=vs.z_offset,
        frame_id=frame,
        scans=index.scans,
    )
    grid.metadata.update(
        {
            "rays": index.rays,
            "points_dropped_nonfinite": index.points_dropped,
            "points_outside_z_range": index.points_outside_z,
            "z_range": list(vs.z_range) if vs.z_range else None,
        }
    )
    elapsed = time.perf_counter() - t0
    if 0 in grid.shape or not (grid.statistic("n_obs") > 0).any():
        where = f" inside --extent {' '.join(f'{v:g}' for v in extent)}" if extent else ""
        raise StatsError(f"{source}: no cell{where} was observed ({index.scans} scans); nothing written")
    rss: dict[str, int] = {}
    for o in outs:
        w = o.meta.get("worker")
        rss[w] = max(rss.get(w, 0), int(o.meta.get("worker_peak_rss_bytes", 0)))
    params = {
        "cuboid": cuboid,
        "sectors": sectors,
        "max_range": max_range,
        "z_offset": z_offset,
        "z_range": list(z_range) if z_range else None,
        "extent": list(extent) if extent else None,
        "ingest": options.__dict__,
    }
    prov = provenance(
        parameters=params | {"tile_m": float(tile)},
        source=str(source),
        ingest=src.summary.as_dict(),
        georef=georef,
    )
    params["tiled"] = {
        "tile_m": float(tile),
        "tiles": len(tasks),
        "workers": len(rss),
        "peak_rss_per_worker_bytes": max(rss.values()) if rss else 0,
        "tile_task_seconds": sum(float(o.meta.get("seconds", 0.0)) for o in outs),
    }
    if src.summary.loss_note():
        rep.warnings.append(f"{source}: {src.summary.loss_note()}")
    return StatsResult(grid, src, params, prov, index.rays, elapsed, rep.warnings)
