"""The Dask tasks of one tile: of a tiled map (``build-map --tile``; `mapqual.formats.products.tiled_map`),
of its metrics (``eval-metrics --map MAP.tiles/ --workers N``: `metrics_tile_task`) and of the
viewpoint statistics (``stats --tile``: `stats_tile_task`).

`map_tile_task` re-opens the scan source itself (so the source must be readable at the same
path on every worker: one machine or a shared file system), streams it, keeps the scans the
first pass listed for the tile (`mapqual.core.mapping.tiles.select_scans`), maps them
(`mapqual.core.mapping.tiles.map_tile`) and returns the tile's voxels, with the worker's peak
resident memory. Apart from the tiled map's reader (named by the kinds table), since it opens
sources through the registry.
"""

from __future__ import annotations

import os
import resource
import socket
import time
from collections.abc import Iterator, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from mapqual.core.runner import TaskOutput, TaskSpec

if TYPE_CHECKING:
    from mapqual.core.base.scan import Scan
    from mapqual.formats.sources.base import IngestOptions


def _peak_rss_bytes() -> int:
    """Peak resident memory of this process so far (Linux reports kilobytes, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) if os.uname().sysname == "Darwin" else int(peak) * 1024


def map_tile_task(spec: TaskSpec) -> TaskOutput:
    """One tile (Dask task): stream the source, map the scans meeting the tile, return its voxels.

    ``spec.params``: ``source`` (path), ``ingest`` (`IngestOptions` fields), ``mapper``
    (`OccupancyMapper` keywords), ``n`` (tile edge in voxels), ``tile`` ((tx, ty)),
    ``scans`` and ``stamps`` (indices and stamps of the scans the first pass found meeting it);
    ``log_start_ns``: set for a scan log whose scans pass the ingest pipeline unchanged
    (`windowed_reading`), which is then read in time windows around the tile's runs of scans.
    """
    from mapqual.core.mapping.mapper import OccupancyMapper
    from mapqual.core.mapping.tiles import TileGrid, map_tile, select_scans
    from mapqual.formats.sources.registry import IngestOptions, open_scan_source

    cpu0 = time.process_time()
    p = spec.params
    kw = dict(p["mapper"])
    grid = TileGrid(float(kw["res"]), int(p["n"]))
    fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in p["ingest"].items()}
    options = IngestOptions(**fields)  # lists back to tuples (the task's parameters may pass JSON)
    windowed = p.get("log_start_ns") is not None
    if windowed:  # a plain scan log: read only the runs of the tile's scans
        scans = _windowed_scans(p, options, grid.res)
    else:  # any other source: streamed from its start through the ingest pipeline
        src = open_scan_source(p["source"], options, res=grid.res)
        scans = select_scans(src, np.asarray(p["scans"]), np.asarray(p["stamps"]), where=str(p["source"]))
    mapper = OccupancyMapper(**kw, threads=1)  # one thread per worker, as the local cluster runs them
    tm = map_tile(scans, grid, (int(p["tile"][0]), int(p["tile"][1])), mapper)
    keys = tm.keys
    table = {"kx": keys[:, 0], "ky": keys[:, 1], "kz": keys[:, 2], "logodds": tm.values}
    meta = {
        "scans": tm.scans,
        "rays": tm.rays,
        "seconds": tm.seconds,
        "cpu_seconds": time.process_time() - cpu0,  # the worker process's CPU time in this task
        "blocks": tm.blocks,
        "map_memory_bytes": tm.memory_bytes,
        "source_reads": 1 + int(np.count_nonzero(np.diff(p["scans"]) != 1)) if windowed else 1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "worker_peak_rss_bytes": _peak_rss_bytes(),
    }
    return TaskOutput(table, meta)


def stats_tile_task(spec: TaskSpec) -> TaskOutput:
    """One tile of a tiled ``stats`` (Dask task): stream the source, keep the scans the first
    pass found reaching the tile, return its observed cells (`mapqual.core.stats.tiled`).

    ``spec.params``: ``source``, ``ingest``, ``scans``, ``stamps``, ``log_start_ns`` as
    `map_tile_task`'s; ``lo``/``hi`` (the tile's cells), ``stats`` (`tile_stats`' keywords).
    """
    from mapqual.core.mapping.tiles import select_scans
    from mapqual.core.stats.tiled import seen_cells, tile_stats
    from mapqual.formats.sources.registry import IngestOptions, open_scan_source

    cpu0, t0 = time.process_time(), time.perf_counter()
    p = spec.params
    fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in p["ingest"].items()}
    options = IngestOptions(**fields)
    kw = dict(p["stats"])
    if kw.get("z_range") is not None:
        kw["z_range"] = (float(kw["z_range"][0]), float(kw["z_range"][1]))
    if p.get("log_start_ns") is not None:  # a plain scan log: read only the runs of the tile's scans
        scans = _windowed_scans(p, options, None)
    else:
        src = open_scan_source(p["source"], options)
        scans = select_scans(src, np.asarray(p["scans"]), np.asarray(p["stamps"]), where=str(p["source"]))
    grid = tile_stats(scans, p["lo"], p["hi"], **kw)
    meta = {
        "scans": len(p["scans"]),
        "seconds": time.perf_counter() - t0,
        "cpu_seconds": time.process_time() - cpu0,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "worker_peak_rss_bytes": _peak_rss_bytes(),
    }
    return TaskOutput(seen_cells(grid), meta)


def windowed_reading(kind: str, options: IngestOptions, georef: dict | None) -> bool:
    """Whether a source may be read in time windows (`_windowed_scans`) and give the same scans:
    a scan log (scans already posed, one per stamp) whose ingest pipeline keeps every scan as it
    is and holds no state across scans (no ``--every``, motion or turning filter, pose noise,
    transform, or recentring shift)."""
    o = options
    plain = (
        o.every == 1
        and not o.motion_filter
        and o.max_yaw_rate is None
        and not o.pose_noise_level
        and o.transform is None
    )
    shift = (georef or {}).get("shift") or [0.0, 0.0, 0.0]
    return kind == "scanlog" and plain and not any(float(v) for v in shift)


def _windowed_scans(p: Mapping[str, Any], options: IngestOptions, res: float | None) -> Iterator[Scan]:
    """The tile's scans of a plain scan log (`windowed_reading`): one read per run of consecutive
    scan indices, its time window bracketing the run's stamps (1–2 ns of slack for the seconds'
    rounding in ``--start``/``--end``), scans picked by stamp and counted."""
    from dataclasses import replace

    from mapqual.core.base.errors import MappingError
    from mapqual.formats.sources.registry import open_scan_source

    idx, stamps = np.asarray(p["scans"], np.int64), np.asarray(p["stamps"], np.int64)
    t0 = int(p["log_start_ns"])
    cuts = np.flatnonzero(np.diff(idx) != 1) + 1
    for run in np.split(np.arange(len(idx)), cuts):
        want = stamps[run]
        a, b = int(want[0]), int(want[-1])
        window = replace(options, start=max(0, a - t0 - 1) * 1e-9, end=(b - t0 + 2) * 1e-9, recentre="none")
        wanted = set(want.tolist())
        got = 0
        for scan in open_scan_source(p["source"], window, res=res):
            if int(scan.stamp_ns) in wanted:
                got += 1
                yield scan
        if got != len(want):
            raise MappingError(
                f"{p['source']}: {got} of the {len(want)} scans between stamps {a} and {b} found on "
                "re-reading; the scan log changed since the first pass?"
            )


def metrics_tile_task(spec: TaskSpec) -> TaskOutput:
    """One tile of a tiled ``eval-metrics`` (Dask task): the metrics of the tile's cuboids.

    ``spec.params``: ``tile_file`` (the tile's ``.ot``, read on the worker; None for none),
    ``res``, ``cuboid``, ``z_offset``, ``key_lo`` (the voxel key of the cuboid box's lower
    corner), ``gt`` (the reference's 0/1 voxels of the box, uint8 (X, Y, Z): shipped in the
    task, so workers need no copy of the reference), ``occ_thresholds``, ``reg_dists``,
    ``metrics``, ``options`` (`evaluate_cuboids`' keywords). The box covers whole cuboids of
    one tile, so the map's voxels there are the tile's own, unknown = 0.5 as in the merged map.
    Returns the metric table with the cuboid indices, ``occ`` and ``observed``; ``meta`` holds
    `occupancy counts` for the ``--occ-threshold`` check.
    """
    from mapqual.core.base.grid import VoxelGrid
    from mapqual.core.quality.cuboids import extract_cuboids
    from mapqual.core.quality.metrics import evaluate_cuboids
    from mapqual.formats.octomap.tree_files import read_octree_leaves

    t0 = time.perf_counter()
    p = spec.params
    res = float(p["res"])
    gt = np.asarray(p["gt"], np.uint8)
    lo = np.asarray(p["key_lo"], np.int64)
    logodds = np.full(gt.shape, np.nan, np.float32)
    if p.get("tile_file"):
        lv = read_octree_leaves(p["tile_file"]).expanded()
        rel = np.asarray(lv.keys, np.int64) - lo
        inside = np.all((rel >= 0) & (rel < np.array(gt.shape)), axis=1)
        r = rel[inside]
        logodds[r[:, 0], r[:, 1], r[:, 2]] = np.asarray(lv.values, np.float32)[inside]
    map_grid = VoxelGrid(logodds, res, lo, kind="logodds")
    ref_grid = VoxelGrid(gt.astype(np.float32), res, lo, kind="probability")
    cset = extract_cuboids(map_grid, ref_grid, float(p["cuboid"]), float(p["z_offset"]))
    ps = tuple(float(x) for x in p["occ_thresholds"])
    table = evaluate_cuboids(cset, ps, tuple(float(x) for x in p["reg_dists"]), p["metrics"], **p["options"])
    rec = np.asarray(cset.rec)
    out = {"ix": cset.index[:, 0], "iy": cset.index[:, 1], "iz": cset.index[:, 2]}
    out |= {"occ": cset.occ, "observed": cset.observed, **table}
    meta = {
        "occupied": int((rec > np.float64(0.5)).sum()),  # the occupancy check's counts (float64 compare)
        "above": [int((rec > np.float64(x)).sum()) for x in ps],
        "top": float(rec.max()) if rec.size else None,
        "seconds": time.perf_counter() - t0,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
        "worker_peak_rss_bytes": _peak_rss_bytes(),
    }
    return TaskOutput(out, meta)
