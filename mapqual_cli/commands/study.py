"""`mapqual degrade-study`: the thesis' controlled-degradation evaluation of the metrics (§4.2.2).

Thin: parse, load the references, hand the tasks to the study runner, analyse, save, plot,
print. The science lives in mapqual.core.degradation.degrade / degrade_study / degrade_analysis.
"""

from __future__ import annotations

import time

import click

from mapqual_cli import CONTEXT_SETTINGS

DEFAULT_MODELS = "occ,free,unknown,random,shift,flip"
DEFAULT_METRICS = "dkl,wd_occ,cov,acc,ahd,kap"


def _floats(text: str, what: str) -> tuple[float, ...]:
    from mapqual.core.base.errors import ConfigError

    try:
        vals = tuple(float(t) for t in str(text).split(",") if t.strip())
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected a comma list of numbers") from None
    if not vals:
        raise ConfigError(f"{what} {text!r}: expected at least one number")
    return vals


@click.command("degrade-study", context_settings=CONTEXT_SETTINGS)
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
@click.option(
    "--samples",
    default=1500,
    show_default=True,
    type=int,
    help="Cuboids drawn from U_occ, stratified by world type.",
)
@click.option(
    "--iterations",
    type=int,
    default=None,
    help="Voxel edits per cuboid (states n = 0..ITERATIONS).  [default: 200]",
)
@click.option(
    "--max-fraction",
    type=float,
    default=None,
    help="Instead of --iterations: edit this fraction of the N voxels.",
)
@click.option("--models", default=DEFAULT_MODELS, show_default=True, help="Degradation models, comma list.")
@click.option(
    "--good-fraction", default=0.2, show_default=True, type=float, help="n̂ as a fraction (see --good-basis)."
)
@click.option(
    "--good-basis",
    type=click.Choice(["iterations", "voxels"]),
    default="iterations",
    show_default=True,
    help="n̂ = good-fraction × iterations, or × N voxels (SPEC's literal reading).",
)
@click.option(
    "--thresholds", default=10, show_default=True, type=int, help="θ̂ values per metric for precision–recall."
)
@click.option(
    "--seed", default=0, show_default=True, type=int, help="Study seed (sampling, permutations, model draws)."
)
@click.option(
    "--cuboid", default=1.0, show_default=True, type=float, help="Cuboid edge RES in metres (grids only)."
)
@click.option(
    "--ground-offset",
    default=0.0,
    show_default=True,
    type=float,
    help="z where cuboid tiling starts (grids only).",
)
@click.option("--occ-threshold", default="0.8", show_default=True, help="p̂, comma list.")
@click.option("--reg-dist", default="0.05", show_default=True, help="d_r in metres, comma list.")
@click.option(
    "--metrics", "metric_names", default=DEFAULT_METRICS, show_default=True, help="Metrics, comma list."
)
@click.option(
    "--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT (default: a local cluster)."
)
@click.option(
    "--workers", type=int, default=None, help="Worker processes of the local cluster [default: cores]."
)
@click.option("--serial", is_flag=True, help="Run in this process without Dask (same results).")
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
    scheduler,
    workers,
    serial,
    write_csv,
    plots,
):
    """Degrade reference cuboids voxel by voxel and evaluate how the metrics follow (thesis §4.2.2).

    Outputs in OUTPUT: metrics.parquet (one row per cuboid, model and state n), curves_*.png,
    pr_*.png, sensitivity.csv/.md, curves.csv, precision_recall.csv, summary.json; tasks/
    holds one file per finished (cuboid, model): a rerun resumes where it stopped.
    """
    from pathlib import Path

    from mapqual.core.base.errors import ConfigError, StudyError
    from mapqual.core.degradation.degrade import (
        MODEL_LABELS,
        iterations_for,
        make_degradation_tasks,
        parse_models,
    )
    from mapqual.core.degradation.study import (
        check_degradation_tasks,
        check_metric_options,
        load_reference_cuboids,
        sample_cuboids,
    )
    from mapqual.core.runner import run_tasks
    from mapqual_cli import ui

    t0 = time.perf_counter()
    refs_in = list(
        dict.fromkeys(str(Path(p).resolve()) for p in (*references, *more_references))
    )  # each file once
    if not refs_in:
        raise ConfigError("degrade-study needs at least one --reference REF")
    if serial and scheduler:
        raise ConfigError("--serial and --scheduler exclude each other")
    if not (0.0 < good_fraction < 1.0):
        raise ConfigError(f"--good-fraction must be in (0, 1); got {good_fraction!r}")
    if thresholds < 2:
        raise ConfigError(f"--thresholds must be >= 2; got {thresholds!r}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0; got {seed!r}")
    model_list = parse_models(models)
    occ_t = _floats(occ_threshold, "--occ-threshold")
    reg_d = _floats(reg_dist, "--reg-dist")
    metric_list = tuple(m.strip() for m in metric_names.split(",") if m.strip())
    # every parameter is checked before the study folder is written (run_tasks creates it):
    # a bad one is one error line and a corrected rerun into the same folder just works
    check_metric_options({"occ_thresholds": occ_t, "reg_dists": reg_d, "metrics": metric_names})
    if iterations is None and max_fraction is None:
        iterations = 200

    refs = [load_reference_cuboids(p, cuboid, ground_offset) for p in ui.track(refs_in, "reading references")]
    picked = sample_cuboids(refs, samples, seed)
    n = picked.cuboids.shape[1]
    n_iter = iterations_for(n**3, iterations, max_fraction)
    basis = n_iter if good_basis == "iterations" else n**3
    n_hat = int(good_fraction * basis + 1e-9)
    if n_hat >= n_iter:
        raise StudyError(
            f"n̂ = {n_hat} (= {good_fraction} × {basis}) is not below the last state n = {n_iter}: every state would be "
            "'good'; use --good-basis iterations, a smaller --good-fraction or more --iterations"
        )
    metric_options = {"res": picked.res, "occ_thresholds": occ_t, "reg_dists": reg_d, "metrics": metric_list}
    tasks = make_degradation_tasks(
        picked.cuboids, model_list, iterations=n_iter, seed=seed, metric_options=metric_options
    )
    check_degradation_tasks(tasks)
    study_params = {
        "study": "degrade-study",
        "references": sorted(refs_in),  # order does not matter
        "samples": samples,
        "iterations": n_iter,
        "models": list(model_list),
        "seed": seed,
        "cuboid": cuboid,
        "ground_offset": ground_offset,
        "res": picked.res,
        "occ_thresholds": list(occ_t),
        "reg_dists": list(reg_d),
        "metrics": list(metric_list),
    }
    from mapqual.core.degradation.degrade import degradation_task

    with ui.progress_bar(
        f"degradation tasks ({len(picked)} cuboids × {len(model_list)} models)", len(tasks)
    ) as advance:
        last = [0]

        def progress(done, total):
            advance(done - last[0])
            last[0] = done

        results = run_tasks(
            tasks,
            degradation_task,
            output,
            parameters=study_params,
            scheduler=scheduler,
            workers=workers,
            serial=serial,
            progress=progress,
        )
    t_tasks = time.perf_counter() - t0

    summary = write_degrade_outputs(
        Path(output),
        results,
        picked,
        study_params,
        analysis_params={
            "good_fraction": good_fraction,
            "good_basis": good_basis,
            "n_hat": n_hat,
            "thresholds": thresholds,
        },
        write_csv=write_csv,
        plots=plots,
        timing={"tasks_s": t_tasks, "computed": len(results.computed), "reused": len(results.reused)},
    )
    analysis = summary.pop("_analysis")
    labels = [MODEL_LABELS.get(m, m) for m in analysis.models]
    from mapqual_cli.plots.degradation import metric_label

    ui.summary_table(
        "Metric sensitivity (X sensitive, - not sensitive, ? inconclusive) — all world types",
        [[metric_label(r[0])] + r[1:] for r in analysis.sensitivity_rows("all")],
        headers=("metric", *labels),
    )
    ui.summary_table(
        f"degrade-study → {output}",
        [
            (
                "cuboids",
                f"{len(picked)} ({', '.join(f'{w}: {int((picked.world == w).sum())}' for w in sorted(set(picked.world.tolist())))})",
            ),
            ("states per cuboid", f"{n_iter + 1} (n̂ = {n_hat})"),
            ("tasks", f"{len(tasks)} ({len(results.computed)} computed, {len(results.reused)} resumed)"),
            (
                "same as thesis Table 4.5",
                "{equal}/{cells} cells".format(**summary["thesis_table_4_5_agreement"]),
            ),
            ("time", f"{time.perf_counter() - t0:.1f} s"),
        ],
    )


