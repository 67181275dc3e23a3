"""Viewpoint-statistics files: the grid (``.npz``) and the per-cell table (CSV / Parquet).

Grid file (numpy ``savez_compressed``, readable with plain numpy):
``n_obs`` int32, ``n_hits`` int32, ``r_min`` float64 (+inf = never observed), ``r_sum``,
``r_max`` float64, ``sum_u`` float64 (…, 3), ``sector_mask`` uint64 — all (nx, ny, nz) — plus
``origin_cell`` int64 (3,), ``cuboid`` float64 and ``meta`` (JSON: ``format``
"mapqual-stats", version, sectors, max_range, z_offset, frame_id, scans, provenance). The
raw accumulators are stored so a grid can be reloaded and updated further.

Per-cell table (one row per observed cell; `formats.study_table` layout: the CSV starts
with its header row, the settings and provenance in ``STATS.csv.json``): ``cuboid_id`` (the
flat cuboid id of `mapqual.core.quality.cuboids.cuboid_flat_id`), ``ix, iy, iz`` (global cell
indices, the cuboid grid's), ``x, y, z`` (min corner, m), ``n_obs, r_min, n_omega,
sigma_theta, n_hits, r_mean, r_max``. It joins with eval-metrics' ``cuboids.csv`` on
``cuboid_id`` (or ``ix, iy, iz``).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError, GridError, StatsError
from mapqual.core.stats.grid import StatsGrid
from mapqual.formats.files.atomic import atomic_path
from mapqual.formats.files.text_file import npz_positive_length, parse_npz_meta
from mapqual.formats.products.study_table import (
    parquet_available,
    read_table_csv,
    read_table_parquet,
    write_table_csv,
    write_table_parquet,
)

FORMAT_NAME = "mapqual-stats"
FORMAT_VERSION = 1
_ARRAYS = ("n_obs", "n_hits", "r_min", "r_sum", "r_max", "sum_u", "sector_mask")


def _check_stat_arrays(path: Path, arrays: dict) -> None:
    """The accumulators of a stats file hold what a scan can leave (FormatError otherwise)."""
    n_obs = np.asarray(arrays["n_obs"], dtype=np.float64)
    seen = n_obs > 0
    problems = []
    for name in ("n_obs", "n_hits"):
        v = np.asarray(arrays[name], dtype=np.float64)
        if (~np.isfinite(v) | (v < 0) | (v != np.round(v))).any():
            problems.append(f"{name} must hold whole numbers >= 0")
    for name in ("r_min", "r_sum", "r_max"):
        v = np.asarray(arrays[name], dtype=np.float64)[seen]
        if (~np.isfinite(v) | (v < 0)).any():
            problems.append(f"{name} must be finite and >= 0 in observed cells")
    u = np.linalg.norm(np.asarray(arrays["sum_u"], dtype=np.float64), axis=-1)
    if (~np.isfinite(u) | (u > n_obs * (1 + 1e-6) + 1e-6)).any():
        problems.append("|sum_u| must not exceed n_obs (a sum of unit vectors)")
    if problems:
        raise FormatError(
            f"{path}: impossible statistics ({'; '.join(problems)}); a damaged or edited stats file"
        )


def save_stats_npz(grid: StatsGrid, path: str | Path, provenance: dict | None = None) -> Path:
    path = Path(path)
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "cuboid": grid.cuboid,
        "sectors": grid.sectors,
        "max_range": grid.max_range,
        "z_offset": grid.z_offset,
        "frame_id": grid.frame_id,
        "scans": grid.scans,
        "metadata": grid.metadata,
        "provenance": provenance or {},
    }
    arrays: dict = {name: np.ascontiguousarray(getattr(grid, name)) for name in _ARRAYS}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                origin_cell=grid.origin_cell,
                cuboid=np.float64(grid.cuboid),
                meta=np.array(json.dumps(meta, default=str)),
                **arrays,
            )
    return path


def load_stats_npz(path: str | Path) -> StatsGrid:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"meta", "origin_cell", "cuboid", *_ARRAYS} - set(z.files)
            if missing:
                raise FormatError(f"{path}: not a mapqual stats file (missing {sorted(missing)})")
            meta_text = z["meta"]
            arrays = {k: z[k] for k in _ARRAYS}
            origin_cell, cuboid = z["origin_cell"], z["cuboid"]
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, json.JSONDecodeError) as err:
        raise FormatError(f"{path}: corrupt or truncated stats file ({err})") from err
    meta = parse_npz_meta(path, meta_text, "stats metadata")
    if meta.get("format") != FORMAT_NAME:
        raise FormatError(f"{path}: not a mapqual stats file (format={meta.get('format')!r})")
    not_numeric = [k for k, v in arrays.items() if v.dtype.kind not in "biuf"]
    if not_numeric:
        raise FormatError(
            f"{path}: non-numeric arrays {not_numeric} (dtypes {[str(arrays[k].dtype) for k in not_numeric]})"
        )
    shape = arrays["n_obs"].shape
    bad = [k for k, v in arrays.items() if v.shape[:3] != shape or (k == "sum_u") != (v.ndim == 4)]
    if arrays["sum_u"].ndim == 4 and arrays["sum_u"].shape[3] != 3 and "sum_u" not in bad:
        bad.append("sum_u")
    if len(shape) != 3 or bad:
        raise FormatError(f"{path}: inconsistent array shapes in {bad or ['n_obs']}")
    seen = arrays["n_obs"] > 0
    for k, v in arrays.items():  # observed cells carry finite statistics (r_min, r_sum, ... of real rays)
        vals = v[seen]
        if vals.dtype.kind == "f" and not np.isfinite(vals).all():
            raise FormatError(
                f"{path}: {int((~np.isfinite(vals)).any(axis=tuple(range(1, vals.ndim))).sum())} observed "
                f"cell(s) with a non-finite '{k}' (damaged file?)"
            )
    if origin_cell.shape != (3,) or origin_cell.dtype.kind not in "iu":
        raise FormatError(
            f"{path}: 'origin_cell' must be 3 integer cell indices; got an array of dtype "
            f"{origin_cell.dtype} and shape {origin_cell.shape}"
        )
    cub = npz_positive_length(path, cuboid, "'cuboid'")
    try:
        sectors = meta["sectors"]
        max_range = float(meta["max_range"])
        z_offset = float(meta.get("z_offset", 0.0))
        scans = meta.get("scans", 0)
        md = meta.get("metadata", {})
        md = dict(md if isinstance(md, dict) else {})
    except KeyError as err:
        raise FormatError(f"{path}: stats metadata lacks {err.args[0]!r}") from err
    except (TypeError, ValueError) as err:
        raise FormatError(f"{path}: bad value in the stats metadata ({err})") from err
    sectors = _int_field(path, "sectors", sectors, 1, 64)
    scans = _int_field(path, "scans", scans, 0, None)
    if not np.isfinite(max_range) or max_range <= 0:
        raise FormatError(
            f"{path}: stats metadata 'max_range' must be a positive finite length in metres; got "
            f"{max_range!r}"
        )
    if not np.isfinite(z_offset):
        raise FormatError(f"{path}: stats metadata 'z_offset' must be finite; got {z_offset!r}")
    md["provenance"] = meta.get("provenance", {})
    _check_stat_arrays(path, arrays)
    try:
        return StatsGrid.from_arrays(
            cub,
            origin_cell,
            **arrays,
            sectors=sectors,
            max_range=max_range,
            z_offset=z_offset,
            frame_id=str(meta.get("frame_id", "map")),
            scans=scans,
            metadata=md,
        )
    except (StatsError, GridError, ConfigError) as err:  # StatsGrid's own validation
        raise FormatError(f"{path}: {err}") from err


def _int_field(path: Path, name: str, value, lo: int, hi: int | None) -> int:
    """An integer metadata field (also written as "5" or 5.0 by older producers) within [lo, hi]."""
    try:
        if isinstance(value, bool):
            raise ValueError
        n = int(value)
        if isinstance(value, float) and n != value:
            raise ValueError
    except (TypeError, ValueError):
        n = None
    if n is None or n < lo or (hi is not None and n > hi):
        want = f"an integer in [{lo}, {hi}]" if hi is not None else f"an integer >= {lo}"
        raise FormatError(f"{path}: stats metadata {name!r} must be {want}; got {value!r}")
    return n


def write_stats_table(
    grid: StatsGrid, path: str | Path, provenance: dict | None = None, parquet: bool | None = None
) -> list[Path]:
    """Per-cell table as CSV at ``path`` and, when pyarrow is present, Parquet beside it."""
    path = Path(path)
    table = grid.to_table()
    meta = {
        "format": "mapqual-stats-table",
        "cuboid": grid.cuboid,
        "sectors": grid.sectors,
        "max_range": grid.max_range,
        "z_offset": grid.z_offset,
        "provenance": provenance or {},
    }
    out = [write_table_csv(table, path, meta)]
    if parquet is None:
        parquet = parquet_available()
    if parquet:
        out.append(write_table_parquet(table, path.with_suffix(".parquet"), meta))
    return out


def _convert(values: list[str]) -> np.ndarray:
    """A CSV column as numbers when every field parses (empty = NaN), booleans, else strings."""
    low = {v.strip().lower() for v in values}
    if low and low <= {"true", "false", "1", "0"} and low & {"true", "false"}:
        return np.array([v.strip().lower() in ("true", "1") for v in values])
    try:
        return np.array([float(v) if v.strip() != "" else np.nan for v in values], dtype=np.float64)
    except ValueError:
        return np.array(values, dtype=str)


_STAT_RANGES = {  # column: (lowest, highest, whole numbers) of a statistic in a stats table
    "n_obs": (1, None, True),
    "r_min": (0.0, None, False),
    "n_omega": (0, 64, True),
    "sigma_theta": (0.0, 1.0, False),
    "n_hits": (0, None, True),
    "r_mean": (0.0, None, False),
    "r_max": (0.0, None, False),
}


def check_stat_columns(path: str | Path, cols: dict) -> None:
    """FormatError naming the file, column and first bad row when a statistic of a stats
    table is missing a value (NaN, empty), or lies outside what the statistic can be
    (n_obs ≥ 1 in an observed cell, σ_θ in [0, 1], counts whole numbers, distances ≥ 0)."""
    for name, (lo, hi, whole) in _STAT_RANGES.items():
        if name not in cols:
            continue
        try:
            v = np.asarray(cols[name], dtype=np.float64)
        except (TypeError, ValueError):
            raise FormatError(f"{path}: column {name!r} holds values that are not numbers") from None
        bad = ~np.isfinite(v)
        with np.errstate(invalid="ignore"):
            bad |= v < lo
            if hi is not None:
                bad |= v > hi
            if whole:
                bad |= v != np.round(v)
        if bad.any():
            r = int(np.flatnonzero(bad)[0])
            allowed = (f"[{lo:g}, {hi:g}]" if hi is not None else f">= {lo:g}") + (
                ", whole numbers" if whole else ""
            )
            raise FormatError(
                f"{path}: {int(bad.sum())} value(s) of {name!r} missing or not {allowed} (first "
                f"row {r + 1}: {float(v[r])!r}); a damaged or edited stats table"
            )


def read_table(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Any mapqual result table (CSV or Parquet) as typed numpy columns, and its metadata."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: table not found")
    if path.suffix.lower() == ".parquet":
        return read_table_parquet(path)
    cols, meta = read_table_csv(path)
    return {k: _convert(v) for k, v in cols.items()}, meta
