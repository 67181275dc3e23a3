"""Viewpoint-statistics files: the grid (``.npz``) and the per-cell table (CSV / Parquet).

Grid file (numpy ``savez_compressed``, readable with plain numpy):
``n_obs`` int32, ``n_hits`` int32, ``r_min`` float64 (+inf = never observed), ``r_sum``,
``r_max`` float64, ``sum_u`` float64 (…, 3), ``sector_mask`` uint64 — all (nx, ny, nz) — plus
``origin_cell`` int64 (3,), ``cuboid`` float64 and ``meta`` (JSON: ``format``
"mapqual-stats", version, sectors, max_range, z_offset, frame_id, scans, provenance). The
raw accumulators are stored so a grid can be reloaded and updated further.

Per-cell table (one row per observed cell; `formats.study_table` layout, the CSV's first
line a ``# mapqual: {json}`` provenance comment): ``cuboid_id`` (the flat cuboid id of
`mapqual.core.cuboids.cuboid_flat_id`), ``ix, iy, iz`` (global cell indices, the cuboid
grid's), ``x, y, z`` (min corner, m), ``n_obs, r_min, n_omega, sigma_theta, n_hits, r_mean,
r_max``. It joins with eval-metrics' ``cuboids.csv`` on ``cuboid_id`` (or ``ix, iy, iz``).
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from mapqual.core.errors import FormatError
from mapqual.core.stats_grid import StatsGrid
from mapqual.formats.atomic import atomic_path
from mapqual.formats.study_table import (
    parquet_available,
    read_table_csv,
    read_table_parquet,
    write_table_csv,
    write_table_parquet,
)

FORMAT_NAME = "mapqual-stats"
FORMAT_VERSION = 1
_ARRAYS = ("n_obs", "n_hits", "r_min", "r_sum", "r_max", "sum_u", "sector_mask")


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
    arrays = {name: np.ascontiguousarray(getattr(grid, name)) for name in _ARRAYS}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, origin_cell=grid.origin_cell, cuboid=np.float64(grid.cuboid),
                                meta=np.array(json.dumps(meta, default=str)), **arrays)
    return path


def load_stats_npz(path: str | Path) -> StatsGrid:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"meta", "origin_cell", "cuboid", *_ARRAYS} - set(z.files)
            if missing:
                raise FormatError(f"{path}: not a mapqual stats file (missing {sorted(missing)})")
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in _ARRAYS}
            origin_cell, cuboid = z["origin_cell"], float(z["cuboid"])
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, json.JSONDecodeError) as err:
        raise FormatError(f"{path}: corrupt or truncated stats file ({err})") from err
    if meta.get("format") != FORMAT_NAME:
        raise FormatError(f"{path}: not a mapqual stats file (format={meta.get('format')!r})")
    shape = arrays["n_obs"].shape
    bad = [k for k, v in arrays.items() if v.shape[:3] != shape or (k == "sum_u") != (v.ndim == 4)]
    if len(shape) != 3 or bad:
        raise FormatError(f"{path}: inconsistent array shapes in {bad or ['n_obs']}")
    md = dict(meta.get("metadata", {}))
    md["provenance"] = meta.get("provenance", {})
    return StatsGrid.from_arrays(
        cuboid, origin_cell, **arrays, sectors=int(meta["sectors"]), max_range=float(meta["max_range"]),
        z_offset=float(meta.get("z_offset", 0.0)), frame_id=str(meta.get("frame_id", "map")),
        scans=int(meta.get("scans", 0)), metadata=md,
    )


def write_stats_table(grid: StatsGrid, path: str | Path, provenance: dict | None = None,
                      parquet: bool | None = None) -> list[Path]:
    """Per-cell table as CSV at ``path`` and, when pyarrow is present, Parquet beside it."""
    path = Path(path)
    table = grid.to_table()
    meta = {"format": "mapqual-stats-table", "cuboid": grid.cuboid, "sectors": grid.sectors,
            "z_offset": grid.z_offset, "provenance": provenance or {}}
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


def read_table(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Any mapqual result table (CSV or Parquet) as typed numpy columns, and its metadata."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: table not found")
    if path.suffix.lower() == ".parquet":
        return read_table_parquet(path)
    cols, meta = read_table_csv(path)
    return {k: _convert(v) for k, v in cols.items()}, meta