def _safe(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "world"


def write_degrade_outputs(
    out, results, picked, study_params, analysis_params, write_csv=False, plots=True, timing=None
) -> dict:
    """Table, analysis CSV/Markdown, figures and summary.json of a finished study."""
    from mapqual.core.base.provenance import provenance
    from mapqual.core.degradation.analysis import (
        analyse_degradation,
        metric_kind,
        sensitivity_markdown,
        thesis_agreement,
    )
    from mapqual.core.degradation.degrade import MODEL_LABELS
    from mapqual.core.degradation.study import study_table
    from mapqual.formats.files.atomic import atomic_path, write_json
    from mapqual.formats.products.study_table import parquet_available, write_table_csv, write_table_parquet
    from mapqual_cli.plots.degradation import metric_label, plot_curves, plot_precision_recall

    prov = provenance(study_params, analysis=analysis_params)
    table = study_table(results.concat(), picked)
    files = []
    if parquet_available():
        files.append(
            write_table_parquet(
                table, out / "metrics.parquet", prov, categorical=("world", "source", "model")
            )
        )
    if write_csv or not parquet_available():
        files.append(write_table_csv(table, out / "metrics.csv", prov))

    from mapqual.core.degradation.analysis import metric_columns

    present = metric_columns(table)
    order = []
    for req in study_params["metrics"]:
        order += [
            c
            for c in present
            if c not in order
            and (c == req or c.split("@")[0] == req or (req == "wd" and c.startswith("wd_")))
        ]
    analysis = analyse_degradation(
        table,
        analysis_params["n_hat"],
        metrics=order or None,
        models=study_params["models"],
        thresholds=analysis_params["thresholds"],
    )
    files.append(write_table_csv(analysis.curve_records(), out / "curves.csv", prov))
    files.append(write_table_csv(analysis.pr_records(), out / "precision_recall.csv", prov))
    files.append(write_table_csv(analysis.sensitivity_records(), out / "sensitivity_rule.csv", prov))
    wide = {"world": [], "metric": [], **{m: [] for m in analysis.models}}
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
    summary["_analysis"] = analysis
    return summary
