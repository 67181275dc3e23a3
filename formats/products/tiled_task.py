"""The Dask task of one tile of a tiled map (``build-map --tile``; `mapqual.formats.products.tiled_map`).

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

import numpy as np

from mapqual.core.runner import TaskOutput, TaskSpec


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
    options = IngestOptions(**{k: tuple(v) if isinstance(v, list) else v for k, v in p["ingest"].items()})
    windowed = p.get("log_start_ns") is not None
    if windowed:  # a plain scan log: read only the runs of the tile's scans
        scans = _windowed_scans(p, options, grid.res)
    else:  # any other source: streamed from its start through the ingest pipeline
        src = open_scan_source(p["source"], options, res=grid.res)
        scans = select_scans(src, np.asarray(p["scans"]), np.asarray(p["stamps"]), where=str(p["source"]))
    mapper = OccupancyMapper(**kw, threads=1)  # one thread per worker, as the local cluster runs them
    tm = map_tile(scans, grid, tuple(int(t) for t in p["tile"]), mapper)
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


def windowed_reading(kind: str, options, georef: dict | None) -> bool:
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


def _windowed_scans(p: dict, options, res: float):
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
