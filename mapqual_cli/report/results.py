"""Facts and tables of result folders in the report: eval-metrics, test-indicators,
train-predictor, predict-quality, plan-nbv, explore and studies (see `core.report`).

Each ``describe_<kind>(section)`` adds what the folder's files say (the generic parts —
pictures, markdown and small CSV tables, provenance — come from `core.report_sections`).
"""

from __future__ import annotations

import numpy as np

from mapqual.core.quality.registry import metric_of_column
from mapqual_cli.report import files as rf
from mapqual_cli.report.model import INDEX_COLUMNS, Figure, Section, Table, as_dict, fmt_value, parse_number

SINKHORN_CAP = 1000  # `sinkhorn.POT_MAX_ITER`, not imported here (it loads numba); a test keeps them equal
# `sinkhorn_converged.SAFETY_MAX_ITER`: the converged solver's only cap (--wd-solver converged)
CONVERGED_SAFETY_CAP = 100_000


def metric_unit(name: str) -> str:
    """The unit of a metric column (" m" for AHD), from the metric registry's description."""
    spec = metric_of_column(name)
    return " m" if spec is not None and "(m)" in spec.description else ""


def metric_rows(head: list[str], rows: list[list[str]], solver: str = "pot") -> tuple[list[list[str]], dict]:
    """Per metric column: median, 10 %, 90 % over observed U_occ cuboids (L1: U_empty).
    ``solver``: the run's ``--wd-solver``; with ``converged`` a Sinkhorn solve is capped only
    at that solver's safety cap, never at POT's 1000 iterations."""
    nums = rf.numeric_columns(head, rows)
    sets = rf.text_column(head, rows, "set")
    observed = rf.bool_column(head, rows, "observed")
    n = len(rows)
    occ = np.isin(sets, list(rf.SET_OCC)) if sets is not None else np.ones(n, bool)
    empty = np.isin(sets, list(rf.SET_EMPTY)) if sets is not None else np.zeros(n, bool)
    obs = observed if observed is not None else np.ones(n, bool)
    counts = {"cuboids": n, "U_occ": int(occ.sum()), "U_empty": int(empty.sum()), "observed": int(obs.sum())}
    out, series, medians, capped = [], {}, {}, {}
    cap = CONVERGED_SAFETY_CAP if solver == "converged" else SINKHORN_CAP
    for name, v in nums.items():
        if name.lower().endswith("_iter"):  # Sinkhorn iterations (eval-metrics): a count, not a metric
            capped[name[:-5]] = int((occ & obs & (v >= cap)).sum())
            what = (
                f"converged solver's {cap:,}-iteration safety cap"
                if solver == "converged"
                else f"{cap}-iteration cap"
            )
            counts[f"{name[:-5]} at the {what}"] = capped[name[:-5]]
            continue
        if name.lower() in INDEX_COLUMNS or name.lower().startswith(("n_rec", "n_gt", "cuboid")):
            continue
        spec = metric_of_column(name)
        on_empty = spec is not None and spec.cuboid_set == "empty"  # L1 (the metric registry)
        sel = (empty if on_empty else occ) & obs & np.isfinite(v)
        if not sel.any():
            continue
        x = v[sel]
        series[name] = x
        medians[name] = {
            "set": "U_empty" if on_empty else "U_occ",
            "n": int(sel.sum()),
            "median": float(np.median(x)),
        }
        out.append(
            [
                name,
                "U_empty" if on_empty else "U_occ",
                f"{sel.sum():,}",
                fmt_value(np.median(x)),
                fmt_value(np.percentile(x, 10)),
                fmt_value(np.percentile(x, 90)),
            ]
        )
    keys = None
    if all(c in head for c in ("ix", "iy", "iz")):
        ijk = np.column_stack([nums.get(c, np.full(n, np.nan)) for c in ("ix", "iy", "iz")])
        keys = {
            "occ": {tuple(r) for r in ijk[occ].tolist()},
            "observed_occ": {tuple(r) for r in ijk[occ & obs].tolist()},
        }
    return out, {"counts": counts, "series": series, "medians": medians, "capped": capped, "keys": keys}


def _metrics_parameters(s: Section) -> dict:
    """eval-metrics' parameters: summary.json's, else the cuboids.csv record's."""
    summary = rf.read_json(s.path / "summary.json") or {}
    if isinstance(summary.get("parameters"), dict):
        return summary["parameters"]
    for rec in s.records:
        if rec.parameters:
            return rec.parameters
    return {}


