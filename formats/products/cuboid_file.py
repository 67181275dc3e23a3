"""The cuboids file (``.npz``): a `CuboidSet` with its provenance, written atomically.

`extract-cuboids` writes it, `eval-metrics`, `show-cuboid`, `degrade-study` and `info`
read it. The arrays are plain numpy (``np.load``); the checks on reading refuse an edited or
damaged file instead of giving wrong metrics without a word.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, GridError
from mapqual.core.quality.cuboids import CuboidSet, observed_mask

CUBOIDS_FORMAT = "mapqual-cuboids"
CUBOIDS_FORMAT_VERSION = 1


def save_cuboids(cset: CuboidSet, path, parameters: dict | None = None) -> Path:
    """Write a cuboid set as ``.npz`` (atomically), with provenance.

    Arrays (plain numpy, ``np.load(path)``): ``gt`` uint8 (K, n, n, n) 0/1; ``rec`` float32
    (K, n, n, n) probabilities, unknown = 0.5 (absent for reference-only sets); ``index``
    int64 (K, 3); ``cuboid_id`` int64 (K,); ``min_corner`` float64 (K, 3) metres; ``occ``
    bool (K,) (U_occ); ``observed`` bool (K,); ``res``, ``cuboid``, ``z_offset`` scalars;
    ``meta`` a JSON string (format, frame_id, sources, provenance).
    """
    import json

    from mapqual.core.base.provenance import provenance
    from mapqual.formats.files.atomic import atomic_path

    path = Path(path)
    meta = {
        "format": CUBOIDS_FORMAT,
        "format_version": CUBOIDS_FORMAT_VERSION,
        "frame_id": cset.frame_id,
        "n": cset.n,
        "count": len(cset),
        "reference_only": cset.rec is None,
        "metadata": cset.metadata,
        "provenance": provenance(parameters or {}),
    }
    arrays = {
        "gt": (cset.gt > 0.5).astype(np.uint8),
        "index": cset.index,
        "cuboid_id": cset.ids,
        "min_corner": cset.min_corner,
        "occ": cset.occ,
        "observed": cset.observed,
        "res": np.float64(cset.res),
        "cuboid": np.float64(cset.cuboid),
        "z_offset": np.float64(cset.z_offset),
        "meta": np.array(json.dumps(meta, default=str)),
    }
    if cset.rec is not None:
        arrays["rec"] = cset.rec.astype(np.float32)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return path


def is_cuboids_file(path) -> bool:
    """True if ``path`` is an ``.npz`` written by `save_cuboids` (cheap: reads ``meta`` only)."""
    from mapqual.formats.files.text_file import npz_format

    return npz_format(path) == CUBOIDS_FORMAT


def load_cuboids(path) -> CuboidSet:
    """Read a file written by `save_cuboids`; FormatError if it is not one or is damaged."""
    import zipfile

    from mapqual.core.base.errors import FormatError
    from mapqual.formats.files.text_file import npz_positive_length, parse_npz_meta

    path = Path(path)
    need = {"gt", "index", "occ", "observed", "res", "cuboid", "z_offset", "meta"}
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = need - set(z.files)
            if missing:
                raise FormatError(f"{path}: not a mapqual cuboids file (missing {sorted(missing)})")
            meta = parse_npz_meta(path, z["meta"], "cuboids file")
            if meta.get("format") != CUBOIDS_FORMAT:
                raise FormatError(f"{path}: not a mapqual cuboids file (format={meta.get('format')!r})")
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as err:
        raise FormatError(f"{path}: corrupt or truncated cuboids file ({err})") from err
    gt = data["gt"]
    rec = data.get("rec")
    if gt.ndim != 4 or (rec is not None and rec.shape != gt.shape) or data["index"].shape != (len(gt), 3):
        raise FormatError(f"{path}: inconsistent cuboid arrays (gt {gt.shape}, index {data['index'].shape})")
    if rec is not None and rec.size:
        r = np.asarray(rec, dtype=np.float32)
        bad = ~((r >= 0) & (r <= 1))  # NaN too: unknown is stored as 0.5 in cuboids files
        if bad.any():
            c = int(np.argwhere(bad)[0][0])
            raise FormatError(
                f"{path}: {int(bad.sum())} rec value(s) NaN or outside [0, 1] (first in cuboid {c}); "
                "rec holds occupancy probabilities, unknown = 0.5"
            )
    md = meta.get("metadata") or {}
    if not isinstance(md, dict):
        raise FormatError(
            f"{path}: cuboids file 'meta' field 'metadata' must be a JSON object; got a {type(md).__name__}"
        )
    md = {**md, "loaded_from": str(path)}
    md["provenance"] = meta.get("provenance")
    try:
        cs = CuboidSet(
            gt,
            rec,
            data["index"],
            npz_positive_length(path, data["res"], "res", "the voxel size res"),
            npz_positive_length(path, data["cuboid"], "cuboid", "the cuboid edge"),
            float(data["z_offset"]),
            meta.get("frame_id", "map"),
            data["occ"],
            data["observed"],
            md,
        )
    except (GridError, ConfigError, ValueError, TypeError) as err:  # CuboidSet's checks; misshaped arrays
        raise FormatError(f"{path}: {err}") from err
    _check_consistent(path, cs, data.get("min_corner"))
    return cs


def _check_consistent(path: Path, cs: CuboidSet, min_corner) -> None:
    """The flags and corners a cuboids file stores are what its arrays say (FormatError
    otherwise: an edited or damaged file would give wrong metrics without a word)."""
    from mapqual.core.base.errors import FormatError

    if len(np.unique(cs.ids)) != len(cs):
        raise FormatError(f"{path}: the same cuboid index appears more than once")
    k = len(cs)
    checks = [
        ("occ", cs.occ, (cs.gt.reshape(k, -1) > 0).any(axis=1), "its gt arrays (U_occ: some occupied voxel)")
    ]
    if cs.rec is not None:
        checks.append(("observed", cs.observed, observed_mask(cs.rec), "its rec arrays (the observed test)"))
    for name, stored, derived, what in checks:
        off = np.flatnonzero(stored != derived)
        if off.size:
            raise FormatError(
                f"{path}: the '{name}' flags of {off.size} cuboid(s) (first {int(off[0])}) disagree with "
                f"{what}; edited or damaged file"
            )
    if min_corner is not None:
        mc = np.asarray(min_corner, dtype=np.float64)
        if mc.shape != (k, 3) or not np.allclose(
            mc, cs.min_corner, rtol=0.0, atol=1e-6 * max(1.0, cs.cuboid)
        ):
            raise FormatError(
                f"{path}: 'min_corner' disagrees with 'index' × cuboid {cs.cuboid:g} m (+ z offset "
                f"{cs.z_offset:g} m); edited or damaged file"
            )
