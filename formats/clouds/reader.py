"""Point-cloud files and total-station / TLS exports: one API over every format.

``read_cloud(path)`` returns a list of `Station` (one per scan the file holds): points in
the file's common frame (float64), per-point fields, the station's 4x4 sensor pose and a
name. Non-finite points (and PTX no-return points) are dropped and counted in
``Station.dropped``. Formats, chosen from the suffix (``format=`` overrides):

======================  =================================================  ==========
suffix                  what                                               stations
======================  =================================================  ==========
``.pcd``                PCL, ascii / binary / binary_compressed (LZF)      1 (pose = VIEWPOINT)
``.ply``                ascii / binary little / big endian, any properties 1
``.las`` ``.laz``       ASPRS LAS via laspy (LAZ via lazrs), scaled        1
``.e57``                ASTM E57 via pye57, each scan with its pose        many
``.pts``                Leica PTS: count line + ``x y z [i] [r g b]``      one per block
``.ptx``                Leica PTX: per-scan header + transform             many
``.xyz`` ``.txt`` ...   whitespace/comma separated columns                 1
``.bin``                KITTI velodyne float32 ``x y z intensity``         1
======================  =================================================  ==========

Field names are normalised across formats: ``intensity``, ``red``, ``green``, ``blue``
(uint8 or uint16 as stored), other names as the file spells them.

Writers (``write_cloud`` / ``write_stations``) are atomic and embed provenance: a PCD/PLY
comment, a LAS VLR, an E57 extension string, a ``#`` comment line in XYZ/TXT, and a sidecar
``<file>.json`` for PTS, PTX and KITTI ``.bin`` (those formats have no comment syntax) and for
CSV (which starts with its header row, so other tools read it as it is).
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.formats.clouds.cloud_formats import CLOUD_FORMATS, CLOUD_SUFFIX_FORMATS, CLOUD_SUFFIXES
from mapqual.formats.clouds.station import (  # noqa: F401  (re-exported: the readers' shared types)
    Station,
    lossless_float_dtype,
    make_station,
    merge_stations,
    provenance_line,
    read_kitti_bin,
    write_kitti_bin,
    write_sidecar,
)

# suffix -> format name; format name -> its row (suffixes, reader, writer), in cloud_formats.py
_SUFFIXES = CLOUD_SUFFIX_FORMATS
_FORMATS = CLOUD_FORMATS


def cloud_format(path: str | Path, format: str | None = None) -> str:
    """The format name of a cloud file (from ``format`` or the suffix)."""
    if format is not None:
        fmt = format.lower().lstrip(".")
        fmt = _SUFFIXES.get("." + fmt, fmt)
        if fmt not in _FORMATS:
            raise FormatError(
                f"{path}: unknown point-cloud format {format!r}; expected one of {sorted(_FORMATS)}"
            )
        return fmt
    suffix = Path(path).suffix.lower()
    if suffix not in _SUFFIXES:
        raise FormatError(
            f"{path}: unknown point-cloud file type {suffix!r}; expected one of {', '.join(CLOUD_SUFFIXES)}"
        )
    return _SUFFIXES[suffix]


def _function(fmt: str, which: int):
    spec = (_FORMATS[fmt].reader, _FORMATS[fmt].writer)[which]
    if spec is None:
        raise FormatError(f"writing {fmt} files is not supported")
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def read_cloud(
    path: str | Path, format: str | None = None, classes=None, returns: str = "all"
) -> list[Station]:
    """Read every station of a point-cloud file (points in the file's common frame).

    ``classes`` (LAS class numbers) and ``returns`` (``all|first|last``) filter LAS/LAZ
    points (`mapqual.formats.clouds.survey.read_las`); given for another format they are an
    error.
    """
    path = Path(path)
    fmt = cloud_format(path, format)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: file is empty")
    options = {}
    if classes is not None or returns != "all":
        if fmt != "las":
            raise ConfigError(
                f"{path}: {{parameter}} filters LAS/LAZ points by their class and return fields; this is "
                f"a {fmt} file",
                parameter="classes" if classes is not None else "returns",
            )
        options = {"classes": classes, "returns": returns}
    stations = _function(fmt, 0)(path, **options)
    if not stations:
        raise FormatError(f"{path}: the file holds no scan")
    return stations


def read_points(path: str | Path, format: str | None = None) -> np.ndarray:
    """All points of a cloud file, every station merged, (N, 3) float64 in the common frame."""
    return merge_stations(read_cloud(path, format)).points


def write_stations(
    path: str | Path,
    stations: list[Station],
    format: str | None = None,
    encoding: str | None = None,
    parameters: dict | None = None,
    extra_provenance: dict | None = None,
) -> Path:
    """Write stations atomically. Single-station formats get the stations merged.

    ``encoding``: PCD ``ascii|binary|binary_compressed`` (default binary), PLY
    ``ascii|binary_little_endian|binary_big_endian`` (default little endian), LAS/LAZ from
    the suffix. Provenance (with ``parameters``, and ``extra_provenance``'s keys such as
    ``source``) is embedded in the file or a sidecar.
    """
    from mapqual.core.base.provenance import provenance

    path = Path(path)
    fmt = cloud_format(path, format)
    if not stations:
        raise FormatError(f"{path}: nothing to write (no station)")
    prov = provenance(parameters=parameters or {}, format=fmt, **(extra_provenance or {}))
    _function(fmt, 1)(path, list(stations), encoding, prov)
    return path


def write_cloud(
    path: str | Path,
    points,
    fields: dict | None = None,
    format: str | None = None,
    encoding: str | None = None,
    transform=None,
    parameters: dict | None = None,
    extra_provenance: dict | None = None,
) -> Path:
    """Write one cloud (points (N, 3) + optional per-point fields) atomically."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise FormatError(f"{path}: points must have shape (N, 3); got {pts.shape!r}")
    station = Station(pts, dict(fields or {}), np.eye(4) if transform is None else transform, Path(path).stem)
    return write_stations(path, [station], format, encoding, parameters, extra_provenance)


def describe_cloud(path: str | Path, format: str | None = None) -> dict:
    """Point count, fields, bounding box and stations of a cloud file (JSON-ready)."""
    path = Path(path)
    fmt = cloud_format(path, format)
    stations = read_cloud(path, fmt)
    merged = merge_stations(stations)
    n = len(merged)
    bbox = None
    if n:
        bbox = {"min": merged.points.min(axis=0).tolist(), "max": merged.points.max(axis=0).tolist()}
    fields: dict[str, str] = {}
    for s in stations:
        for k, v in s.fields.items():
            fields.setdefault(
                k, str(np.asarray(v).dtype) + ("" if np.ndim(v) == 1 else f"[{np.shape(v)[1]}]")
            )
    desc = {
        "path": str(path),
        "kind": "cloud",
        "format": fmt,
        "points": n,
        "fields": fields,
        "bbox": bbox,
        "dropped": merged.dropped,
        "stations": [
            {
                "name": s.name,
                "points": len(s),
                "origin": s.origin.tolist(),
                "transform": s.transform.tolist(),
                "pose_in_file": s.has_pose,  # False: the identity, the file states none (needs --origin)
            }
            for s in stations
        ],
    }
    if fmt == "las":  # point format, version, scale/offset, CRS, class histogram, return counts
        from mapqual.formats.clouds.survey import describe_las

        desc.update(describe_las(path, merged))
    return desc
