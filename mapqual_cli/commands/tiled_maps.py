"""``mapqual build-map SOURCE --tile T -o MAP.tiles/``: the tiled map on Dask (docs/maps.md, "Tiled maps").

build-map's own module (`mapqual_cli.commands.maps`) hands over here when ``--tile``,
``--workers`` or ``--scheduler`` is given; `mapqual.tiled_maps.build_tiled_map` does the work.
"""

from __future__ import annotations

from pathlib import Path


def build_tiled(source, output: Path, tile, workers, scheduler, mapper: dict, refused: dict, kwargs: dict):
    """Check the flags, build the tiled map, print the summary."""
    import mapqual.tiled_maps as tiled_api
    from mapqual.core.base.errors import ConfigError
    from mapqual.formats.files.atomic import check_result_dir
    from mapqual_cli import ui
    from mapqual_cli.commands.ingest import options_from_kwargs, summary_rows

    if tile is None:
        raise ConfigError("--workers and --scheduler apply to a tiled map: add --tile M (and -o MAP.tiles/)")
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers and --scheduler exclude each other (a scheduler has its own workers)")
    bad = [flag for flag, on in refused.items() if on]
    if bad:
        raise ConfigError(
            f"{', '.join(bad)}: not with --tile (a tiled map is .ot tiles mapped by the native engine, "
            "one thread per worker); drop it, or drop --tile"
        )
    output = Path(output)
    if output.suffix.lower() in (".ot", ".bt", ".npz"):
        raise ConfigError(f"-o {output}: with --tile the map is a folder (e.g. -o MAP.tiles/), not a file")
    check_result_dir(output, "build-map", [source])  # before any work: never lose a file
    options = options_from_kwargs(kwargs)
    with ui.api_progress() as progress:
        built = tiled_api.build_tiled_map(
            source,
            output,
            tile=tile,
            **mapper,
            workers=workers,
            scheduler=scheduler,
            ingest=options,
            progress=progress,
            on_warning=ui.warn,
        )
    note = built.ingest.loss_note()  # shown with --quiet too: the map misses these scans
    if note:
        ui.warn(f"{source}: {note}")
    num, Value = ui.num, ui.Value
    idx, st = built.index, built.stats
    counts = built.counts()
    rss = built.peak_rss_by_worker()
    rss_max = max(rss.values()) if rss else 0
    tiles = built.tiles
    rays = sum(int(t.get("rays", 0)) for t in tiles)
    task_s = sum(float(t.get("seconds", 0.0)) for t in tiles)
    task_cpu = sum(float(t.get("cpu_seconds", 0.0)) for t in tiles)
    rows = summary_rows(built.ingest) + [
        ("tile", num(idx["tile_m"], "g", "m", key="tile_m")),
        ("tiles written", len(tiles)),
        ("tiles met but empty", len(idx["tiles_empty"])),
        (
            "workers",
            Value(len(rss), f"{len(rss)}" + (f" ({scheduler})" if scheduler else " (local cluster)")),
        ),
        ("scans mapped", st.scans),
        ("points inserted", num(st.points_inserted, ",")),
        ("  dropped: not finite", st.points_nonfinite),
        ("  dropped: outside --z-range", st.points_outside_z),
        ("  skipped: beyond the key range", st.points_outside_keys),
        ("  rays cut at --max-range", num(st.rays_truncated, ",")),
        ("rays traced (all tiles)", num(rays, ",", key="rays_traced")),
        ("voxels known", num(counts["known"], ",")),
        ("voxels occupied (p > 0.5)", num(counts["occupied"], ",", key="voxels_occupied")),
        ("voxels free", num(counts["free"], ",")),
        ("peak RSS per worker (max)", num(rss_max / 2**20, ".0f", "MiB", key="peak_rss_per_worker_mib")),
        ("time (first pass)", num(built.seconds_index, ".2f", "s", key="time_index_s")),
        ("time (tiles, wall)", num(built.seconds_tiles, ".2f", "s", key="time_tiles_s")),
        ("time (tile tasks, summed)", num(task_s, ".2f", "s", key="time_tasks_s")),
        ("CPU (tile tasks, summed)", num(task_cpu, ".2f", "s", key="cpu_tasks_s")),
        (
            "points/s (wall)",
            num(st.points_inserted / max(built.seconds_tiles, 1e-9), ",.0f", key="points_per_s"),
        ),
        ("written", str(output)),
    ]
    ui.summary_table(f"build-map {source} -> {output}", rows, ("", ""), outputs=[str(output)])
