"""`mapqual degrade-study`: the thesis' controlled-degradation evaluation of the metrics (§4.2.2).

Thin: parse, call `mapqual.degrade_study` (load the references, run the tasks on the study
runner, analyse), save, plot, print. The science lives in mapqual.core.degradation.
"""

from __future__ import annotations

import time

import click

from mapqual.core.quality.registry import WD_SOLVERS  # light: no numpy
from mapqual.degradation import DEFAULT_ITERATIONS
from mapqual.degradation import degrade_study as study_api  # light: the defaults of every option below
from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.options import api_option, config_file_option, signature_default


def _comma_list(name: str) -> str:
    """The API's default numbers of keyword ``name`` as the flag's comma list ("0.8")."""
    return ",".join(f"{v:g}" for v in signature_default(study_api, name))


@click.command("degrade-study", context_settings=CONTEXT_SETTINGS)
@config_file_option()
@click.argument("more_references", nargs=-1, type=click.Path(dir_okay=False), metavar="[REF]...")
@click.option(
    "-r",
    "--reference",
    "references",
    multiple=True,
    type=click.Path(dir_okay=False),
    help="Reference grid (.npz from build-reference) or cuboids file (.npz from extract-cuboids). "
    "Repeat the option or list more files after it.",
)
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False), help="Study folder (resumable)."
)
@api_option(study_api, "samples", "--samples", help="Cuboids drawn from U_occ, stratified by world type.")
@api_option(
    study_api,
    "iterations",
    "--iterations",
    help=f"Voxel edits per cuboid (states n = 0..ITERATIONS).  [default: {DEFAULT_ITERATIONS}]",
)
@api_option(
    study_api,
    "max_fraction",
    "--max-fraction",
    help="Instead of --iterations: edit this fraction of the N voxels.",
)
@api_option(study_api, "models", "--models", help="Degradation models, comma list.")
@api_option(study_api, "good_fraction", "--good-fraction", help="n̂ as a fraction (see --good-basis).")
@api_option(
    study_api,
    "good_basis",
    "--good-basis",
    type=click.Choice(["iterations", "voxels"]),
    help="n̂ = good-fraction × iterations, or × N voxels (the literal reading of thesis §4.2.2's 20 %).",
)
@api_option(study_api, "thresholds", "--thresholds", help="θ̂ values per metric for precision–recall.")
@api_option(study_api, "seed", "--seed", help="Study seed (sampling, permutations, model draws).")
@api_option(study_api, "cuboid", "--cuboid", help="Cuboid edge RES in metres (grids only).")
@api_option(study_api, "ground_offset", "--ground-offset", help="z where cuboid tiling starts (grids only).")
# the API's tuples of numbers, written as the comma lists the flags take
@api_option(
    study_api,
    "occ_thresholds",
    "--occ-threshold",
    default=_comma_list("occ_thresholds"),
    help="p̂, comma list.",
)
@api_option(
    study_api, "reg_dists", "--reg-dist", default=_comma_list("reg_dists"), help="d_r in metres, comma list."
)
@api_option(study_api, "metrics", "--metrics", "metric_names", help="Metrics, comma list.")
@api_option(
    study_api,
    "wd_solver",
    "--wd-solver",
    type=click.Choice(WD_SOLVERS),
    help="Wasserstein solver, as eval-metrics': 'pot' (POT's capped iteration) or 'converged' (every "
    "state solved to the tolerance, slower). See docs/quality.md.",
)
@api_option(
    study_api,
    "scheduler",
    "--scheduler",
    help="Dask scheduler address tcp://HOST:PORT (default: a local cluster).",
)
@api_option(study_api, "workers", "--workers", help="Worker processes of the local cluster [default: cores].")
@api_option(
    study_api, "serial", "--serial", is_flag=True, help="Run in this process without Dask (same results)."
)
@click.option(
    "--dashboard",
    is_flag=True,
    help="Run the local cluster's Dask dashboard (on 127.0.0.1 only) and print its address.",
)
@click.option("--csv", "write_csv", is_flag=True, help="Also write the per-state table as CSV (large).")
@click.option(
    "--plots/--no-plots", default=True, show_default=True, help="Draw the curve and precision–recall figures."
)
def degrade_study(
    more_references,
    references,
    output,
    samples,
    iterations,
    max_fraction,
    models,
    good_fraction,
    good_basis,
    thresholds,
    seed,
    cuboid,
    ground_offset,
    occ_threshold,
    reg_dist,
    metric_names,
    wd_solver,
    scheduler,
    workers,
    serial,
    dashboard,
    write_csv,
    plots,
):
    """Degrade reference cuboids voxel by voxel and evaluate how the metrics follow (thesis §4.2.2).

    Outputs in OUTPUT: metrics.parquet (one row per cuboid, model and state n), curves_*.png,
    pr_*.png, sensitivity.csv/.md, curves.csv, precision_recall.csv, summary.json; tasks/
    holds one file per finished (cuboid, model): a rerun resumes where it stopped.
    """
    from pathlib import Path

    import mapqual
    from mapqual.core.degradation.degrade import MODEL_LABELS
    from mapqual_cli import ui

    t0 = time.perf_counter()
    with ui.api_progress() as progress:
        study = mapqual.degrade_study(
            (*references, *more_references),
            output,
            samples=samples,
            iterations=iterations,
            max_fraction=max_fraction,
            models=models,
            good_fraction=good_fraction,
            good_basis=good_basis,
            thresholds=thresholds,
            seed=seed,
            cuboid=cuboid,
            ground_offset=ground_offset,
            occ_thresholds=occ_threshold,
            reg_dists=reg_dist,
            metrics=metric_names,
            wd_solver=wd_solver,
            scheduler=scheduler,
            workers=workers,
            serial=serial,
            progress=progress,
            on_warning=ui.warn,
            dashboard=ui.note if dashboard else None,
        )
    picked, results, analysis = study.picked, study.results, study.analysis
    n_iter, n_hat = study.n_iterations, study.n_hat
    summary = write_degrade_outputs(
        Path(output),
        study,
        write_csv=write_csv,
        plots=plots,
        timing={
            "tasks_s": study.tasks_seconds,
            "computed": len(results.computed),
            "reused": len(results.reused),
            "replaced": len(results.replaced),
        },
    )
    labels = [MODEL_LABELS.get(m, m) for m in analysis.models]
    from mapqual_cli.plots.degradation import metric_label

    ui.summary_table(
        "Metric sensitivity (X sensitive, - not sensitive, ? inconclusive) — all world types",
        [[ui.Value(r[0], metric_label(r[0]))] + r[1:] for r in analysis.sensitivity_rows("all")],
        headers=("metric", *labels),
        key="sensitivity",
    )
    per_world = ", ".join(
        f"{w}: {int((picked.world == w).sum())}" for w in sorted(set(picked.world.tolist()))
    )
    worlds = sorted(set(picked.world.tolist()))
    ui.result(n_hat=n_hat, cuboids_per_world={w: int((picked.world == w).sum()) for w in worlds})
    ui.summary_table(
        f"degrade-study → {output}",
        [
            ("cuboids", ui.Value(len(picked), f"{len(picked)} ({per_world})")),
            ("states per cuboid", ui.Value(n_iter + 1, f"{n_iter + 1} (n̂ = {n_hat})")),
            ("tasks", ui.Value(study.tasks, _tasks_row(study.tasks, results))),
            (
                "same as thesis Table 4.5",
                ui.Value(
                    summary["thesis_table_4_5_agreement"],
                    "{equal}/{cells} cells".format(**summary["thesis_table_4_5_agreement"]),
                    key="thesis_table_4_5_agreement",
                ),
            ),
            ("time", ui.num(time.perf_counter() - t0, ".1f", "s")),
        ],
    )