def describe_metrics(s: Section) -> None:
    csv_path = s.path / "cuboids.csv"
    got = rf.read_csv_columns(csv_path) if csv_path.is_file() else None
    if got is None:
        return
    head, rows, _ = got
    params = _metrics_parameters(s)
    solver = str(params.get("wd_solver") or "pot")
    table, info = metric_rows(head, rows, solver)
    summary = rf.read_json(s.path / "summary.json") or {}
    counts = as_dict(summary.get("counts"))
    for k, v in counts.items():  # eval-metrics' own count of capped solves wins (it knows its solver)
        if k.startswith("observed_u_occ_") and k.endswith("_at_iteration_cap") and isinstance(v, int):
            col = k[len("observed_u_occ_") : -len("_at_iteration_cap")]
            info["capped"][col] = v
            for label in info["counts"]:
                if label.startswith(f"{col} at the "):
                    info["counts"][label] = v
    s.data["metrics"] = {
        "medians": info["medians"],
        "counts": info["counts"],
        "capped": info["capped"],
        "solver": solver,
        "keys": info["keys"],
        "map": params.get("map"),
        "reference": params.get("reference"),
        "cuboid": params.get("cuboid"),
        "occ_check": [c for c in summary.get("occ_threshold_check") or [] if isinstance(c, dict)],
    }
    for k, v in info["counts"].items():
        s.facts.append((f"{k}", f"{v:,}"))
    s.tables.append(
        Table(
            "metrics over the observed cuboids",
            ["metric", "set", "cuboids", "median", "10 %", "90 %"],
            table,
            "from cuboids.csv; worst-case values of unobserved cuboids left out",
        )
    )
    if not any(f.suffix.lower() in rf.IMAGE_SUFFIXES for f in s.files) and info["series"]:
        from mapqual_cli.report.figures import metric_histograms

        s.figures.append(
            Figure(
                "metric distributions (drawn by the report: the folder had no picture)",
                data=metric_histograms(
                    info["series"], units={k: metric_unit(k).strip() for k in info["series"]}
                ),
            )
        )


def describe_indicators(s: Section) -> None:
    data = rf.read_json(s.path / "report.json") or {}
    ratios = data.get("ratios")
    prov = rf.find_provenance(data) or {}
    params = as_dict(prov.get("parameters"))
    s.data["indicators"] = {
        "ratios": ratios if isinstance(ratios, dict) else {},
        "alpha": params.get("alpha"),
        "experiments": len(prov.get("experiments") or []),
        "occ_metric": params.get("occ_metric"),
        "empty_metric": params.get("empty_metric"),
    }
    if isinstance(ratios, dict) and not (s.path / "ratios.md").is_file():  # else ratios.md shows it
        sets = sorted({k for row in ratios.values() if isinstance(row, dict) for k in row})
        rows = []
        for stat, row in ratios.items():
            cells = []
            for st in sets:
                c = row.get(st, {}) if isinstance(row, dict) else {}
                r = c.get("ratio") if isinstance(c, dict) else None
                cells.append(
                    "undefined"
                    if r is None or (isinstance(r, float) and not np.isfinite(r))
                    else f"{r:.2f} ({c.get('significant', '?')}/{c.get('defined', '?')})"
                )
            rows.append([stat, *cells])
        s.tables.append(
            Table(
                "ratio of experiments with p < α (thesis Table 5.3)",
                ["statistic", *sets],
                rows,
                source="ratios.csv",
            )
        )


def describe_predictor(s: Section) -> None:
    data = rf.read_json(s.path / "report.json") or {}
    reports = data.get("reports") or []
    prov = rf.find_provenance(data) or {}
    params = as_dict(prov.get("parameters"))
    s.data["predictor"] = {
        "reports": [r for r in reports if isinstance(r, dict)],
        "split": params.get("split"),
        "test_size": params.get("test_size"),
        "repeats": params.get("repeats"),
        "group_by": params.get("group_by"),
    }
    rows = []
    for r in reports:
        if isinstance(r, dict):
            rows.append(
                [
                    str(r.get("group", "")),
                    str(r.get("set", "")),
                    str(r.get("target", "")),
                    fmt_value(r.get("n_train")),
                    fmt_value(r.get("n_test")),
                    fmt_value(r.get("r2_train")),
                    fmt_value(r.get("r2_test")),
                ]
            )
    if rows:
        s.tables.append(
            Table(
                "R² of the random forests",
                ["group", "set", "target", "train", "test", "R² train", "R² test"],
                rows,
                source="r2.csv",
            )
        )


