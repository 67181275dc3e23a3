"""``mapqual stats``, ``test-indicators``, ``train-predictor``, ``predict-quality`` (thesis ch. 5).

* ``stats SOURCE -o STATS.npz``: the viewpoint-statistics grid G of a recording (ingest
  options as every scan-reading command), its per-cell table ``STATS.csv`` (+ ``.parquet``)
  and top-down maps ``STATS.<statistic>.png``;
* ``test-indicators``: one-sided Mann–Whitney tests per experiment and the Table 5.3 ratios;
* ``train-predictor``: random forests per set from the statistics, with their report;
* ``predict-quality``: quality predicted per cell of a stats grid, without any reference.

An experiment is a pair ``--stats S --metrics M`` (repeat the pair per experiment, in order;
M an eval-metrics result folder or its cuboids.csv), or one line ``STATS METRICS [WORLD]``
of a ``--pairs`` file.
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.commands.ingest import ingest_options, options_from_kwargs, summary_rows

STAT_PLOTS = ("n_obs", "r_min", "n_omega", "sigma_theta", "n_hits", "r_mean", "r_max")


# --------------------------------------------------------------------------- mapqual stats
@click.command("stats", context_settings=CONTEXT_SETTINGS)
@click.argument("source", type=click.Path())
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Stats grid to write (.npz); the per-cell table and the plots are written beside it.",
)
@click.option(
    "--cuboid",
    type=float,
    default=1.0,
    show_default=True,
    help="Cell edge RES of G (m), as eval-metrics' --cuboid.",
)
@click.option(
    "--sectors", type=int, default=32, show_default=True, help="Azimuth sectors m of n_Ω (at most 64)."
)
@click.option(
    "--max-range",
    type=float,
    default=20.0,
    show_default=True,
    help="Rays are cut at this range, as the map's (m).",
)
@click.option(
    "--z-offset",
    type=float,
    default=0.0,
    show_default=True,
    help="Height where the z tiling starts (eval-metrics' --z-offset).",
)
@click.option(
    "--z-range",
    nargs=2,
    type=float,
    default=None,
    metavar="ZMIN ZMAX",
    help="Drop points (with their rays) outside this height band, as build-map's --z-range.",
)
@click.option(
    "--extent",
    nargs=6,
    type=float,
    default=None,
    metavar="XMIN YMIN ZMIN XMAX YMAX ZMAX",
    help="Record statistics only inside this box (default: wherever rays go).",
)
@click.option("--plots/--no-plots", default=True, show_default=True, help="Write the top-down maps.")
@ingest_options
def stats(source, output, cuboid, sectors, max_range, z_offset, z_range, extent, plots, **kwargs):
    """Viewpoint statistics (n_obs, r_min, n_Ω, σ_θ, n_hits, r_mean, r_max) of every scan of SOURCE.

    Every ray, cut at --max-range, is walked through a grid of --cuboid cells aligned with
    the cuboids of eval-metrics; each cell crossed is updated once per scan.
    """
    from mapqual.core.base.errors import ConfigError, StatsError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.stats.viewpoint_stats import ViewpointStats
    from mapqual.formats.files.atomic import atomic_set
    from mapqual.formats.products.stats_file import save_stats_npz, write_stats_table
    from mapqual.formats.sources.registry import open_scan_source
    from mapqual_cli import ui

    if output.suffix.lower() != ".npz":
        raise ConfigError(f"-o {output}: the stats grid is an .npz file; name it *.npz")
    ui.check_output_place(output, "-o", inputs=[source])
    for side in (
        output.with_suffix(".csv"),
        output.with_suffix(".parquet"),  # -o itself: check_output_place
        *(output.with_name(f"{output.stem}.{n}.png") for n in STAT_PLOTS),
    ):
        if side.is_dir():  # checked up front: the files are written one after another
            raise ConfigError(f"-o {output}: {side} is a folder where stats writes a file; choose another -o")
    from mapqual.formats.files.ownership import check_replaceable

    check_replaceable(output, "-o", "mapqual-stats")
    sides = [(output.with_suffix(".csv"), "mapqual-table"), (output.with_suffix(".parquet"), "mapqual-table")]
    if (
        not output.is_file()
    ):  # beside a previous stats grid its plots are its own (older ones carry no provenance)
        sides += [(output.with_name(f"{output.stem}.{n}.png"), "mapqual-picture") for n in STAT_PLOTS]
    for side, kind in sides:
        check_replaceable(side, "-o", kind)  # the side files a run writes beside the grid
    options = options_from_kwargs(kwargs)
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
    for scan in ui.track(src, "viewpoint statistics", len(src)):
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
    prov = provenance(parameters=params, source=str(source), ingest=src.summary.as_dict())
    grid = vs.result()
    figures = []
    with atomic_set() as stage:  # grid, table and plots: all published, or none
        staged = stage(output)
        save_stats_npz(grid, staged, prov)
        tables = [output.with_name(p.name) for p in write_stats_table(grid, staged.with_suffix(".csv"), prov)]
        if plots:
            from mapqual_cli.plots.stats import plot_layers

            cols = grid.to_table()
            for name in STAT_PLOTS:
                f = plot_layers(
                    cols,
                    cols[name],
                    name,
                    staged.with_name(f"{output.stem}.{name}.png"),
                    grid.cuboid,
                    f"mapqual stats {Path(source).name}",
                    f"{name} per cell — {Path(source).name}",
                )
                if f:
                    figures.append(f)
    made = {Path(output.with_name(Path(f).name)) for f in figures}
    for (
        name
    ) in STAT_PLOTS:  # a previous run's plots this run did not redo (--no-plots, a skipped plot): stale
        old = output.with_name(f"{output.stem}.{name}.png")
        if old not in made and old.is_file():
            old.unlink()  # checked above: a mapqual picture, or a plot beside the previous stats grid
    d = grid.describe()
    if src.summary.loss_note():  # shown with --quiet too: the output misses these scans
        ui.warn(f"{source}: {src.summary.loss_note()}")
    rows = summary_rows(src.summary) + [
        ("rays walked", vs.rays),
        ("cells observed", d["observed_cells"]),
        ("max n_obs", d["max_n_obs"]),
        ("grid (cells)", " × ".join(map(str, d["shape"]))),
        ("time", f"{elapsed:.1f} s"),
        ("rays/s (with reading)", f"{vs.rays / max(elapsed, 1e-9):,.0f}"),
        ("written", ", ".join(str(p) for p in [output, *tables])),
        ("plots", f"{len(figures)} PNG beside the grid" if figures else "none"),
    ]
    ui.summary_table(f"stats {source} -> {output}", rows, ("", ""))


# --------------------------------------------------------------------------- experiments
def _experiment_options(fn):
    opts = [
        click.option(
            "--stats",
            "stats_paths",
            multiple=True,
            type=click.Path(path_type=Path),
            help="Stats grid (.npz) or per-cell table of one experiment; repeat per experiment.",
        ),
        click.option(
            "--metrics",
            "metrics_paths",
            multiple=True,
            type=click.Path(path_type=Path),
            help="eval-metrics result folder (or its cuboids.csv) of the same experiment; repeat, same order.",
        ),
        click.option(
            "--pairs",
            type=click.Path(exists=True, dir_okay=False, path_type=Path),
            help="Text file, one experiment per line: STATS METRICS [WORLD] (# comments).",
        ),
        click.option(
            "--world",
            "worlds",
            multiple=True,
            help="World type of each --stats/--metrics pair (same order), for --group-by world.",
        ),
        click.option(
            "--occ-metric", default="ahd@0.8", show_default=True, help="Quality column of U_occ cuboids."
        ),
        click.option(
            "--empty-metric", default="l1", show_default=True, help="Quality column of U_empty cuboids."
        ),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def _pairs(stats_paths, metrics_paths, pairs_file, worlds) -> list[tuple[Path, Path, str]]:
    from mapqual.core.base.errors import ConfigError

    if len(stats_paths) != len(metrics_paths):
        raise ConfigError(
            f"--stats given {len(stats_paths)} times but --metrics {len(metrics_paths)} times; "
            "give one --metrics per --stats, in the same order"
        )
    if worlds and len(worlds) != len(stats_paths):
        raise ConfigError(f"--world given {len(worlds)} times for {len(stats_paths)} experiments")
    out = [
        (Path(s), Path(m), worlds[i] if worlds else "all")
        for i, (s, m) in enumerate(zip(stats_paths, metrics_paths))
    ]
    if pairs_file:
        from mapqual.formats.files.text_file import read_text_file

        for n, line in enumerate(read_text_file(pairs_file, "--pairs list", ConfigError).splitlines(), 1):
            parts = line.split("#")[0].split()
            if not parts:
                continue
            if len(parts) not in (2, 3):
                raise ConfigError(f"{pairs_file}:{n}: expected 'STATS METRICS [WORLD]'; got {line.strip()!r}")
            base = Path(pairs_file).parent
            out.append((base / parts[0], base / parts[1], parts[2] if len(parts) == 3 else "all"))
    if not out:
        raise ConfigError("no experiment given: use --stats S --metrics M (repeat) or --pairs FILE")
    return out


def _stats_table(path: Path):
    cols, settings = stats_table_settings(path)
    return cols, settings["cuboid"], settings["z_offset"]


SETTING_NAMES = ("cuboid", "sectors", "max_range", "z_offset")  # what makes two stats grids comparable


def stats_table_settings(path: Path) -> tuple[dict, dict]:
    """(columns, settings) of a stats grid (.npz) or table (.csv/.parquet); settings holds
    `SETTING_NAMES` (a table written before max_range was recorded has None there)."""
    from mapqual.core.base.errors import StatsError
    from mapqual.formats.products.stats_file import load_stats_npz, read_table

    if path.suffix.lower() == ".npz":
        g = load_stats_npz(path)
        return g.to_table(), {
            "cuboid": float(g.cuboid),
            "sectors": int(g.sectors),
            "max_range": float(g.max_range),
            "z_offset": float(g.z_offset),
        }
    cols, meta = read_table(path)
    if "cuboid" not in meta:
        raise StatsError(f"{path}: not a mapqual stats table (no cuboid size in its metadata)")
    from mapqual.formats.products.stats_file import check_stat_columns

    check_stat_columns(path, cols)
    try:
        return cols, {
            "cuboid": float(meta["cuboid"]),
            "sectors": None if meta.get("sectors") is None else int(meta["sectors"]),
            "max_range": None if meta.get("max_range") is None else float(meta["max_range"]),
            "z_offset": float(meta.get("z_offset", 0.0)),
        }
    except (TypeError, ValueError):
        raise StatsError(
            f"{path}: damaged stats table metadata (cuboid, sectors, max_range, z_offset)"
        ) from None


def check_same_settings(a: dict, b: dict, what_a: str, what_b: str) -> None:
    """StatsError when two stats settings differ (None: unknown, not compared)."""
    import math

    from mapqual.core.base.errors import StatsError

    off = [
        k
        for k in SETTING_NAMES
        if a.get(k) is not None
        and b.get(k) is not None
        and not math.isclose(float(a[k]), float(b[k]), rel_tol=1e-9, abs_tol=1e-9)
    ]
    if off:
        diff = ", ".join(f"{k} {a[k]:g} vs {b[k]:g}" for k in off)
        raise StatsError(
            f"{what_a} and {what_b} have different viewpoint-statistics settings ({diff}); "
            "the statistics are not comparable: recompute one with the other's --cuboid / --sectors / "
            "--max-range / --z-offset"
        )


def _metrics_param(meta: dict, keys=("cuboid", "RES", "cuboid_size")) -> float | None:
    """A number the metrics table's metadata records (its own, its parameters, its provenance's)."""
    prov = meta.get("provenance") if isinstance(meta.get("provenance"), dict) else {}
    for d in (meta, meta.get("parameters", {}), prov.get("parameters", {})):
        if isinstance(d, dict):
            for k in keys:
                if isinstance(d.get(k), (int, float)) and not isinstance(d.get(k), bool):
                    return float(d[k])
    return None


def _unique_name(s_path: Path, names: set) -> str:
    """The experiment's name: the stats file's stem, else with its folder, else numbered."""
    for cand in (s_path.stem, f"{s_path.parent.name}/{s_path.stem}"):
        if cand not in names:
            return cand
    k = 2
    while f"{s_path.parent.name}/{s_path.stem}#{k}" in names:
        k += 1
    return f"{s_path.parent.name}/{s_path.stem}#{k}"


def load_experiments(stats_paths, metrics_paths, pairs_file, worlds, occ_metric, empty_metric):
    """Join every experiment; returns (dataset columns, per-experiment info rows)."""
    from mapqual.core.base.errors import StatsError
    from mapqual.core.stats.dataset import concat, join_experiment, metrics_table_path
    from mapqual.formats.products.stats_file import read_table

    tables, info, names = [], [], set()
    first = None
    for s_path, m_path, world in _pairs(stats_paths, metrics_paths, pairs_file, worlds):
        stats_cols, settings = stats_table_settings(s_path)
        cuboid, z_off = settings["cuboid"], settings["z_offset"]
        if first is None:
            first = (s_path, settings)
        else:
            check_same_settings(first[1], settings, str(first[0]), str(s_path))
        m_file = metrics_table_path(m_path)
        m_cols, m_meta = read_table(m_file)
        mc = _metrics_param(m_meta)
        if mc is not None and abs(mc - cuboid) > 1e-9:
            raise StatsError(
                f"{m_file}: cuboids of {mc} m but {s_path} has cells of {cuboid} m; use the same --cuboid"
            )
        mz = _metrics_param(m_meta, ("z_offset",))
        if mz is not None and abs(mz - z_off) > 1e-9:
            raise StatsError(
                f"{m_file}: cuboids tiled from z = {mz:g} m but {s_path} has cells from z = {z_off:g} m; "
                "use the same --z-offset for stats and eval-metrics"
            )
        name = _unique_name(s_path, names)
        names.add(name)
        t, counts = join_experiment(
            stats_cols, m_cols, cuboid, z_off, name, world, occ_metric, empty_metric, str(m_file)
        )
        if counts["kept"] == 0:
            raise StatsError(
                f"{s_path} + {m_file}: no cuboid is both observed by the map and by the stats; "
                "are they from the same run and frame?"
            )
        tables.append(t)
        info.append(
            {
                "experiment": name,
                "world": world,
                "stats": str(s_path),
                "metrics": str(m_file),
                "stats_settings": settings,
                **counts,
            }
        )
    return concat(tables), info


# --------------------------------------------------------------------------- test-indicators
@click.command("test-indicators", context_settings=CONTEXT_SETTINGS)
@_experiment_options
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path), help="Result folder."
)
@click.option(
    "--alpha", type=float, default=0.05, show_default=True, help="Significance level of the ratio table."
)
@click.option(
    "--z-layer", type=float, default=None, help="Keep only the cuboids whose min corner is at this height."
)
@click.option("--plots/--no-plots", default=True, show_default=True)
def test_indicators(
    stats_paths, metrics_paths, pairs, worlds, occ_metric, empty_metric, output, alpha, z_layer, plots
):
    """Are the viewpoint statistics indicators of map quality? (thesis §5.2.2, Table 5.3)

    Per experiment and statistic, a one-sided Mann–Whitney U test splits the cuboids at the
    median of the statistic: better quality expected above it (n_obs, n_Ω, σ_θ) or below it
    (r_min); U_occ judged by AHD, U_empty by L1.
    """
    from mapqual.formats.files.atomic import check_result_dir

    inputs = [*stats_paths, *metrics_paths, pairs]
    check_result_dir(output, "test-indicators", inputs)  # before any work: never lose a file
    import numpy as np

    from mapqual.core.base.provenance import provenance
    from mapqual.core.stats.indicators import STATISTICS, experiment_tests, ratio_table, ratio_table_markdown
    from mapqual.formats.files.atomic import atomic_dir, write_json
    from mapqual.formats.products.study_table import write_table_csv
    from mapqual_cli import ui

    ratio_table([], alpha)  # validates alpha before any work
    data, info = load_experiments(stats_paths, metrics_paths, pairs, worlds, occ_metric, empty_metric)
    data = _filter_layer(data, z_layer)
    tests = []
    for exp in ui.track(list(dict.fromkeys(data["experiment"].tolist())), "indicator tests"):
        sel = data["experiment"] == exp
        tests += experiment_tests({k: v[sel] for k, v in data.items()}, experiment=exp)
    table = ratio_table(tests, alpha)
    params = {"alpha": alpha, "occ_metric": occ_metric, "empty_metric": empty_metric, "z_layer": z_layer}
    prov = provenance(parameters=params, experiments=info)
    with atomic_dir(output, command="test-indicators", inputs=inputs, parameters=params) as tmp:
        cols = {k: np.array([t.as_dict()[k] for t in tests]) for k in tests[0].as_dict()}
        cols["significant"] = np.array([t.significant(alpha) for t in tests])
        write_table_csv(cols, tmp / "tests.csv", prov)
        flat = {"statistic": [], "set": [], "ratio": [], "significant": [], "defined": [], "experiments": []}
        for stat, row in table.items():
            for set_name, c in row.items():
                for k, v in (("statistic", stat), ("set", set_name), *c.items()):
                    flat[k].append(v)
        write_table_csv(flat, tmp / "ratios.csv", prov)
        import json

        (tmp / "ratios.md").write_text(
            ratio_table_markdown(table, alpha)  # what produced it, invisible when rendered
            + f"\n<!-- mapqual: {json.dumps(prov, default=str)} -->\n"
        )
        write_table_csv(data, tmp / "dataset.csv", prov)
        write_json(
            tmp / "report.json", {"provenance": prov, "ratios": table, "tests": [t.as_dict() for t in tests]}
        )
        if plots:
            from mapqual_cli.plots.stats import plot_quality_by_height, plot_quality_vs_statistic

            plot_quality_vs_statistic(data, tmp / "quality_vs_statistic.png", "mapqual test-indicators")
            plot_quality_by_height(data, tmp / "quality_by_height.png", "mapqual test-indicators")
    rows = [
        (
            s,
            *[
                f"{c['ratio']:.2f} ({c['significant']}/{c['defined']})"
                if np.isfinite(c["ratio"])
                else "undefined"
                for c in table[s].values()
            ],
        )
        for s in STATISTICS
    ]
    ui.summary_table(
        f"ratio of experiments with p < {alpha:g} ({len(info)} experiments) -> {output}",
        rows,
        ("statistic", "U_occ", "U_empty"),
    )


def _filter_layer(data: dict, z_layer: float | None) -> dict:
    import numpy as np

    from mapqual.core.base.errors import StatsError

    if z_layer is None:
        return data
    keep = np.isclose(data["z"], z_layer, atol=1e-6)
    if not keep.any():
        raise StatsError(
            f"--z-layer {z_layer!r}: no cuboid at that height; layers: {sorted(set(np.round(data['z'], 6).tolist()))}"
        )
    return {k: v[keep] for k, v in data.items()}
