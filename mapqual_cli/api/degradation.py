"""``mapqual.degrade_study``: the controlled-degradation evaluation of the metrics (thesis §4.2.2).

What ``mapqual degrade-study`` computes before it writes its tables and figures: reference
cuboids sampled from U_occ (stratified by world type), degraded voxel by voxel by each
model, every state evaluated (on Dask, or in this process with ``serial``), then analysed
(curves, precision-recall, the sensitivity table). ``study_dir`` holds one file per
finished (cuboid, model) task, so a rerun resumes where it stopped.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mapqual.progress import ProgressFn, Reporter, WarnFn

DEFAULT_MODELS = "occ,free,unknown,random,shift,flip"
DEFAULT_METRICS = "dkl,wd_occ,cov,acc,ahd,kap"
DEFAULT_ITERATIONS = 200  # voxel edits per cuboid when neither iterations nor max_fraction is given


@dataclass
class DegradeStudy:
    """A finished study: ``table`` (one row per cuboid, model and state n; 1-D arrays),
    ``analysis`` (`DegradationAnalysis`: curves, precision-recall, sensitivity per world
    type), the sampled cuboids ``picked``, and the parameters the files record."""

    table: dict
    analysis: object
    picked: object
    results: object
    parameters: dict
    analysis_parameters: dict
    n_iterations: int
    n_hat: int
    tasks: int
    tasks_seconds: float  # from the call to the last task (the analysis after it not included)
    seconds: float
    warnings: list[str] = field(default_factory=list)


def _floats(values: str | Sequence[float], what: str) -> tuple[float, ...]:
    """A comma list (as the CLI's flags take it) or a sequence of numbers, as floats."""
    from mapqual.core.base.errors import ConfigError

    if not isinstance(values, str):
        return tuple(float(v) for v in values)
    try:
        vals = tuple(float(t) for t in str(values).split(",") if t.strip())
    except ValueError:
        raise ConfigError(f"{what} {values!r}: expected a comma list of numbers") from None
    if not vals:
        raise ConfigError(f"{what} {values!r}: expected at least one number")
    return vals


def _metric_order(requested: Sequence[str], present: Sequence[str]) -> list[str]:
    """The table's metric columns in the order they were asked for (``wd`` = every ``wd_*``;
    the metric of a column from the metric registry)."""
    from mapqual.core.degradation.analysis import metric_order

    return metric_order(requested, present)


def degrade_study(
    references: Sequence,
    study_dir,
    *,
    samples: int = 1500,
    iterations: int | None = None,
    max_fraction: float | None = None,
    models: str = DEFAULT_MODELS,
    good_fraction: float = 0.2,
    good_basis: str = "iterations",
    thresholds: int = 10,
    seed: int = 0,
    cuboid: float = 1.0,
    ground_offset: float = 0.0,
    occ_thresholds: str | Sequence[float] = (0.8,),
    reg_dists: str | Sequence[float] = (0.05,),
    metrics: str = DEFAULT_METRICS,
    wd_solver: str = "pot",
    scheduler=None,
    workers: int | None = None,
    serial: bool = False,
    progress: ProgressFn | None = None,
    on_warning: WarnFn | None = None,
    dashboard: Callable[[str], None] | None = None,
) -> DegradeStudy:
    """Run (or resume) the degradation study of ``references`` in ``study_dir``; analyse it.

    ``references``: reference grids or cuboids files (``.npz``); each file counts once.
    ``occ_thresholds``/``reg_dists``: numbers, or comma lists as the CLI's flags.
    ``wd_solver``: ``"pot"`` (POT's capped iteration, warm-started chains) or ``"converged"``
    (every state solved to the tolerance; docs/quality.md), as `mapqual.evaluate`.
    Every parameter is checked before ``study_dir`` is written. Only the task files and
    ``study.json`` are written here; the tables and figures are the CLI's.
    ``progress`` follows "reading references" and the degradation tasks. ``dashboard``:
    None (the local Dask cluster runs no dashboard) or a function told where it is
    (127.0.0.1 only; `mapqual.core.runner.run_tasks`).
    """
    from pathlib import Path

    from mapqual.core.base.errors import ConfigError, StudyError
    from mapqual.core.degradation.analysis import analyse_degradation, metric_columns
    from mapqual.core.degradation.degrade import (
        degradation_task,
        iterations_for,
        make_degradation_tasks,
        parse_models,
    )
    from mapqual.core.degradation.study import (
        check_degradation_tasks,
        check_metric_options,
        sample_cuboids,
        study_table,
    )
    from mapqual.core.runner import run_tasks
    from mapqual.formats.products.study_folder import StudyFolder
    from mapqual.formats.products.study_inputs import load_reference_cuboids

    t0 = time.perf_counter()
    rep = Reporter(progress, on_warning)
    refs_in = list(dict.fromkeys(str(Path(p).resolve()) for p in references))  # each file once
    if not refs_in:
        raise ConfigError("degrade-study needs at least one --reference REF")
    if serial and scheduler:
        raise ConfigError("--serial and --scheduler exclude each other")
    if serial and dashboard is not None:
        raise ConfigError("--serial runs without Dask, so it has no dashboard: drop --dashboard or --serial")
    if not (0.0 < good_fraction < 1.0):
        raise ConfigError(f"--good-fraction must be in (0, 1); got {good_fraction!r}")
    if thresholds < 2:
        raise ConfigError(f"--thresholds must be >= 2; got {thresholds!r}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0; got {seed!r}")
    model_list = parse_models(models)
    occ_t = _floats(occ_thresholds, "--occ-threshold")
    reg_d = _floats(reg_dists, "--reg-dist")
    metric_list = tuple(m.strip() for m in metrics.split(",") if m.strip())
    # every parameter is checked before the study folder is written (run_tasks creates it):
    # a bad one is one error line and a corrected rerun into the same folder just works
    check_metric_options({"occ_thresholds": occ_t, "reg_dists": reg_d, "metrics": metrics})
    if iterations is None and max_fraction is None:
        iterations = DEFAULT_ITERATIONS
    from mapqual.core.quality.registry import WD_SOLVERS

    if wd_solver not in WD_SOLVERS:
        raise ConfigError(
            f"{{parameter}} must be one of {', '.join(WD_SOLVERS)}; got {wd_solver!r}", parameter="wd_solver"
        )

    refs = [
        load_reference_cuboids(p, cuboid, ground_offset) for p in rep.track(refs_in, "reading references")
    ]
    picked = sample_cuboids(refs, samples, seed)
    n = picked.cuboids.shape[1]
    n_iter = iterations_for(n**3, iterations, max_fraction)
    basis = n_iter if good_basis == "iterations" else n**3
    n_hat = int(good_fraction * basis + 1e-9)
    if n_hat >= n_iter:
        raise StudyError(
            f"n̂ = {n_hat} (= {good_fraction} × {basis}) is not below the last state n = {n_iter}: every "
            "state would be 'good'; use --good-basis iterations, a smaller --good-fraction or more "
            "--iterations"
        )
    metric_options = {"res": picked.res, "occ_thresholds": occ_t, "reg_dists": reg_d, "metrics": metric_list}
    solver = {} if wd_solver == "pot" else {"wd_solver": wd_solver}  # pot: the task files of earlier versions
    metric_options.update(solver)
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
        **solver,
    }
    stage = f"degradation tasks ({len(picked)} cuboids × {len(model_list)} models)"
    advance = rep.stage(stage, len(tasks))
    last = [0]

    def task_progress(done, total):
        advance(done - last[0])
        last[0] = done

    results = run_tasks(
        tasks,
        degradation_task,
        StudyFolder(study_dir),
        parameters=study_params,
        scheduler=scheduler,
        workers=workers,
        serial=serial,
        progress=task_progress,
        dashboard=dashboard,
        on_warning=rep.warn,  # a lost worker, other library versions on the workers
    )
    rep.end(stage, advance, len(tasks))
    if results.replaced:
        rep.warn(
            f"{len(results.replaced)} task files in {study_dir} belonged to another study and were recomputed"
        )
    t_tasks = time.perf_counter() - t0
    analysis_params = {
        "good_fraction": good_fraction,
        "good_basis": good_basis,
        "n_hat": n_hat,
        "thresholds": thresholds,
    }
    table = study_table(results.concat(), picked)
    analysis = analyse_degradation(
        table,
        n_hat,
        metrics=_metric_order(metric_list, metric_columns(table)) or None,
        models=list(model_list),
        thresholds=thresholds,
    )
    return DegradeStudy(
        table=table,
        analysis=analysis,
        picked=picked,
        results=results,
        parameters=study_params,
        analysis_parameters=analysis_params,
        n_iterations=n_iter,
        n_hat=n_hat,
        tasks=len(tasks),
        tasks_seconds=t_tasks,
        seconds=time.perf_counter() - t0,
        warnings=rep.warnings,
    )
