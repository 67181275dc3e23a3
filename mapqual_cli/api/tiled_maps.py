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
from dataclasses import dataclass, field
from pathlib import Path

from mapqual.core.mapping.config import CLAMP_MAX, CLAMP_MIN, MAX_RANGE, PROB_HIT, PROB_MISS, RES
from mapqual.progress import ProgressFn, Reporter, WarnFn


@dataclass
class TiledMap:
    """What `build_tiled_map` wrote: the index (as written), the source's summary, timings."""

    path: Path
    index: dict
    ingest: object  # the first pass's `IngestSummary`
    seconds_index: float
    seconds_tiles: float
    warnings: list[str] = field(default_factory=list)
    stats: object = None  # the first pass's `MapperStats`: the run counted as one mapper counts it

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
    georef = src.recentring.record() if getattr(src, "recentring", None) is not None else None
    windowed = windowed_reading(detect_kind(source), options, georef)  # read only each tile's scans
    log_start = int(src.meta.get("_start_ns", 0)) if windowed else None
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

        def task_progress(done: int, total: int) -> None:
            advance(done - advance.done[0])  # type: ignore[attr-defined]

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
    return TiledMap(output, written, src.summary, index.seconds, seconds, rep.warnings, index.stats)