def _tasks_row(n: int, results) -> str:
    text = f"{n} ({len(results.computed)} computed, {len(results.reused)} resumed"
    if results.replaced:
        text += f"; {len(results.replaced)} task files belonged to another study and were recomputed"
    return text + ")"


def _safe(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "world"


def write_degrade_outputs(out, study, write_csv=False, plots=True, timing=None) -> dict:
    """Table, analysis CSV/Markdown, figures and summary.json of a finished study
    (a `mapqual.degrade_study` result)."""
    from mapqual.core.base.provenance import provenance
    from mapqual.core.degradation.analysis import metric_kind, sensitivity_markdown, thesis_agreement
    from mapqual.core.degradation.degrade import MODEL_LABELS
    from mapqual.formats.files.atomic import atomic_path, write_json
    from mapqual.formats.products.study_table import parquet_available, write_table_csv, write_table_parquet
    from mapqual_cli.plots.degradation import metric_label, plot_curves, plot_precision_recall

    study_params, analysis_params, picked = study.parameters, study.analysis_parameters, study.picked
    prov = provenance(study_params, analysis=analysis_params)
    table, analysis = study.table, study.analysis
    files = []
    if parquet_available():
        files.append(
            write_table_parquet(
                table, out / "metrics.parquet", prov, categorical=("world", "source", "model")
            )
        )
    if write_csv or not parquet_available():
        files.append(write_table_csv(table, out / "metrics.csv", prov))

    files.append(write_table_csv(analysis.curve_records(), out / "curves.csv", prov))
    files.append(write_table_csv(analysis.pr_records(), out / "precision_recall.csv", prov))
    files.append(write_table_csv(analysis.sensitivity_records(), out / "sensitivity_rule.csv", prov))
    wide: dict[str, list] = {"world": [], "metric": [], **{m: [] for m in analysis.models}}
    for w in analysis.worlds:
        for row in analysis.sensitivity_rows(w):
            wide["world"].append(w)
            wide["metric"].append(row[0])
            for m, sym in zip(analysis.models, row[1:]):
                wide[m].append(sym)
    files.append(write_table_csv(wide, out / "sensitivity.csv", prov))
    md = sensitivity_markdown(analysis, MODEL_LABELS, metric_label)
    md += f"\n<!-- produced by mapqual: {prov['command']} ({prov['created']}) -->\n"
    with atomic_path(out / "sensitivity.md") as tmp:
        tmp.write_text(md)
    files.append(out / "sensitivity.md")

    footer = f"mapqual {prov['versions'].get('mapqual', '')}: {prov['command']}"[:180]
    worlds = [w for w in analysis.worlds if w != "all"]
    for w in worlds if plots else []:
        k = int((picked.world == w).sum())
        files.append(
            plot_curves(
                analysis,
                out / f"curves_{_safe(w)}.png",
                [w],
                f"{w}: metric vs degradation ({k} cuboids; median, 10–90 %)",
                footer,
            )
        )
        files.append(
            plot_precision_recall(analysis, out / f"pr_{_safe(w)}.png", [w], f"{w}: precision–recall", footer)
        )
    if plots:
        files.append(
            plot_curves(
                analysis,
                out / "curves_all_worlds.png",
                worlds,
                "all world types: metric vs degradation (median, 10–90 %)",
                footer,
            )
        )
        files.append(
            plot_precision_recall(
                analysis, out / "pr_all_worlds.png", worlds, "all world types: precision–recall", footer
            )
        )

    summary = {
        "producer": "mapqual degrade-study",
        "provenance": prov,
        "parameters": study_params,
        "analysis": {
            **analysis_params,
            "rule": analysis.rule,
            "thresholds_theta": {m: v.tolist() for m, v in analysis.thresholds.items()},
            "metric_kinds": {m: metric_kind(m) for m in analysis.metrics},
        },
        "cuboids": {
            "sampled": {w: int((picked.world == w).sum()) for w in worlds},
            "available_u_occ": picked.available,
            "n": int(picked.cuboids.shape[1]),
        },
        "sensitivity": {
            w: {metric_label(r[0]): dict(zip(analysis.models, r[1:])) for r in analysis.sensitivity_rows(w)}
            for w in analysis.worlds
        },
        "thesis_table_4_5_agreement": thesis_agreement(analysis),
        "rows": int(len(table["n"])),
        "timing": timing or {},
        "files": [p.name for p in files] + ["tasks/", "study.json"],
    }
    write_json(out / "summary.json", summary)
    return summary
