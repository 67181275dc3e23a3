"""Joined datasets of viewpoint statistics and measured quality, one row per cuboid.

An *experiment* is a pair (stats of a run, eval-metrics result of the same run's map). The
stats per-cell table and eval-metrics' ``cuboids.csv`` are joined on the global cell
indices ``(ix, iy, iz)`` (both grids are aligned on multiples of RES; when a table lacks
``ix, iy, iz`` they are decoded from the flat ``cuboid_id`` of `mapqual.core.quality.cuboids`, or
recovered from the min corners ``x, y, z``). The
quality target is AHD for ``U_occ`` and L1 for ``U_empty`` (thesis §5.2.2).

Kept rows: cuboids whose metrics say ``observed`` (thesis: quality is measured only on
sufficiently observed cuboids) and that G observed at least once (``n_obs ≥ 1``); the
counts of dropped rows are returned so commands can report them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual.core.base.errors import StatsError
from mapqual.core.quality.cuboids import cuboid_flat_id
from mapqual.core.quality.registry import error_metric_names, metric_of_column
from mapqual.core.stats.grid import STAT_NAMES

SET_ALIASES = {
    "occ": "occ",
    "u_occ": "occ",
    "occupied": "occ",
    "empty": "empty",
    "u_empty": "empty",
    "free": "empty",
}
DEFAULT_METRICS = {"occ": "ahd@0.8", "empty": "l1"}


def normalise_sets(values: np.ndarray) -> np.ndarray:
    return np.array([SET_ALIASES.get(str(v).strip().lower(), str(v)) for v in values], dtype=object).astype(
        str
    )


def pick_metric(columns: dict, wanted: str, where: str) -> str:
    """The metric column ``wanted``; else the only column named like it (``ahd`` → ``ahd@0.8``)."""
    if wanted in columns:
        return wanted
    base = wanted.split("@")[0].lower()
    cands = [c for c in columns if c.lower() == base or c.lower().startswith(base + "@")]
    if len(cands) == 1:
        return cands[0]
    raise StatsError(
        f"{where}: no metric column {wanted!r}"
        + (f" (candidates: {cands})" if cands else "")
        + f"; columns: {sorted(columns)}"
    )


def _cells(cols: dict, cuboid: float, z_offset: float, where: str) -> np.ndarray:
    if all(k in cols for k in ("ix", "iy", "iz")):
        c = np.column_stack([np.asarray(cols[k], dtype=np.float64) for k in ("ix", "iy", "iz")])
    elif "cuboid_id" in cols or "index" in cols:
        from mapqual.core.quality.cuboids import cuboid_index_from_id

        ids = np.asarray(cols["cuboid_id"] if "cuboid_id" in cols else cols["index"])
        c = cuboid_index_from_id(ids.astype(np.int64)).astype(np.float64)
    elif all(k in cols for k in ("x", "y", "z")):
        xyz = np.column_stack([np.asarray(cols[k], dtype=np.float64) for k in ("x", "y", "z")])
        xyz[:, 2] -= z_offset
        c = np.rint(xyz / cuboid)
    else:
        raise StatsError(
            f"{where}: the table has neither ix, iy, iz, nor cuboid_id, nor x, y, z columns to locate cuboids"
        )
    if not np.all(np.isfinite(c)):
        raise StatsError(f"{where}: non-finite cuboid coordinates")
    return c.astype(np.int64)


def join_experiment(
    stats: dict[str, np.ndarray],
    metrics: dict[str, np.ndarray],
    cuboid: float,
    z_offset: float = 0.0,
    experiment: str = "",
    world: str = "all",
    occ_metric: str = DEFAULT_METRICS["occ"],
    empty_metric: str = DEFAULT_METRICS["empty"],
    metrics_name: str = "metrics",
) -> tuple[dict[str, np.ndarray], dict]:
    """Join one experiment's stats table and metrics table; returns (columns, counts)."""
    if "set" not in metrics:
        raise StatsError(f"{metrics_name}: no 'set' column (U_occ / U_empty membership)")
    occ_col = pick_metric(metrics, occ_metric, metrics_name)
    empty_col = pick_metric(metrics, empty_metric, metrics_name)
    for option, col in (("--occ-metric", occ_col), ("--empty-metric", empty_col)):
        spec = metric_of_column(col)
        if spec is not None and spec.higher_is_better:
            raise StatsError(
                f"{option} {col}: a score (higher is better); the indicator tests and the predictors "
                f"take an error metric, lower is better ({error_metric_names()})"
            )
    sets = normalise_sets(metrics["set"])
    m_cells = _cells(metrics, cuboid, z_offset, metrics_name)
    s_cells = _cells(stats, cuboid, z_offset, "stats")
    lookup = {tuple(c): i for i, c in enumerate(s_cells.tolist())}
    observed = np.asarray(metrics.get("observed", np.ones(len(sets), bool))).astype(bool)
    quality = np.where(
        sets == "occ",
        np.asarray(metrics[occ_col], dtype=np.float64),
        np.asarray(metrics[empty_col], dtype=np.float64),
    )
    rows_m, rows_s = [], []
    counts: dict = {  # numbers, and the two metric column names
        "cuboids": int(len(sets)),
        "unobserved_by_map": 0,
        "unobserved_by_stats": 0,
        "other_set": 0,
        "no_quality": 0,
    }
    for i, c in enumerate(m_cells.tolist()):
        if sets[i] not in ("occ", "empty"):
            counts["other_set"] += 1
            continue
        if not observed[i]:
            counts["unobserved_by_map"] += 1
            continue
        if not np.isfinite(quality[i]):
            counts["no_quality"] += 1
            continue
        j = lookup.get(tuple(c))
        if j is None or not stats["n_obs"][j] >= 1:
            counts["unobserved_by_stats"] += 1
            continue
        rows_m.append(i)
        rows_s.append(j)
    rm, rs = np.array(rows_m, dtype=np.int64), np.array(rows_s, dtype=np.int64)
    out = {
        "experiment": np.full(rm.size, experiment, dtype=object).astype(str),
        "world": np.full(rm.size, world, dtype=object).astype(str),
        "cuboid_id": cuboid_flat_id(m_cells[rm]),
        "ix": m_cells[rm, 0],
        "iy": m_cells[rm, 1],
        "iz": m_cells[rm, 2],
        "x": m_cells[rm, 0] * cuboid,
        "y": m_cells[rm, 1] * cuboid,
        "z": m_cells[rm, 2] * cuboid + z_offset,
        "set": sets[rm],
        "quality": quality[rm],
    }
    for name in STAT_NAMES:
        if name in stats:
            out[name] = np.asarray(stats[name], dtype=np.float64)[rs]
    counts["kept"] = int(rm.size)
    counts["kept_occ"] = int(np.sum(out["set"] == "occ"))
    counts["kept_empty"] = int(np.sum(out["set"] == "empty"))
    counts["occ_metric"], counts["empty_metric"] = occ_col, empty_col
    return out, counts


def concat(tables: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stack joined tables (same columns) into one dataset."""
    if not tables:
        raise StatsError("no experiment to combine")
    keys = list(tables[0])
    for t in tables[1:]:
        if list(t) != keys:
            raise StatsError(f"experiments have different columns: {keys} vs {list(t)}")
    return {k: np.concatenate([np.asarray(t[k]) for t in tables]) for k in keys}


def metrics_table_path(path: str | Path) -> Path:
    """An eval-metrics result folder's ``cuboids.csv`` (or ``cuboids.parquet``), or the table itself."""
    p = Path(path)
    if p.is_dir():
        for name in ("cuboids.csv", "cuboids.parquet"):
            if (p / name).is_file():
                return p / name
        raise StatsError(f"{p}: not an eval-metrics result folder (no cuboids.csv or cuboids.parquet)")
    if not p.is_file():
        raise StatsError(f"{p}: no such metrics table or result folder")
    return p
