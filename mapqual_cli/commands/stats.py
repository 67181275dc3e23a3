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

from functools import partial
from pathlib import Path

import click

import mapqual.stats as api
from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.commands.ingest import ingest_options, options_from_kwargs, summary_rows
from mapqual_cli.options import api_option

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
@api_option(
    api.viewpoint_stats, "cuboid", "--cuboid", help="Cell edge RES of G (m), as eval-metrics' --cuboid."
)
@api_option(api.viewpoint_stats, "sectors", "--sectors", help="Azimuth sectors m of n_Ω (at most 64).")
@api_option(
    api.viewpoint_stats, "max_range", "--max-range", help="Rays are cut at this range, as the map's (m)."
)
@api_option(
    api.viewpoint_stats,
    "z_offset",
    "--z-offset",
    help="Height where the z tiling starts (eval-metrics' --z-offset).",
)
@api_option(
    api.viewpoint_stats,
    "z_range",
    "--z-range",
    nargs=2,
    type=float,
    metavar="ZMIN ZMAX",
    help="Drop points (with their rays) outside this height band, as build-map's --z-range.",
)
@api_option(
    api.viewpoint_stats,
    "extent",
    "--extent",
    nargs=6,
    type=float,
    metavar="XMIN YMIN ZMIN XMAX YMAX ZMAX",
    help="Record statistics only inside this box (default: wherever rays go).",
)
@click.option(
    "--tile",
    type=float,
    default=None,
    help="Compute the grid in square tiles of this edge (m, a whole multiple of --cuboid), one Dask task "
    "each; the same grid, bit for bit (docs/statistics.md, \"Tiled statistics\").",
)
@click.option("--workers", type=int, default=None, help="With --tile: local Dask workers of one thread.")
@click.option(
    "--scheduler", default=None, help="With --tile: Dask scheduler address tcp://HOST:PORT (default: local)."
)
@click.option("--plots/--no-plots", default=True, show_default=True, help="Write the top-down maps.")
@ingest_options
def stats(
    source,
    output,
    cuboid,
    sectors,
    max_range,
    z_offset,
    z_range,
    extent,
    tile,
    workers,
    scheduler,
    plots,
    **kwargs,
):
    """Viewpoint statistics (n_obs, r_min, n_Ω, σ_θ, n_hits, r_mean, r_max) of every scan of SOURCE.

    Every ray, cut at --max-range, is walked through a grid of --cuboid cells aligned with
    the cuboids of eval-metrics; each cell crossed is updated once per scan. SOURCE is any
    scan source build-map reads, point-cloud files and folders of them included.
    """
    import mapqual
    from mapqual.core.base.errors import ConfigError
    from mapqual.formats.files.atomic import atomic_set
    from mapqual.formats.products.stats_file import save_stats_npz, write_stats_table
    from mapqual_cli import ui

    if output.suffix.lower() != ".npz":
        raise ConfigError(f"-o {output}: the stats grid is an .npz file; name it *.npz")
    ui.check_output_place(output, "-o", inputs=[source])
    for side in (
        output.with_suffix(".csv"),
        output.with_suffix(".csv.json"),  # the table's provenance sidecar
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
    if tile is None and (workers is not None or scheduler is not None):
        raise ConfigError("--workers and --scheduler apply to tiled statistics: add --tile M")
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers and --scheduler exclude each other (a scheduler has its own workers)")
    compute = mapqual.viewpoint_stats
    if tile is not None:  # per tile on Dask: the same grid
        import mapqual.tiled_maps as tiled_api

        compute = partial(tiled_api.viewpoint_stats_tiled, tile=tile, workers=workers, scheduler=scheduler)
    with ui.api_progress() as progress:
        res = compute(
            source,
            cuboid=cuboid,
            sectors=sectors,
            max_range=max_range,
            z_offset=z_offset,
            z_range=z_range,
            extent=extent,
            ingest=options,
            progress=progress,
            on_warning=ui.warn,
        )
    grid, src, prov, elapsed = res.grid, res.source, res.provenance, res.seconds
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
    if res.loss_note:  # shown with --quiet too: the output misses these scans
        ui.warn(f"{source}: {res.loss_note}")
    written = [str(p) for p in [output, *tables]]
    rows = summary_rows(src.summary, recentring=getattr(src, "recentring", None)) + [
        ("rays walked", res.rays),
        ("cells observed", d["observed_cells"]),
        ("max n_obs", d["max_n_obs"]),
        ("grid (cells)", ui.Value(list(d["shape"]), " × ".join(map(str, d["shape"])))),
        ("time", ui.num(elapsed, ".1f", "s")),
        ("rays/s (with reading)", ui.num(res.rays / max(elapsed, 1e-9), ",.0f", key="rays_per_s")),
        *_tiled_rows(res.parameters.get("tiled")),
        ("written", ui.Value(written, ", ".join(written))),
        ("plots", ui.Value(figures, f"{len(figures)} PNG beside the grid" if figures else "none")),
    ]
    ui.summary_table(f"stats {source} -> {output}", rows, ("", ""), outputs=[*tables, *figures])


def _tiled_rows(tiled: dict | None) -> list:
    """The summary rows of a tiled run (``--tile``): tiles, workers, the busiest worker's peak RSS."""
    from mapqual_cli import ui

    if not tiled:
        return []
    return [
        ("tile", ui.num(tiled["tile_m"], "g", "m", key="tile_m")),
        ("tiles computed", tiled["tiles"]),
        ("workers", tiled["workers"]),
        (
            "peak RSS per worker (max)",
            ui.num(tiled["peak_rss_per_worker_bytes"] / 2**20, ".0f", "MiB", key="peak_rss_per_worker_mib"),
        ),
    ]


# --------------------------------------------------------------------------- experiments
def experiment_options(fn):
    """Click decorator: the experiments (``--stats``/``--metrics``/``--pairs``/``--world``) and
    the quality columns, shared by test-indicators, train-predictor and predict-quality."""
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
            help="eval-metrics result folder (or its cuboids.csv) of the same experiment; "
            "repeat, same order.",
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


# --------------------------------------------------------------------------- test-indicators
@click.command("test-indicators", context_settings=CONTEXT_SETTINGS)
@experiment_options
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
    from mapqual.formats.products.experiments import filter_layer, load_experiments
    from mapqual.formats.products.study_table import write_table_csv
    from mapqual_cli import ui

    ratio_table([], alpha)  # validates alpha before any work
    data, info = load_experiments(stats_paths, metrics_paths, pairs, worlds, occ_metric, empty_metric)
    data = filter_layer(data, z_layer)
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
        flat: dict[str, list] = {
            "statistic": [],
            "set": [],
            "ratio": [],
            "significant": [],
            "defined": [],
            "experiments": [],
        }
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

            names = {"occ": occ_metric, "empty": empty_metric}  # the axes name the metrics and units
            plot_quality_vs_statistic(
                data, tmp / "quality_vs_statistic.png", "mapqual test-indicators", metric_names=names
            )
            plot_quality_by_height(
                data, tmp / "quality_by_height.png", "mapqual test-indicators", metric_names=names
            )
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
    ui.result(alpha=alpha, experiments=len(info), ratios=table)
    ui.summary_table(
        f"ratio of experiments with p < {alpha:g} ({len(info)} experiments) -> {output}",
        rows,
        ("statistic", "U_occ", "U_empty"),
        key="ratio_table",  # --json: the numbers are in "ratios"
    )
