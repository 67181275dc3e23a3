"""``mapqual.viewpoint_stats``: the viewpoint-statistics grid G of a recording (thesis ch. 5).

What ``mapqual stats`` computes before it writes: every ray of every scan, cut at
``max_range``, walked through a grid of ``cuboid`` cells aligned with eval-metrics'
cuboids (n_obs, r_min, n_Ω, σ_θ, n_hits, r_mean, r_max per cell). The CLI then writes the
grid (``.npz``), its per-cell table and the top-down maps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from mapqual.progress import ProgressFn, Reporter, WarnFn


@dataclass
class StatsResult:
    """The statistics grid and what it was computed from.

    ``grid``: the `StatsGrid` (``to_table()`` gives the per-cell columns, ``statistic(name)``
    one layer); ``source``: the opened scan source (``summary``); ``rays``: rays walked;
    ``seconds``: with reading.
    """

    grid: Any  # `mapqual.core.stats.grid.StatsGrid`
    source: Any  # a scan source (`mapqual.formats.sources.base.ScanSource`)
    parameters: dict
    provenance: dict
    rays: int
    seconds: float
    warnings: list[str] = field(default_factory=list)

    @property
    def loss_note(self) -> str | None:
        """A sentence when many scans were dropped for a problem of the recording."""
        return self.source.summary.loss_note()

    def to_table(self) -> dict:
        """One row per cell: index, corner and every statistic (1-D numpy arrays)."""
        return self.grid.to_table()


def viewpoint_stats(
    source,
    *,
    cuboid: float = 1.0,
    sectors: int = 32,
    max_range: float = 20.0,
    z_offset: float = 0.0,
    z_range: tuple[float, float] | None = None,
    extent: tuple[float, float, float, float, float, float] | None = None,
    ingest=None,
    progress: ProgressFn | None = None,
    on_warning: WarnFn | None = None,
) -> StatsResult:
    """The viewpoint statistics of every scan of ``source`` (a path); nothing is written.

    ``ingest``: an `IngestOptions` for sources read on the fly. StatsError when no scan
    was kept or no cell observed. ``progress("viewpoint statistics", done, total)``
    follows the scans. The parameters are checked before the source is read.
    """
    from mapqual.core.base.errors import StatsError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.stats.viewpoint_stats import ViewpointStats
    from mapqual.formats.sources.registry import IngestOptions, open_scan_source

    rep = Reporter(progress, on_warning)
    options = ingest if ingest is not None else IngestOptions()
    vs = ViewpointStats(
        cuboid=cuboid,
        sectors=sectors,
        max_range=max_range,
        extent=extent or None,
        z_offset=z_offset,
        z_range=z_range or None,
    )  # the parameters, checked before the source is read
    src = open_scan_source(source, options)
    vs.grid.frame_id = getattr(src, "frame_id", None) or options.fixed_frame  # a scan log keeps its frame
    t0 = time.perf_counter()
    for scan in rep.track(src, "viewpoint statistics", len(src)):
        vs.update(scan)
    elapsed = time.perf_counter() - t0
    if vs.grid.scans == 0:
        raise StatsError(f"{source}: no scan kept{src.summary.why_none()}; nothing written")
    if 0 in vs.grid.shape or not (vs.grid.statistic("n_obs") > 0).any():
        where = f" inside --extent {' '.join(f'{v:g}' for v in extent)}" if extent else ""
        raise StatsError(f"{source}: no cell{where} was observed ({vs.grid.scans} scans); nothing written")
    params = {
        "cuboid": cuboid,
        "sectors": sectors,
        "max_range": max_range,
        "z_offset": z_offset,
        "z_range": list(z_range) if z_range else None,
        "extent": list(extent) if extent else None,
        "ingest": options.__dict__,
    }
    rc = getattr(src, "recentring", None)  # --recentre: the shift the cells are in
    prov = provenance(
        parameters=params,
        source=str(source),
        ingest=src.summary.as_dict(),
        georef=rc.record() if rc is not None else None,
    )
    if src.summary.loss_note():  # kept, not passed on: the CLI shows it after its output
        rep.warnings.append(f"{source}: {src.summary.loss_note()}")
    return StatsResult(vs.result(), src, params, prov, vs.rays, elapsed, rep.warnings)
