"""``mapqual train-predictor`` and ``mapqual predict-quality`` (thesis §5.3.4).

``train-predictor`` writes into MODEL_DIR: ``model.skops`` (the forests, feature names,
normalisation bounds, provenance, library versions), ``report.json`` (everything below
plus the dataset counts), ``r2.csv``, ``importance.csv``, ``spearman.csv``,
``confusion.csv`` and the figures ``r2.png``, ``importance.png``, ``spearman.png``,
``confusion.png`` (thesis Figs. 5.4–5.7).

``predict-quality`` writes into OUT: ``predicted.csv`` (+ ``.parquet``) with, per observed
cell, the statistics and the predicted AHD (as if the cell were in U_occ) and L1 (as if
in U_empty); with ``--map`` also the set the map suggests (a cell holding an occupied voxel
is taken as U_occ) and the matching ``predicted_quality``; heat maps per z layer.
"""

from __future__ import annotations

from pathlib import Path

import click

from mapqual_cli import CONTEXT_SETTINGS
from mapqual_cli.commands.stats import experiment_options

_PREDICTED = {"occ": "predicted_ahd", "empty": "predicted_l1"}  # models whose target is not a metric column


def _predicted_column(predictor, set_name: str) -> str:
    """``predicted_<metric>`` of the model's target (``ahd@0.8`` → ``predicted_ahd``)."""
    base = str(getattr(predictor, "target", "")).split("@")[0].lower()
    return f"predicted_{base}" if base and base != "quality" else _PREDICTED[set_name]


