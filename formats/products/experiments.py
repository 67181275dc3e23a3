"""Experiments: a viewpoint-statistics grid paired with the eval-metrics result of the same run.

``test-indicators``, ``train-predictor`` and ``predict-quality`` read their experiments
here: the pairs (``--stats``/``--metrics`` given in order, or the lines of a ``--pairs``
file), the settings that make two stats grids comparable (`SETTING_NAMES`), and the joined
per-cuboid dataset (`load_experiments`, via `mapqual.core.stats.dataset.join_experiment`).
"""

from __future__ import annotations

from pathlib import Path


def experiment_pairs(stats_paths, metrics_paths, pairs_file, worlds) -> list[tuple[Path, Path, str]]:
    """(stats, metrics, world) per experiment: the ``--stats``/``--metrics`` pairs given in
    order, then the lines of the ``--pairs`` file (paths relative to that file)."""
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


def metrics_param(meta: dict, keys=("cuboid", "RES", "cuboid_size")) -> float | None:
    """A number the metrics table's metadata records (its own, its parameters, its provenance's)."""
    prov = meta["provenance"] if isinstance(meta.get("provenance"), dict) else {}
    for d in (meta, meta.get("parameters", {}), prov.get("parameters", {})):
        if isinstance(d, dict):
            for k in keys:
                if isinstance(d.get(k), (int, float)) and not isinstance(d.get(k), bool):
                    return float(d[k])
    return None


def unique_name(s_path: Path, names: set) -> str:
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

    tables: list = []
    info: list = []
    names: set[str] = set()
    first = None
    for s_path, m_path, world in experiment_pairs(stats_paths, metrics_paths, pairs_file, worlds):
        stats_cols, settings = stats_table_settings(s_path)
        cuboid, z_off = settings["cuboid"], settings["z_offset"]
        if first is None:
            first = (s_path, settings)
        else:
            check_same_settings(first[1], settings, str(first[0]), str(s_path))
        m_file = metrics_table_path(m_path)
        m_cols, m_meta = read_table(m_file)
        mc = metrics_param(m_meta)
        if mc is not None and abs(mc - cuboid) > 1e-9:
            raise StatsError(
                f"{m_file}: cuboids of {mc} m but {s_path} has cells of {cuboid} m; use the same --cuboid"
            )
        mz = metrics_param(m_meta, ("z_offset",))
        if mz is not None and abs(mz - z_off) > 1e-9:
            raise StatsError(
                f"{m_file}: cuboids tiled from z = {mz:g} m but {s_path} has cells from z = {z_off:g} m; "
                "use the same --z-offset for stats and eval-metrics"
            )
        name = unique_name(s_path, names)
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


def filter_layer(data: dict, z_layer: float | None) -> dict:
    """The rows of a joined dataset whose cuboid min corner is at height ``z_layer`` (None: all)."""
    import numpy as np

    from mapqual.core.base.errors import StatsError

    if z_layer is None:
        return data
    keep = np.isclose(data["z"], z_layer, atol=1e-6)
    if not keep.any():
        raise StatsError(
            f"--z-layer {z_layer!r}: no cuboid at that height; layers: "
            f"{sorted(set(np.round(data['z'], 6).tolist()))}"
        )
    return {k: v[keep] for k, v in data.items()}
