"""``mapqual.evaluate``: local map quality, every metric per cuboid (thesis Algorithm 1).

The eval-metrics command is this function plus files: it parses its flags, calls
`evaluate`, then writes ``QualityResult.table`` as cuboids.csv/.parquet, the summary as
summary.json and draws the figures. In a notebook::

    res = mapqual.evaluate("map.ot", "world/", cuboid=1.0)
    res.to_pandas().groupby("set")["ahd@0.8"].median()
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mapqual.progress import ProgressFn, Reporter, WarnFn

if TYPE_CHECKING:  # numpy loads on use: the CLI reads evaluate's defaults at start (--help stays light)
    import numpy as np


def table_records(table: dict) -> np.ndarray:
    """A column table (name -> values) as a numpy record array, one record per row."""
    import numpy as np

    cols = {k: np.asarray(v) for k, v in table.items()}
    return np.rec.fromarrays(list(cols.values()), dtype=[(k, v.dtype) for k, v in cols.items()])


def table_frame(table: dict, owner: str):
    """A column table as a `pandas.DataFrame`; pandas is optional (mapqual does not depend on it)."""
    import numpy as np

    try:
        import pandas as pd
    except ImportError as err:
        raise ImportError(f"{owner}.to_pandas needs pandas; use .table or .to_records()") from err
    return pd.DataFrame({k: np.asarray(v) for k, v in table.items()})


@dataclass
class QualityResult:
    """What eval-metrics computes, before anything is written.

    ``table``: the cuboids.csv columns, one 1-D numpy array each (identification, set,
    observed, counts, then the metric columns ``columns``); ``summary``: ``counts``,
    ``statistics`` (per metric column: count, mean, median, p10, p90 over observed U_occ
    cuboids, L1 over observed U_empty), ``statistics_scope`` and ``occ_threshold_check``
    (per ``--occ-threshold``: the map voxels above it, `occupancy_check`); ``cuboids``: the
    `CuboidSet` compared; ``capped``: per Sinkhorn iteration column, the observed U_occ
    cuboids that stopped at the iteration cap.
    """

    table: dict[str, np.ndarray]
    columns: list[str]
    summary: dict
    parameters: dict
    inputs: dict
    provenance: dict
    cuboids: Any = None  # the `CuboidSet` compared
    capped: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def statistics(self) -> dict[str, dict]:
        return self.summary["statistics"]

    @property
    def counts(self) -> dict[str, int]:
        return self.summary["counts"]

    def medians(self) -> dict[str, float]:
        """Median of every metric column over its scope (NaN when no cuboid counts)."""
        import numpy as np

        return {c: float(s.get("median", np.nan)) for c, s in self.statistics.items()}

    def to_records(self) -> np.ndarray:
        """The table as a numpy record array, one record per cuboid (``pandas.DataFrame`` reads it)."""
        return table_records(self.table)

    def to_pandas(self):
        """The table as a `pandas.DataFrame` (needs pandas, which mapqual does not depend on)."""
        return table_frame(self.table, "QualityResult")


def set_workers(workers: int | None) -> None:
    """Threads of the metric kernels (numba's, for this process); None keeps all cores."""
    if workers is None:
        return
    import numba

    from mapqual.core.base.errors import ConfigError

    if workers < 1:
        raise ConfigError(f"--workers must be >= 1; got {workers}")
    # numba.config sets NUMBA_NUM_THREADS from the environment at import; the attribute is undeclared
    numba.set_num_threads(min(int(workers), numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]


def cuboid_table(cset, metrics: dict) -> dict:
    """The cuboids.csv columns: identification, set, observed, counts, then the metrics."""
    import numpy as np

    corner = cset.min_corner
    t = {
        "cuboid_id": cset.ids,
        "ix": cset.index[:, 0],
        "iy": cset.index[:, 1],
        "iz": cset.index[:, 2],
        "x": corner[:, 0],
        "y": corner[:, 1],
        "z": corner[:, 2],
        "set": cset.set_labels,
        "observed": cset.observed.astype(bool),
        "n_gt": np.asarray(metrics["n_gt"]),
    }
    t.update({k: v for k, v in metrics.items() if k.startswith("n_rec@")})
    t.update({k: v for k, v in metrics.items() if k != "n_gt" and not k.startswith("n_rec@")})
    return t


FEW_ABOVE_THRESHOLD = 0.01  # of the occupied map voxels: fewer above --occ-threshold warns


def occupancy_check(cset, thresholds: Sequence[float]) -> tuple[list[dict], list[str]]:
    """How many map voxels of the compared cuboids pass each ``--occ-threshold`` (``p > p̂``).

    Per threshold: the voxels above it, the occupied ones (``p > 0.5``), the map's highest
    probability there, and the hits an unknown voxel needs to exceed it with the map's
    sensor model (`mapqual.core.mapping.mapper.hits_to_exceed`; the model from the map's
    metadata, `mapqual.inputs.map_sensor_model`). ``warning`` is True when no voxel, or fewer
    than 1 % of the occupied ones, pass: the metrics then score an almost empty
    reconstruction (a map from one or two scans holds p = prob_hit = 0.7 at best). Returns
    the rows (summary.json's ``occ_threshold_check``) and the warnings.
    """
    model = cset.metadata.get("map_sensor_model") or {}
    return occupancy_rows(occupancy_counts(cset.rec, thresholds), model, thresholds)


def occupancy_counts(rec, thresholds: Sequence[float]) -> dict:
    """What `occupancy_check` needs of the cuboids' map probabilities ``rec``: the voxels above
    0.5 (``occupied``) and above each threshold (``above``, a list), the highest probability
    (``top``, NaN for none); counts of disjoint parts add up (a tiled map's tiles)."""
    import numpy as np

    rec = np.asarray(rec)  # float32, compared in float64 as the metrics do
    return {
        "occupied": int((rec > np.float64(0.5)).sum()),
        "above": [int((rec > np.float64(p)).sum()) for p in thresholds],
        "top": float(rec.max()) if rec.size else float("nan"),
    }


def occupancy_rows(counts: dict, model: dict, thresholds: Sequence[float]) -> tuple[list[dict], list[str]]:
    """`occupancy_check` from `occupancy_counts` and the map's sensor model (`map_sensor_model`)."""
    from mapqual.core.mapping.config import CLAMP_MAX, PROB_HIT
    from mapqual.core.mapping.mapper import hits_to_exceed
    from mapqual.core.quality.metrics import fmt

    hit, cmax = float(model.get("prob_hit", PROB_HIT)), float(model.get("clamp_max", CLAMP_MAX))
    occupied, top = int(counts["occupied"]), float(counts["top"])
    rows, texts = [], []
    for p, above in zip(thresholds, counts["above"], strict=True):
        need = hits_to_exceed(float(p), hit, cmax)
        warn = float(p) > 0.5 and (above == 0 or above < FEW_ABOVE_THRESHOLD * occupied)
        rows.append(
            {
                "occ_threshold": float(p),
                "voxels_above": above,
                "voxels_occupied": occupied,
                "max_probability": top,
                "hits_needed": need,
                "prob_hit": hit,
                "clamp_max": cmax,
                "sensor_model_recorded": bool(model.get("recorded", False)),
                "scans": model.get("scans"),
                "warning": bool(warn),
            }
        )
        if not warn:
            continue
        pt = fmt(p)
        if above == 0:
            what = f"no map voxel of the compared cuboids has p > {pt} ({occupied} have p > 0.5)"
        else:
            what = (
                f"only {above} of the {occupied} occupied map voxels (p > 0.5) of the compared cuboids "
                f"have p > {pt} ({100.0 * above / occupied:.2g} %)"
            )
        source = "the map's" if model.get("recorded") else "OctoMap's default (the map records none)"
        hits = (
            f"a voxel needs {need} hit{'s' if need != 1 else ''} without a miss to exceed {pt}"
            if need is not None
            else f"no number of hits exceeds {pt} (the clamp holds p at {cmax:g})"
        )
        scans = model.get("scans")
        held = f"; the map holds {scans} scan{'s' if scans != 1 else ''}" if scans else ""
        texts.append(
            f"--occ-threshold {pt}: {what}; the highest probability is {top:.4g} and with {source} "
            f"sensor model (prob_hit {hit:g}, clamp_max {cmax:g}) {hits}{held}. The metrics at {pt} "
            "score an (almost) empty reconstruction; for a map from one or two scans use "
            "--occ-threshold 0.5"
        )
    return rows, texts


def _path_or_none(x) -> str | None:
    return str(x) if isinstance(x, (str, Path)) else None


def _las_filters(map_in, reference, classes, returns) -> dict:
    """`mapqual.inputs.las_filter_keywords` for the map(s) and the reference."""
    from mapqual.inputs import las_filter_keywords

    if isinstance(map_in, dict):
        map_in = list(map_in.values())
    maps = list(map_in) if isinstance(map_in, (list, tuple)) else [map_in]
    return las_filter_keywords([*maps, reference], classes, returns)


def _score(cset, ps, ds, ms, columns, uwd_reg_m, wd_accelerate, wd_solver, rep, label: str = ""):
    """The metrics of one map's cuboids, their statistics, counts, capped solves and the
    ``--occ-threshold`` check (warnings prefixed ``label``, the map's name when comparing)."""
    from mapqual.core.quality import metrics as M

    stage = "metrics per cuboid" + (f" ({label})" if label else "")
    warn = rep.warn if not label else (lambda text: rep.warn(f"--map {label}: {text}"))
    advance = rep.stage(stage, len(cset))
    table = M.evaluate_cuboids(
        cset,
        ps,
        ds,
        ms,
        progress=advance,
        uwd_reg_m=uwd_reg_m,
        wd_accelerate=wd_accelerate,
        wd_solver=wd_solver,
    )
    rep.end(stage, advance, len(cset))
    occ_check, occ_warnings = occupancy_check(cset, ps)
    for text in occ_warnings:
        warn(text)
    stats, counts, capped = summarize_table(
        table, cset.occ, cset.observed, cset.n, ps, columns, wd_solver, warn
    )
    return table, stats, counts, capped, occ_check


def summarize_table(table: dict, occ, observed, n: int, ps, columns, wd_solver: str, warn):
    """The statistics, counts and capped Sinkhorn solves of a metric table (one row per cuboid,
    ``occ``/``observed`` its masks, ``n`` voxels per cuboid edge); warns of capped solves."""
    import numpy as np

    from mapqual.core.quality import metrics as M

    occ, observed = np.asarray(occ, bool), np.asarray(observed, bool)
    stats = M.summarize({c: table[c] for c in columns}, occ, observed)
    occ_obs = occ & observed
    first_nrec = np.asarray(table[f"n_rec@{M.fmt(ps[0])}"])
    counts = {
        "cuboids": len(occ),
        "u_occ": int(occ.sum()),
        "u_empty": int((~occ).sum()),
        "observed_u_occ": int(occ_obs.sum()),
        "observed_u_empty": int((~occ & observed).sum()),
        "observed_u_occ_n_rec_0": int((occ_obs & (first_nrec == 0)).sum()),
        "n": int(n),
    }
    cap = M.WD_SAFETY_MAX_ITER if wd_solver == "converged" else M.WD_MAX_ITER
    capped = {
        c: int((occ_obs & (np.asarray(table[c]) >= cap)).sum()) for c in M.WD_ITER_COLUMNS if c in table
    }
    counts.update({f"observed_u_occ_{c[:-5]}_at_iteration_cap": v for c, v in capped.items()})
    for c, v in capped.items():
        if not v:
            continue
        if wd_solver == "converged":
            warn(
                f"{c[:-5]}: {v} of {counts['observed_u_occ']} observed U_occ cuboids reached the converged "
                f"solver's safety cap of {cap} iterations (unconverged); column {c} in cuboids.csv"
            )
        else:
            warn(
                f"{c[:-5]}: {v} of {counts['observed_u_occ']} observed U_occ cuboids stopped unconverged at "
                f"POT's {cap}-iteration Sinkhorn cap (as ot.sinkhorn2; column {c} in cuboids.csv); "
                "--wd-solver converged solves them to the tolerance"
            )
    return stats, counts, capped


def evaluate(
    map,
    reference,
    *,
    cuboid: float = 1.0,
    z_offset: float = 0.0,
    crop: Sequence[float] | None = None,
    ref_method: str = "exact",
    min_points: int = 1,
    occ_thresholds: Sequence[float] = (0.8,),
    reg_dists: Sequence[float] = (0.05,),
    metrics: str | Sequence[str] | None = None,
    uwd_reg_m: float = 1.0,
    wd_accelerate: bool = False,
    wd_solver: str = "pot",
    workers: int | None = None,
    recentre: str = "auto",
    classes: str | Sequence[int] | None = None,
    returns: str = "all",
    progress: ProgressFn | None = None,
    on_warning: WarnFn | None = None,
    check_cuboids_file: Callable[[object, object], None] | None = None,
) -> QualityResult | MapComparison:
    """Compare ``map`` with ``reference`` cuboid by cuboid; nothing is written or printed.

    ``map``: a ``.npz`` grid, an OctoMap ``.ot``/``.bt``, a `VoxelGrid`, or a point cloud
    voxelised 0/1 at the reference's resolution (None when the reference is a cuboids file
    holding the reconstruction); ``reference``: a reference grid (``.npz``, build-reference's
    ``.ot``/``.bt``) or cuboids ``.npz``, a mesh / world folder / TLS cloud (voxelised at the map's
    resolution inside its box), a `VoxelGrid` or a `CuboidSet`. The keyword arguments are
    eval-metrics' options (``occ_thresholds`` = ``--occ-threshold``, ``reg_dists`` =
    ``--reg-dist``, ``metrics`` a comma list or names, 'all' for every metric, None for
    `mapqual.core.quality.metrics.DEFAULT_METRICS`). ``wd_solver``: ``"pot"`` (POT's
    iteration with its 1000-iteration cap, the thesis' numbers) or ``"converged"``
    (log-domain Sinkhorn to the tolerance; docs/quality.md).
    ``recentre``: ``"auto"`` (grids must carry the same stored shift and CRS; a cloud takes the
    grid's), ``"none"``, ``"X Y Z"`` or a file whose stored shift every input is moved to
    (`mapqual.formats.clouds.georef.ComparisonFrame`; docs/real-data.md).
    ``classes`` (class numbers, or a comma list ``"2,3"``) and ``returns`` (``all|first|last``)
    filter the points of a LAS/LAZ ``map`` or ``reference`` (an error when neither is one).
    ``map`` a list (or a name -> map dict) of maps: all scored on one cuboid set, returned as a
    `MapComparison` (docs/quality.md, "Several maps").
    ``progress("metrics per cuboid", done, total)`` follows the cuboids; warnings go to
    ``on_warning`` and into the result.
    """
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.base.provenance import provenance
    from mapqual.core.quality import metrics as M
    from mapqual.inputs import input_fingerprint, make_cuboids

    t0 = time.perf_counter()
    rep = Reporter(progress, on_warning)
    set_workers(workers)
    ps, ds = tuple(float(p) for p in occ_thresholds), tuple(float(d) for d in reg_dists)
    if metrics is None:
        metrics = M.DEFAULT_METRICS
    ms = M.check_metrics(metrics if isinstance(metrics, str) else ",".join(metrics))
    if wd_solver not in M.WD_SOLVERS:
        raise ConfigError(
            f"{{parameter}} must be one of {', '.join(M.WD_SOLVERS)}; got {wd_solver!r}",
            parameter="wd_solver",
        )
    columns = M.metric_columns(ms, ps, ds)
    las = _las_filters(map, reference, classes, returns)
    if isinstance(map, (list, tuple, dict)):  # several maps: one common cuboid set
        opts: dict[str, object] = {"cuboid": cuboid, "z_offset": z_offset, "crop": crop}
        opts |= {"ref_method": ref_method, "min_points": min_points, "uwd_reg_m": uwd_reg_m}
        opts |= {"wd_accelerate": wd_accelerate}
        opts |= {"wd_solver": wd_solver, "workers": workers, "recentre": recentre, "las": las}
        return _evaluate_maps(map, reference, rep, t0, ps, ds, ms, columns, opts, check_cuboids_file)
    map_path, ref_path = _path_or_none(map), _path_or_none(reference)
    if map is None and not (ref_path or "").lower().endswith(".npz") and not hasattr(reference, "rec"):
        raise ConfigError(
            "eval-metrics needs --map (or a cuboids file with the reconstruction as --reference)"
        )
    cset = make_cuboids(
        map,
        reference,
        cuboid,
        z_offset,
        crop,
        ref_method,
        min_points,
        warn=rep.warn,
        check_cuboids_file=check_cuboids_file,
        recentre=recentre,
        **las,
    )
    if cset.rec is None:
        raise ConfigError(
            f"--reference {ref_path or '<reference>'}: reference-only cuboids; "
            "give the map to compare with --map"
        )
    params = {
        "map": map_path,
        "reference": ref_path,
        "cuboid": cset.cuboid,
        "z_offset": cset.z_offset,
        "crop": crop,
        "occ_thresholds": ps,
        "reg_dists": ds,
        "metrics": ms,
        "uwd_reg_m": uwd_reg_m,
        "wd_accelerate": wd_accelerate,
        "wd_solver": wd_solver,
        "res": cset.res,
        "n": cset.n,
        "ref_method": ref_method,
        "min_points": min_points,
        "workers": workers,
        **las,  # only when filtering (a run without --classes/--returns records what it always did)
    }
    table, stats, counts, capped, occ_check = _score(
        cset, ps, ds, ms, columns, uwd_reg_m, wd_accelerate, wd_solver, rep
    )
    inputs = {
        "map": str(Path(map_path).resolve()) if map_path else None,
        "reference": str(Path(ref_path).resolve()) if ref_path else None,
        "fingerprints": {
            k: input_fingerprint(v) for k, v in (("map", map_path), ("reference", ref_path)) if v
        },
    }
    return QualityResult(
        table=cuboid_table(cset, table),
        columns=list(columns),
        summary={
            "counts": counts,
            "statistics": stats,
            "statistics_scope": "observed U_occ cuboids (l1: observed U_empty)",
            "occ_threshold_check": occ_check,
        },
        parameters=params,
        inputs=inputs,
        provenance=provenance(params, recentre=recentre, georef=cset.metadata.get("georef")),
        cuboids=cset,
        capped=capped,
        warnings=rep.warnings,
        seconds=time.perf_counter() - t0,
    )


def _concat_tables(tables: dict[str, dict]) -> dict:
    """Per-map cuboid tables as one, a ``map`` column first."""
    import numpy as np

    names = list(tables)
    first = tables[names[0]]
    out = {"map": np.concatenate([np.full(len(tables[n]["cuboid_id"]), n) for n in names])}
    out.update({k: np.concatenate([np.asarray(tables[n][k]) for n in names]) for k in first})
    return out


@dataclass
class MapComparison:
    """Several maps scored on ONE cuboid set (``evaluate`` given a list or dict of maps).

    ``names``: the maps' names (file names, made distinct; the dict's keys); ``results``:
    per name the `QualityResult` of that map on the common set (same ``cuboid_id`` rows in
    the same order for every map); ``table``: all of them stacked, a ``map`` column first;
    ``medians()``: per metric column, per map, the median over that map's observed cuboids of
    the column's scope; ``outside``: per map, the common cuboids its grid does not wholly
    cover (kept, their voxels outside it unknown).
    """

    names: list[str]
    results: dict[str, QualityResult]
    parameters: dict
    inputs: dict
    provenance: dict
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def columns(self) -> list[str]:
        return self.results[self.names[0]].columns

    @property
    def cuboids(self):
        """The common cuboid set, as compared with the first map (``results[name].cuboids`` per map)."""
        return self.results[self.names[0]].cuboids

    @property
    def outside(self) -> dict[str, int]:
        return {n: int(r.counts.get("outside_map_grid", 0)) for n, r in self.results.items()}

    @property
    def table(self) -> dict:
        return _concat_tables({n: r.table for n, r in self.results.items()})

    def medians(self) -> dict[str, dict[str, float]]:
        """``{column: {map: median}}``, side by side (NaN where no cuboid of the map counts)."""
        per = {n: r.medians() for n, r in self.results.items()}
        return {c: {n: per[n][c] for n in self.names} for c in self.columns}

    @property
    def summary(self) -> dict:
        return {
            "maps": list(self.names),
            "common_cuboids": len(self.cuboids),
            "outside_map_grid": self.outside,
            "medians": self.medians(),
            "counts": {n: r.counts for n, r in self.results.items()},
            "statistics": {n: r.statistics for n, r in self.results.items()},
            "statistics_scope": "per map: its observed U_occ cuboids (l1: observed U_empty)",
            "occ_threshold_check": {n: r.summary["occ_threshold_check"] for n, r in self.results.items()},
        }

    def to_records(self) -> np.ndarray:
        """The stacked table as a numpy record array."""
        return table_records(self.table)

    def to_pandas(self):
        """The stacked table as a `pandas.DataFrame` (needs pandas)."""
        return table_frame(self.table, "MapComparison")


def _evaluate_maps(maps, reference, rep, t0, ps, ds, ms, columns, opts, check_cuboids_file) -> MapComparison:
    """`evaluate` for a list (or a name -> map dict) of maps: `make_common_cuboids`, then
    every map's metrics on that set."""
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.base.provenance import provenance
    from mapqual.inputs import input_fingerprint, make_common_cuboids, map_names

    if isinstance(maps, dict):
        names, maps = [str(k) for k in maps], list(maps.values())
    else:
        maps = list(maps)
        names = map_names(maps)
    if not maps or any(m is None for m in maps):
        raise ConfigError(
            "{parameter}: every map to compare must be given (a path or a grid)", parameter="map"
        )
    if len(set(names)) != len(names):
        raise ConfigError(f"{{parameter}}: map names must differ; got {names}", parameter="map")
    ref_path = _path_or_none(reference)
    sets = make_common_cuboids(
        maps,
        reference,
        opts["cuboid"],
        opts["z_offset"],
        opts["crop"],
        opts["ref_method"],
        opts["min_points"],
        names=names,
        warn=rep.warn,
        check_cuboids_file=check_cuboids_file,
        recentre=opts["recentre"],
        **opts["las"],
    )
    shared = len(rep.warnings)  # the warnings about reading and tiling concern every map
    first = sets[0]
    paths = [_path_or_none(m) for m in maps]
    params = {
        "map": None,
        "maps": paths,
        "map_names": names,
        "reference": ref_path,
        "cuboid": first.cuboid,
        "z_offset": first.z_offset,
        "crop": opts["crop"],
        "occ_thresholds": ps,
        "reg_dists": ds,
        "metrics": ms,
        "uwd_reg_m": opts["uwd_reg_m"],
        "wd_accelerate": opts["wd_accelerate"],
        "wd_solver": opts["wd_solver"],
        "res": first.res,
        "n": first.n,
        "ref_method": opts["ref_method"],
        "min_points": opts["min_points"],
        "workers": opts["workers"],
        **opts["las"],
        "common_cuboids": "crop box" if opts["crop"] is not None else "union of the maps' grids",
    }
    georef = {"recentre": opts["recentre"], "georef": first.metadata.get("georef")}
    ref_abs = str(Path(ref_path).resolve()) if ref_path else None
    results = {}
    for name, path, cset in zip(names, paths, sets, strict=True):
        w0 = len(rep.warnings)
        table, stats, counts, capped, occ_check = _score(
            cset, ps, ds, ms, columns, opts["uwd_reg_m"], opts["wd_accelerate"], opts["wd_solver"], rep, name
        )
        counts["outside_map_grid"] = int(cset.metadata["common_cuboids"]["outside_this_map"])
        p_map = params | {"map": path}
        results[name] = QualityResult(
            table=cuboid_table(cset, table),
            columns=list(columns),
            summary={
                "counts": counts,
                "statistics": stats,
                "statistics_scope": "observed U_occ cuboids (l1: observed U_empty)",
                "occ_threshold_check": occ_check,
            },
            parameters=p_map,
            inputs={
                "map": str(Path(path).resolve()) if path else None,
                "reference": ref_abs,
                "fingerprints": {
                    k: input_fingerprint(v) for k, v in (("map", path), ("reference", ref_path)) if v
                },
            },
            provenance=provenance(p_map, **georef),
            cuboids=cset,
            capped=capped,
            warnings=rep.warnings[:shared] + rep.warnings[w0:],
        )
    inputs = {
        "map": None,
        "maps": {n: (str(Path(p).resolve()) if p else None) for n, p in zip(names, paths, strict=True)},
        "reference": ref_abs,
        "fingerprints": {
            "maps": {n: input_fingerprint(p) for n, p in zip(names, paths, strict=True) if p},
            "reference": input_fingerprint(ref_path) if ref_path else None,
        },
    }
    return MapComparison(
        names=names,
        results=results,
        parameters=params,
        inputs=inputs,
        provenance=provenance(params, **georef),
        warnings=rep.warnings,
        seconds=time.perf_counter() - t0,
    )
