"""``mapqual.build_map``: an occupancy map from every scan of a source (thesis §3.1.1).

What ``mapqual build-map`` does before it writes: open the source (scan log, ROS 1/2 bag,
MCAP, OctoMap ``.graph``, cloud file or folder; ingested on the fly with `IngestOptions`), insert
every scan with OctoMap's semantics, check what came out. The CLI then writes the map
(``.ot``/``.bt``/``.npz``) and its preview from the returned `BuiltMap`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from mapqual.core.mapping.config import CLAMP_MAX, CLAMP_MIN, MAX_RANGE, PROB_HIT, PROB_MISS, RES
from mapqual.progress import ProgressFn, Reporter, WarnFn

if TYPE_CHECKING:  # numpy stays unloaded until a map is built (the CLI reads the defaults at start)
    from mapqual.core.base.grid import VoxelGrid


@dataclass
class BuiltMap:
    """A finished map: the mapper holding it, what was read, and the provenance to embed.

    ``mapper``: the engine's mapper (``to_grid()``, ``counts()``, ``to_octree_nodes()``,
    ``stats``); ``source``: the opened scan source (its ``summary`` counts what was read,
    kept and dropped); ``seconds``: mapping with reading; ``warnings``: what
    ``on_warning`` was given, then the source's loss note if many scans were dropped for a
    problem of the recording (`loss_note`; not passed to ``on_warning``).
    """

    mapper: Any  # the engine's mapper (native or OctoMap's library)
    source: Any  # a scan source (`mapqual.formats.sources.base.ScanSource`)
    engine: str
    provenance: dict
    seconds: float
    warnings: list[str] = field(default_factory=list)

    @property
    def res(self) -> float:
        return self.mapper.res

    @property
    def stats(self):
        """The mapper's counters (scans, points inserted, dropped, rays truncated, time)."""
        return self.mapper.stats

    @property
    def loss_note(self) -> str | None:
        """A sentence when many scans were dropped for a problem of the recording."""
        return self.source.summary.loss_note()

    @property
    def ingest(self):
        """The source's `IngestSummary`."""
        return self.source.summary

    def counts(self) -> dict:
        """Voxels known, occupied (p > 0.5) and free."""
        return self.mapper.counts()

    def to_grid(self, metadata: dict | None = None) -> VoxelGrid:
        """The map as a dense `VoxelGrid` (log-odds, as OctoMap keeps them)."""
        return self.mapper.to_grid(metadata=metadata)


def build_map(
    source,
    *,
    res: float = RES,
    max_range: float | None = MAX_RANGE,
    z_range: tuple[float, float] | None = None,
    prob_hit: float = PROB_HIT,
    prob_miss: float = PROB_MISS,
    clamp_min: float = CLAMP_MIN,
    clamp_max: float = CLAMP_MAX,
    engine: str = "native",
    threads: int | None = None,
    ingest=None,
    progress: ProgressFn | None = None,
    on_warning: WarnFn | None = None,
) -> BuiltMap:
    """Build the map of every scan of ``source`` (a path); nothing is written or printed.

    ``ingest``: an `IngestOptions` (default: its defaults) for sources read on the fly.
    The other keywords are build-map's options. MappingError when no scan or no point
    could be mapped, or when most points lie beyond OctoMap's key range.
    ``progress("mapping (ENGINE)", done, total)`` follows the scans.
    """
    from mapqual.core.base.provenance import provenance
    from mapqual.formats.octomap.engines import make_mapper
    from mapqual.formats.sources.registry import IngestOptions, open_scan_source

    rep = Reporter(progress, on_warning)
    options = ingest if ingest is not None else IngestOptions()
    src = open_scan_source(source, options, res=res)  # res: --recentre auto's key-range rule
    mapper = make_mapper(
        engine,
        res=res,
        max_range=max_range,
        prob_hit=prob_hit,
        prob_miss=prob_miss,
        clamp_min=clamp_min,
        clamp_max=clamp_max,
        z_range=z_range or None,
        threads=threads,
        frame_id=getattr(src, "frame_id", None) or options.fixed_frame,
    )  # a scan log keeps its frame
    t0 = time.perf_counter()
    for scan in rep.track(src, f"mapping ({engine})", len(src)):
        mapper.insert_scan(scan)
    mapper.flush()
    elapsed = time.perf_counter() - t0
    st = mapper.stats
    check_mapped(source, st, mapper.res, mapper.max_range, src, rep)
    rc = getattr(src, "recentring", None)  # a georef.Recentring (open_scan_source), or None
    prov = provenance(
        parameters={**mapper.parameters, "ingest": options.__dict__},
        source=str(source),
        ingest=src.summary.as_dict(),
        mapping=st.as_dict(),
        georef=rc.record() if rc is not None else None,
    )
    if src.summary.loss_note():  # kept, not passed on: the CLI shows it after its output
        rep.warnings.append(f"{source}: {src.summary.loss_note()}")
    return BuiltMap(mapper, src, engine, prov, elapsed, rep.warnings)


def check_mapped(source, st, res: float, max_range: float | None, src, rep: Reporter) -> None:
    """What build-map (and its tiled form, `mapqual.tiled_maps`) checks once the run is counted:
    a MappingError when no scan or no point was mapped, or most points lie beyond OctoMap's key
    range; warnings for some points beyond it, rays mostly cut at ``max_range``, and cloud files
    whose float32 coordinates are coarser than ``res``. ``st``: the run's `MapperStats`."""
    from mapqual.core.base.errors import MappingError
    from mapqual.core.base.grid import KEY_OFFSET

    if st.scans == 0:
        raise MappingError(
            f"{source}: no scan to map (empty source or every scan filtered out{src.summary.why_none()}); "
            "nothing written"
        )
    if st.points_inserted == 0:
        raise MappingError(f"{source}: {st.scans} scans but no point left to insert; nothing written")
    if st.points_outside_keys:
        span = KEY_OFFSET * res
        what = (
            f"{source}: {st.points_outside_keys:,} of {st.points_inserted:,} points lie beyond OctoMap's "
            f"key range at --res {res:g} m (coordinates within ±{span:g} m of the frame's origin); "
            "their rays are skipped, as OctoMap does"
        )
        if 2 * st.points_outside_keys > st.points_inserted:
            rc = getattr(src, "recentring", None)
            shift = "" if rc is None else f", recentred by {rc.record()['shift']} ({rc.how})"
            raise MappingError(
                f"{what}{shift}. A frame far from its origin (UTM?): --recentre auto, or a shift "
                "--recentre 'X Y Z', moves it near the origin; or a resolution too fine; nothing written"
            )
        rep.warn(what)
    if max_range is not None and st.rays_truncated > 0.9 * st.points_inserted:
        rep.warn(
            f"{source}: {st.rays_truncated / st.points_inserted:.0%} of the rays are longer than "
            f"--max-range {max_range:g} m and mark no occupied voxel: points in millimetres, "
            "or --max-range too short?"
        )
    steps = getattr(src, "coordinate_steps", None)  # cloud files: float32 coarser than res/4?
    coarse = steps.warning(res) if steps is not None else None
    if coarse:
        rep.warn(coarse)