@click.command("train-predictor", context_settings=CONTEXT_SETTINGS)
@experiment_options
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Model folder to write.",
)
@click.option(
    "--with-z/--without-z", default=False, show_default=True, help="Add the cuboid height z to the features."
)
@click.option(
    "--z-layer", type=float, default=None, help="Keep one cuboid layer (the thesis kept the lidar's height)."
)
@click.option(
    "--group-by",
    type=click.Choice(["none", "world", "experiment"]),
    default="none",
    show_default=True,
    help="Train one model per world type (--world) or per experiment.",
)
@click.option(
    "--grid-search/--no-grid-search",
    default=False,
    show_default=True,
    help="Choose the hyper-parameters by 5-fold cross-validated grid search on the training set "
    "(folds grouped like --split experiment/block; contiguous chunks with --split random).",
)
@click.option(
    "--test-size",
    type=float,
    default=0.1,
    show_default=True,
    help="Share of each dataset held out for testing (with a grouped --split: share of the groups).",
)
@click.option(
    "--split",
    "split",
    type=click.Choice(["random", "experiment", "block"]),
    default="random",
    show_default=True,
    help="Hold out random cuboids (thesis), whole experiments, or whole --block-size squares of the "
    "x/y plane in every experiment (neighbouring cuboids and runs of one world are alike: block "
    "tests on unseen places).",
)
@click.option(
    "--block-size",
    type=float,
    default=5.0,
    show_default=True,
    help="Edge of the --split block squares (m, in x/y).",
)
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of the split, the forests and the permutations.",
)
@click.option("--n-estimators", type=click.IntRange(min=1), default=200, show_default=True)
@click.option(
    "--max-depth", type=click.IntRange(min=1), default=None, help="Tree depth limit (default: none)."
)
@click.option("--max-features", type=click.IntRange(min=1), default=3, show_default=True)
@click.option("--min-samples-leaf", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--min-samples-split", type=click.IntRange(min=2), default=2, show_default=True)
@click.option(
    "--repeats",
    type=click.IntRange(min=1),
    default=10,
    show_default=True,
    help="Permutations per feature (importance).",
)
@click.option(
    "--jobs", type=int, default=1, show_default=True, help="Parallel jobs of the forests (-1: all cores)."
)
@click.option("--plots/--no-plots", default=True, show_default=True)
def train_predictor(
    stats_paths,
    metrics_paths,
    pairs,
    worlds,
    occ_metric,
    empty_metric,
    output,
    with_z,
    z_layer,
    group_by,
    grid_search,
    test_size,
    split,
    block_size,
    seed,
    n_estimators,
    max_depth,
    max_features,
    min_samples_leaf,
    min_samples_split,
    repeats,
    jobs,
    plots,
):
    """Learn cuboid quality from viewpoint statistics: one random forest per set
    (U_occ → AHD, U_empty → L1)."""
    from mapqual.formats.files.atomic import check_result_dir

    inputs = [*stats_paths, *metrics_paths, pairs]
    check_result_dir(output, "train-predictor", inputs)  # before any work: never lose a file
    if jobs == 0 or jobs < -1:
        from mapqual.core.base.errors import ConfigError

        raise ConfigError(f"--jobs {jobs}: expected a positive number of jobs, or -1 for all cores")
    import numpy as np

    from mapqual.core.base.provenance import provenance
    from mapqual.core.stats.predictor import FEATURES, check_hyperparameters, train_quality_models
    from mapqual.formats.files.atomic import atomic_dir, write_json
    from mapqual.formats.products.experiments import filter_layer, load_experiments
    from mapqual.formats.products.predictor_file import save_predictor
    from mapqual.formats.products.study_table import write_table_csv
    from mapqual_cli import ui

    hyper = {
        "n_estimators": n_estimators,
        "max_depth": max_depth,
        "max_features": max_features,
        "min_samples_leaf": min_samples_leaf,
        "min_samples_split": min_samples_split,
    }
    check_hyperparameters(**hyper)  # --n-estimators at most MAX_ESTIMATORS, before reading anything
    data, info = load_experiments(stats_paths, metrics_paths, pairs, worlds, occ_metric, empty_metric)
    data = filter_layer(data, z_layer)
    features = (*FEATURES, "z") if with_z else FEATURES
    params = {
        **hyper,
        "features": list(features),
        "z_layer": z_layer,
        "group_by": group_by,
        "grid_search": grid_search,
        "test_size": test_size,
        "split": split,
        "block_size": block_size if split == "block" else None,
        "seed": seed,
        "repeats": repeats,
        "occ_metric": occ_metric,
        "empty_metric": empty_metric,
        "stats_settings": info[0]["stats_settings"],
    }  # the same for every experiment (load_experiments)
    groups = None if group_by == "none" else group_by
    n_models = (len(set(data[groups].tolist())) if groups else 1) * 2
    import warnings

    with (
        ui.progress_bar("training predictors", n_models) as advance,
        warnings.catch_warnings(record=True) as caught,
    ):
        warnings.simplefilter("always", UserWarning)
        models, reports = train_quality_models(
            data,
            features=features,
            test_size=test_size,
            seed=seed,
            group_by=groups,
            n_repeats=repeats,
            progress=advance,
            split=split,
            block_size=block_size,
            grid_search=grid_search,
            targets={"occ": info[0]["occ_metric"], "empty": info[0]["empty_metric"]},
            n_jobs=jobs,
            **hyper,
        )
    for text in dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, UserWarning)):
        ui.warn(text)  # one yellow line each (e.g. a set with too few cuboids), not Python's warning format
    for w in caught:  # recording caught every category: the others go out as they would have
        if not issubclass(w.category, UserWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if split != "random":  # whole groups are held out: the share can be far from --test-size
        for r in reports:
            share = r.n_test / max(r.n_train + r.n_test, 1)
            if share > 1.5 * test_size:
                ui.warn(
                    f"--split {split}: {r.set} ({r.group}) holds out {share:.0%} of its cuboids for testing, "
                    f"--test-size asks {test_size:.0%}: at least one whole {split} goes to the test part"
                )
    prov = provenance(parameters=params, experiments=info)
    with atomic_dir(output, command="train-predictor", inputs=inputs, parameters=params) as tmp:
        save_predictor(models, tmp / "model.skops", prov)
        rep = [r.as_dict() for r in reports]
        write_json(tmp / "report.json", {"provenance": prov, "reports": rep})
        keys = [(r.group, r.set) for r in reports]
        write_table_csv(
            {
                "group": [k[0] for k in keys],
                "set": [k[1] for k in keys],
                "target": [r.target for r in reports],
                "n_train": [r.n_train for r in reports],
                "n_test": [r.n_test for r in reports],
                "r2_train": [r.r2_train for r in reports],
                "r2_test": [r.r2_test for r in reports],
            },
            tmp / "r2.csv",
            prov,
        )
        long: dict[str, list]  # columns of the three tables
        sp: dict[str, list]
        cm: dict[str, list]
        long = {"group": [], "set": [], "feature": [], "importance_mean": [], "importance_std": []}
        sp = {"group": [], "set": [], "feature": [], **{f: [] for f in features}}
        cm = {"group": [], "set": [], "true_class": [], **{f"pred_{i}": [] for i in range(10)}}
        for r in reports:
            for j, f in enumerate(r.features):
                for k, v in (
                    ("group", r.group),
                    ("set", r.set),
                    ("feature", f),
                    ("importance_mean", r.importance_mean[j]),
                    ("importance_std", r.importance_std[j]),
                ):
                    long[k].append(v)
                sp["group"].append(r.group)
                sp["set"].append(r.set)
                sp["feature"].append(f)
                for i, g in enumerate(r.features):
                    sp[g].append(r.spearman[j][i])
            for c, row in enumerate(r.confusion):
                cm["group"].append(r.group)
                cm["set"].append(r.set)
                cm["true_class"].append(c)
                for i, v in enumerate(row):
                    cm[f"pred_{i}"].append(v)
        write_table_csv(long, tmp / "importance.csv", prov)
        write_table_csv(sp, tmp / "spearman.csv", prov)
        write_table_csv(cm, tmp / "confusion.csv", prov)
        if plots:
            from mapqual_cli.plots import stats as sp_

            foot = "mapqual train-predictor"
            sp_.plot_r2(reports, tmp / "r2.png", foot)
            sp_.plot_importance(reports, tmp / "importance.png", foot)
            sp_.plot_spearman(reports, tmp / "spearman.png", foot)
            sp_.plot_confusion(reports, tmp / "confusion.png", foot)
    rows = [
        (
            r.group,
            r.set,
            r.target,
            r.n_train,
            r.n_test,
            ui.Value(r.r2_train, f"{r.r2_train:.2f}"),
            ui.Value(r.r2_test, f"{r.r2_test:.2f}"),
            *(
                (ui.Value(r.grid_search["cv_r2"], f"{r.grid_search['cv_r2']:.2f}"),)
                if grid_search and r.grid_search
                else ()
            ),
            r.features[int(np.argmax(r.importance_mean))],
        )
        for r in reports
    ]
    ui.summary_table(
        f"train-predictor -> {output}",
        rows,
        (
            "group",
            "set",
            "target",
            "train",
            "test",
            "R² train",
            "R² test",
            *(("R² CV",) if grid_search else ()),
            "most important",
        ),
        key="models",
    )


@click.command("predict-quality", context_settings=CONTEXT_SETTINGS)
@click.option(
    "--model", required=True, type=click.Path(exists=True, path_type=Path), help="model.skops or its folder."
)
@click.option(
    "--stats",
    "stats_path",
    required=True,
    type=click.Path(exists=True, path_type=Path),
    help="Stats grid (.npz) or per-cell table.",
)
@click.option(
    "-o", "--output", required=True, type=click.Path(file_okay=False, path_type=Path), help="Result folder."
)
@click.option("--group", default=None, help="Which model group to use (when trained with --group-by).")
@click.option(
    "--map",
    "map_path",
    type=click.Path(exists=True, path_type=Path),  # a folder: a tiled map (build-map --tile), merged
    default=None,
    help="Occupancy map (.ot, .bt or .npz) deciding per cell which set's prediction applies.",
)
@click.option("--plots/--no-plots", default=True, show_default=True)
def predict_quality(model, stats_path, output, group, map_path, plots):
    """Predict cuboid quality from viewpoint statistics alone (no reference needed)."""
    from mapqual.formats.files.atomic import check_result_dir

    check_result_dir(
        output, "predict-quality", [model, stats_path, map_path]
    )  # before any work: never lose a file
    import numpy as np

    from mapqual.core.base.errors import PredictorError, StatsError
    from mapqual.core.base.provenance import provenance
    from mapqual.formats.files.atomic import atomic_dir, write_json
    from mapqual.formats.products.experiments import check_same_settings, stats_table_settings
    from mapqual.formats.products.predictor_file import load_predictor
    from mapqual.formats.products.study_table import parquet_available, write_table_csv, write_table_parquet
    from mapqual_cli import ui

    bundle = load_predictor(model)
    if group is not None and group not in bundle.groups:
        raise PredictorError(f"{model}: no group {group!r} in the model; groups: {sorted(bundle.groups)}")
    if group is None and len(bundle.groups) != 1:
        raise PredictorError(
            f"{model}: the model has groups {sorted(bundle.groups)}; choose one with --group"
        )
    cols, settings = stats_table_settings(Path(stats_path))
    cuboid, z_offset = settings["cuboid"], settings["z_offset"]
    trained = ((bundle.provenance or {}).get("parameters") or {}).get("stats_settings")
    if isinstance(trained, dict):
        try:
            check_same_settings(
                trained, settings, f"{model} (the statistics it was trained on)", str(stats_path)
            )
        except StatsError as err:
            raise PredictorError(str(err)) from None
    missing = [f for f in bundle.features if f not in cols]
    if missing:
        raise PredictorError(f"{stats_path}: the model needs features {missing} that the stats table lacks")
    obs = np.asarray(cols["n_obs"], dtype=np.float64) >= 1
    out = {k: np.asarray(v)[obs] for k, v in cols.items()}
    if not obs.any():
        raise PredictorError(f"{stats_path}: no observed cell to predict")
    X = np.column_stack([np.asarray(out[f], dtype=np.float64) for f in bundle.features])
    sets = [s for s in ("occ", "empty") if s in bundle.groups.get(group or next(iter(bundle.groups)), {})]
    names = {s: _predicted_column(bundle.predictor(group, s), s) for s in sets}
    for s in sets:
        try:
            out[names[s]] = bundle.predictor(group, s).predict(X)
        except PredictorError as err:  # e.g. non-finite features: name the stats file
            raise PredictorError(f"{stats_path}: {err}") from None
    if map_path is not None:
        out["map_set"] = _sets_from_map(map_path, out, cuboid, z_offset)
        out["predicted_quality"] = np.where(
            out["map_set"] == "occ", out.get(names.get("occ"), np.nan), out.get(names.get("empty"), np.nan)
        )
    params = {
        "model": str(model),
        "group": group,
        "map": str(map_path) if map_path else None,
        "stats": str(stats_path),
    }
    prov = provenance(parameters=params, model_provenance=bundle.provenance, model_versions=bundle.versions)
    with atomic_dir(
        output, command="predict-quality", inputs=[model, stats_path, map_path], parameters=params
    ) as tmp:
        write_table_csv(out, tmp / "predicted.csv", prov)
        if parquet_available():
            write_table_parquet(out, tmp / "predicted.parquet", prov)
        write_json(tmp / "report.json", {"provenance": prov, "cells": int(obs.sum()), "sets": sets})
        if plots:
            from mapqual.core.stats.indicators import SET_TITLES
            from mapqual_cli.plots.stats import plot_layers

            # one figure per target in its own unit (AHD in m, L1 in voxels); with --map each
            # shows its own set's cells only: never the two units on one colour scale
            for s in sets:
                name = names[s]
                own = out[name] if map_path is None else np.where(out["map_set"] == s, out[name], np.nan)
                where = "" if map_path is None else f", the map's {SET_TITLES[s]} cells"
                plot_layers(
                    out,
                    own,
                    name.replace("_", " "),
                    tmp / f"{name}.png",
                    cuboid,
                    "mapqual predict-quality",
                    f"{name} from {Path(stats_path).name}{where} (lower is better)",
                    cmap="viridis_r",
                )
    rows = [
        ("cells predicted", int(obs.sum())),
        ("features", ui.Value(list(bundle.features), ", ".join(bundle.features))),
    ]
    for s in sets:
        v = out[names[s]]
        q = {k: float(np.percentile(v, pc)) for k, pc in (("median", 50), ("p10", 10), ("p90", 90))}
        rows.append((names[s], ui.Value(q, "median {median:.3g}, 10–90% {p10:.3g}–{p90:.3g}".format(**q))))
    ui.summary_table(f"predict-quality {stats_path} -> {output}", rows, ("", ""))


def _sets_from_map(map_path: Path, cols: dict, cuboid: float, z_offset: float):
    """'occ' for cells holding at least one occupied map voxel (p > 0.5), else 'empty'."""
    import numpy as np

    from mapqual.core.base.errors import GridError
    from mapqual.formats.products.maps import read_map

    grid = read_map(map_path, option="--map")
    n = cuboid / grid.res
    if abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise GridError(f"{map_path}: voxel size {grid.res} m does not divide the stats cell {cuboid} m")
    ix, iy, iz = (np.asarray(cols[k]).astype(np.int64) for k in ("ix", "iy", "iz"))
    c_lo = np.array([ix.min(), iy.min(), iz.min()]) * cuboid + np.array([0.0, 0.0, z_offset])
    c_hi = (np.array([ix.max(), iy.max(), iz.max()]) + 1) * cuboid + np.array([0.0, 0.0, z_offset])
    if np.any(grid.bbox_max <= c_lo) or np.any(grid.bbox_min >= c_hi):
        from mapqual_cli.ui import span

        raise GridError(
            f"{map_path}: the map ({span(grid.bbox_min, grid.bbox_max)}) does not overlap the observed "
            f"stats cells ({span(c_lo, c_hi)}); a map of another run or frame?"
        )
    occ = np.argwhere(grid.occupied(0.5))
    centres = grid.centers(occ)
    centres[:, 2] -= z_offset
    cells = {tuple(c) for c in np.floor(centres * (1.0 / cuboid)).astype(np.int64).tolist()}
    keys = zip(ix.tolist(), iy.tolist(), iz.tolist())
    return np.array(["occ" if k in cells else "empty" for k in keys])
