"""The dense-grid file: ``.npz`` with the values and a JSON metadata record.

Layout (numpy ``savez_compressed``): ``values`` float32 (nx, ny, nz), NaN = unknown;
``origin_key`` int64 (3,); ``res`` float64 scalar; ``meta`` a JSON string with ``kind``,
``frame_id``, ``format`` ("mapqual-grid", version) and the producer's provenance.
Readable with plain numpy: ``np.load(path)["values"]``.

The sparse layout (``build-map --sparse``) stores only the known voxels: ``keys`` int32
(M, 3) OctoMap keys sorted by (x, y, z), ``values`` float32 (M,) as the dense form stores
them, ``res`` and the same ``meta`` record with ``"layout": "sparse"``. `load_grid_npz` reads
either; a sparse file becomes a dense grid over its keys' box, refused with one line when that
box would not fit in the memory left (docs/formats.md).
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
                values=grid.values.astype(np.float32, copy=False),
                origin_key=grid.origin_key.astype(np.int64),
                res=np.float64(grid.res),
                meta=np.array(json.dumps(meta, default=str)),
            )
    return path


def save_sparse_grid_npz(
    keys: np.ndarray,
    values: np.ndarray,
    res: float,
    path: str | Path,
    kind: str = "logodds",
    frame_id: str = "map",
    metadata: dict | None = None,
) -> Path:
    """Write known voxels (``keys`` (M, 3) OctoMap keys, ``values`` (M,)) as a sparse grid file,
    atomically; ``metadata`` (e.g. the provenance) goes into the ``meta`` record."""
    path = Path(path)
    keys = np.asarray(keys, np.int64).reshape(-1, 3)
    values = np.asarray(values, np.float32).reshape(-1)
    # sorted by (x, y, z) and stored column by column: runs of equal x and y, steps of 1 in z,
    # compress to less than the dense grid's NaN runs (a third of the unsorted size)
    order = np.argsort((keys[:, 0] << 32) | (keys[:, 1] << 16) | keys[:, 2])
    keys, values = np.asfortranarray(keys[order].astype(np.int32)), values[order]
    meta = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "layout": "sparse",
        "kind": kind,
        "frame_id": frame_id,
        "res": float(res),
        **(metadata or {}),
    }
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                keys=keys,
                values=values,
                res=np.float64(res),
                meta=np.array(json.dumps(meta, default=str)),
            )
    return path


def is_sparse_grid(path: str | Path) -> bool:
    """Whether ``path`` is a grid file in the sparse layout (``keys`` + ``values``)."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            return "keys" in z.files and "origin_key" not in z.files
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return False


def dense_bytes(key_min, key_max) -> int:
    """Bytes of the float32 dense grid over keys [key_min, key_max)."""
    shape = np.maximum(np.asarray(key_max, np.int64) - np.asarray(key_min, np.int64), 0)
    return int(np.prod(shape, dtype=np.float64)) * 4


def _densify(path: Path, keys: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A sparse file's voxels as (dense values NaN = unknown, origin key)."""
    from mapqual.core.mapping.block_store import _available_bytes

    if keys.ndim != 2 or keys.shape[1:] != (3,) or keys.dtype.kind not in "iu":
        raise FormatError(
            f"{path}: sparse grid 'keys' must be (M, 3) integers; got {keys.dtype} {keys.shape}"
        )
    if values.shape != (keys.shape[0],) or values.dtype.kind != "f":
        raise FormatError(
            f"{path}: sparse grid 'values' must be {keys.shape[0]} floats, one per key; got "
            f"{values.dtype} {values.shape}"
        )
    k = keys.astype(np.int64)
    if not len(k):
        return np.full((0, 0, 0), np.nan, np.float32), np.full(3, KEY_OFFSET, np.int64)
    if np.any(k < 0) or np.any(k >= 2 * KEY_OFFSET):
        raise FormatError(f"{path}: sparse grid keys outside OctoMap's key range 0..{2 * KEY_OFFSET - 1}")
    lo, hi = k.min(axis=0), k.max(axis=0) + 1
    need, avail = dense_bytes(lo, hi), _available_bytes()
    if avail is not None and need > avail:
        raise FormatError(
            f"{path}: the sparse map's dense grid over its keys' box {(hi - lo).tolist()} needs "
            f"{need / 1e9:.1f} GB and {avail / 1e9:.1f} GB are available; crop it first "
            "(mapqual convert IN OUT.ot --bbox ...) or use a coarser --res"
        )
    out = np.full(tuple(int(v) for v in hi - lo), np.nan, np.float32)
    idx = k - lo
    out[idx[:, 0], idx[:, 1], idx[:, 2]] = values
    return out, lo


def load_grid_npz(path: str | Path) -> VoxelGrid:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            sparse = "keys" in z.files and "origin_key" not in z.files
            need = {"keys", "values", "res", "meta"} if sparse else {"values", "origin_key", "res", "meta"}
            missing = need - set(z.files)
            if missing:
                raise FormatError(f"{path}: not a mapqual grid file (missing {sorted(missing)})")
            meta_text = z["meta"]
            values = z["values"]
            origin_key = z["keys"] if sparse else z["origin_key"]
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
    if sparse != (meta.get("layout") == "sparse"):
        raise FormatError(f"{path}: grid arrays do not match its layout {meta.get('layout', 'dense')!r}")
    if sparse:
        values, origin_key = _densify(path, origin_key, values)
    values = _check_values(path, values)
    origin_key = _check_origin_key(path, origin_key, values.shape)
    res = npz_positive_length(path, res, "grid 'res'", "grid resolution")
    if kind in ("probability", "binary"):
        _check_unit_range(path, kind, values)
    for k in ("format", "format_version", "res", "origin_key", "layout"):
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
