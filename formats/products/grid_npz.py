"""The dense-grid file: ``.npz`` with the values and a JSON metadata record.

Layout (numpy ``savez_compressed``): ``values`` float32 (nx, ny, nz), NaN = unknown;
``origin_key`` int64 (3,); ``res`` float64 scalar; ``meta`` a JSON string with ``kind``,
``frame_id``, ``format`` ("mapqual-grid", version) and the producer's provenance.
Readable with plain numpy: ``np.load(path)["values"]``.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError, GridError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.files.atomic import atomic_path
from mapqual.formats.files.text_file import npz_positive_length, parse_npz_meta

FORMAT_NAME = "mapqual-grid"
FORMAT_VERSION = 1


def save_grid_npz(grid: VoxelGrid, path: str | Path) -> Path:
    path = Path(path)
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "kind": grid.kind,
        "frame_id": grid.frame_id,
        "res": grid.res,
        "origin_key": grid.origin_key.tolist(),
        **grid.metadata,
    }
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                values=grid.values.astype(np.float32),
                origin_key=grid.origin_key.astype(np.int64),
                res=np.float64(grid.res),
                meta=np.array(json.dumps(meta, default=str)),
            )
    return path


def load_grid_npz(path: str | Path) -> VoxelGrid:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"values", "origin_key", "res", "meta"} - set(z.files)
            if missing:
                raise FormatError(f"{path}: not a mapqual grid file (missing {sorted(missing)})")
            meta_text = z["meta"]
            values = z["values"]
            origin_key = z["origin_key"]
            res = z["res"]
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as err:
        raise FormatError(f"{path}: corrupt or truncated grid file ({err})") from err
    meta = parse_npz_meta(path, meta_text, "grid metadata")
    if meta.get("format") != FORMAT_NAME:
        raise FormatError(f"{path}: not a mapqual grid file (format={meta.get('format')!r})")
    kind = meta.pop("kind", "probability")
    frame = meta.pop("frame_id", "map")
    if not isinstance(kind, str):
        raise FormatError(f"{path}: grid kind must be a string; got {kind!r}")
    values = _check_values(path, values)
    origin_key = _check_origin_key(path, origin_key, values.shape)
    res = npz_positive_length(path, res, "grid 'res'", "grid resolution")
    if kind in ("probability", "binary"):
        _check_unit_range(path, kind, values)
    for k in ("format", "format_version", "res", "origin_key"):
        meta.pop(k, None)
    try:
        return VoxelGrid(values, res, origin_key, kind=kind, frame_id=str(frame), metadata=meta)
    except (GridError, ConfigError) as err:  # VoxelGrid's own validation (kind, res, shape)
        raise FormatError(f"{path}: {err}") from err


def _check_values(path: Path, values: np.ndarray) -> np.ndarray:
    if values.dtype.kind not in "biuf":
        raise FormatError(f"{path}: grid 'values' must be a numeric array; got dtype {values.dtype}")
    if values.ndim != 3:
        raise FormatError(f"{path}: grid values must be 3D (nx, ny, nz); got shape {values.shape}")
    return values


def _check_origin_key(path: Path, origin_key: np.ndarray, shape: tuple) -> np.ndarray:
    """Three integer OctoMap keys, the whole block inside OctoMap's 16-bit key range."""
    if origin_key.shape != (3,) or origin_key.dtype.kind not in "iuf":
        raise FormatError(
            f"{path}: grid 'origin_key' must be 3 integer OctoMap keys; got an array of dtype "
            f"{origin_key.dtype} and shape {origin_key.shape}"
        )
    if origin_key.dtype.kind == "f":
        if not np.all(np.isfinite(origin_key)) or np.any(origin_key != np.round(origin_key)):
            raise FormatError(
                f"{path}: grid 'origin_key' must be 3 integer OctoMap keys; got {origin_key.tolist()}"
            )
    key = origin_key.astype(np.int64)
    hi = key + np.asarray(shape, dtype=np.int64)
    if np.any(key < 0) or np.any(hi > 2 * KEY_OFFSET):
        raise FormatError(
            f"{path}: voxel keys outside OctoMap's key range: origin_key {key.tolist()} + shape "
            f"{list(shape)} must lie within keys 0..{2 * KEY_OFFSET - 1} (±{KEY_OFFSET} voxels around the "
            "origin)"
        )
    return key


def _check_unit_range(path: Path, kind: str, values: np.ndarray) -> None:
    """Probability and binary grids hold values in [0, 1] or NaN (unknown), binary ones only
    0 and 1: anything else (negative, > 1, ±inf, 0.3 in a binary grid) means a wrong or
    damaged file."""
    v = np.asarray(values)
    if v.dtype.kind != "f" or not v.size:
        return
    with np.errstate(invalid="ignore"):
        bad = (v < 0) | (v > 1)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise FormatError(
            f"{path}: {int(bad.sum())} voxel value(s) outside [0, 1] in a {kind} grid (first "
            f"{float(v[idx])!r} at index {idx}); values must be probabilities (NaN = unknown)"
        )
    if kind == "binary":
        frac = (v != 0) & (v != 1) & ~np.isnan(v)
        if frac.any():
            idx = tuple(int(i) for i in np.argwhere(frac)[0])
            raise FormatError(
                f"{path}: {int(frac.sum())} voxel value(s) neither 0 nor 1 in a binary grid (first "
                f"{float(v[idx])!r} at index {idx}); save it as kind 'probability' if it holds probabilities"
            )