def describe_prediction(s: Section) -> None:
    data = rf.read_json(s.path / "report.json") or {}
    if "cells" in data:
        s.facts.append(("cells predicted", fmt_value(data["cells"])))
    got = rf.read_csv_columns(s.path / "predicted.csv") if (s.path / "predicted.csv").is_file() else None
    if got is None:
        return
    head, rows = got[0], got[1]
    nums = rf.numeric_columns(head, rows)
    sets = rf.text_column(head, rows, "map_set")
    medians = {}
    # one target per set (AHD in m on occupied cells, L1 on empty ones): never one median over both;
    # ``predicted_quality`` (each cell's own set's target) mixes units, so it is not summarised
    for name, v in nums.items():
        if not name.startswith("predicted_") or name == "predicted_quality":
            continue
        metric = name[len("predicted_") :]
        spec = metric_of_column(metric)
        cell_set = "empty" if spec is not None and spec.cuboid_set == "empty" else "occ"
        sel = np.isfinite(v) & ((sets == cell_set) if sets is not None else True)
        if not np.any(sel):
            continue
        x = v[sel]
        unit = metric_unit(metric)
        medians[metric] = {"set": cell_set, "n": int(x.size), "median": float(np.median(x)), "unit": unit}
        s.facts.append(
            (
                f"predicted {metric} ({'occupied' if cell_set == 'occ' else 'empty'} cells, {x.size:,})",
                f"median {fmt_value(np.median(x))}{unit}, 10–90 % "
                f"{fmt_value(np.percentile(x, 10))}–{fmt_value(np.percentile(x, 90))}{unit}",
            )
        )
    s.data["prediction"] = {"cells": data.get("cells", len(rows)), "medians": medians}


def describe_explore(s: Section) -> None:
    summary = rf.read_json(s.path / "summary.json") or {}
    if summary:
        s.data["explore"] = summary
    if any(f.suffix.lower() in rf.IMAGE_SUFFIXES and "q" in f.stem.lower() for f in s.files):
        return
    for f in s.files:
        if f.suffix.lower() != ".csv":
            continue
        got = rf.read_csv_columns(f)
        if got is None:
            continue
        nums = rf.numeric_columns(got[0], got[1])
        disc = next((k for k in nums if "discovered" in k.lower()), None)
        q = next((k for k in nums if k.lower() in ("q", "quality", "map_quality")), None)
        if disc and q and len(nums[disc]) >= 2:
            from mapqual_cli.report.figures import q_curve

            s.figures.append(
                Figure(
                    f"Q against discovered space (drawn by the report from {f.name})",
                    data=q_curve(nums[disc], nums[q]),
                )
            )
            return


def describe_nbv(s: Section) -> None:
    for f in s.files:
        if f.suffix.lower() == ".json":
            doc = rf.read_json(f) or {}
            goals = doc.get("goals")
            if isinstance(goals, list) and goals and all(isinstance(g, dict) for g in goals):
                prov = rf.find_provenance(doc) or {}
                params = as_dict(prov.get("parameters"))
                planner = as_dict(params.get("planner"))
                s.data.setdefault("nbv", {"goals": goals, "policy": planner.get("policy"), "file": f.name})
                keys = [k for k in goals[0] if isinstance(goals[0][k], (int, float, str, bool))][:10]
                s.tables.insert(
                    0,
                    Table(
                        f"goals ({f.name})",
                        keys,
                        [[fmt_value(g.get(k)) for k in keys] for g in goals],
                        source=f.name,
                    ),
                )
        elif f.suffix.lower() == ".csv" and "candidate" in f.name:
            got = rf.read_csv_columns(f)
            if got is None or "utility" not in got[0]:
                continue
            head, rows, total = got
            j = head.index("utility")
            rows.sort(key=lambda r: -_as_float(r[j] if j < len(r) else ""))
            best = [[fmt_value(parse_number(c)) for c in r] for r in rows[:10]]
            s.tables.append(
                Table(f.name, head, best, f"the best {len(best)} of {total:,} candidates by utility", f.name)
            )


def _as_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        return -np.inf
    return v if np.isfinite(v) else -np.inf


def describe_study(s: Section) -> None:
    data = rf.read_json(s.path / "study.json") or {}
    for k in ("tasks", "n_tasks", "seed"):
        v = data.get(k)
        if isinstance(v, (int, float, str)):
            s.facts.append((k.replace("_", " "), fmt_value(v)))
        elif isinstance(v, (list, dict)):
            s.facts.append((k.replace("_", " "), fmt_value(len(v))))
    done = s.path / "tasks"
    if done.is_dir():
        s.facts.append(("task files", fmt_value(sum(1 for p in done.iterdir() if p.suffix == ".npz"))))
    summary = rf.read_json(s.path / "summary.json")
    if summary:
        s.data["study"] = summary  # the headline reads its sampled cuboids, agreement, policy table


describe_degrade = describe_study
describe_policies = describe_study
