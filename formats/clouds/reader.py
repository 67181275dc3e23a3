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
comment, a LAS VLR, an E57 extension string, a ``#`` comment line in XYZ, and a sidecar
``<file>.json`` for PTS, PTX and KITTI ``.bin`` (those formats have no comment syntax).
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError

# format name -> (module, reader, writer); writers take (path, stations, encoding, prov).
_FORMATS: dict[str, tuple[str, str, str | None]] = {
    "pcd": ("mapqual.formats.clouds.pcd", "read_pcd", "write_pcd"),
    "ply": ("mapqual.formats.clouds.ply", "read_ply_cloud", "write_ply_cloud"),
    "las": ("mapqual.formats.clouds.survey", "read_las", "write_las"),
    "e57": ("mapqual.formats.clouds.survey", "read_e57", "write_e57"),
    "pts": ("mapqual.formats.clouds.text", "read_pts", "write_pts"),
    "ptx": ("mapqual.formats.clouds.text", "read_ptx", "write_ptx"),
    "xyz": ("mapqual.formats.clouds.text", "read_xyz", "write_xyz"),
    "kitti": ("mapqual.formats.clouds.reader", "read_kitti_bin", "write_kitti_bin"),
}
_SUFFIXES = {
    ".pcd": "pcd",
    ".ply": "ply",
    ".las": "las",
    ".laz": "las",
    ".e57": "e57",
    ".pts": "pts",
    ".ptx": "ptx",
    ".xyz": "xyz",
    ".txt": "xyz",
    ".csv": "xyz",
    ".asc": "xyz",
    ".bin": "kitti",
}
CLOUD_SUFFIXES = tuple(_SUFFIXES)


@dataclass
class Station:
    """One scan of a cloud file: points in the file's common frame and the sensor pose."""

    points: np.ndarray  # (N, 3) float64, common frame of the file
    fields: dict = field(default_factory=dict)  # name -> (N,) or (N, k) array
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))  # station pose in the common frame
    name: str = ""
    dropped: dict = field(default_factory=dict)  # reason -> points dropped while reading

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"station points must have shape (N, 3); got {pts.shape!r}")
        self.points = pts
        self.transform = np.asarray(self.transform, dtype=np.float64).reshape(4, 4)
        for key, val in self.fields.items():
            if len(val) != len(pts):
                raise ValueError(f"field {key!r} has {len(val)} values for {len(pts)} points")

    @property
    def origin(self) -> np.ndarray:
        return self.transform[:3, 3].copy()

    def __len__(self) -> int:
        return int(self.points.shape[0])


def make_station(points, fields=None, transform=None, name="", dropped=None) -> Station:
    """A `Station` keeping only points with finite x, y, z (the others are counted)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    fields = dict(fields or {})
    dropped = dict(dropped or {})
    ok = np.isfinite(pts).all(axis=1)
    n_bad = int(pts.shape[0] - np.count_nonzero(ok))
    if n_bad:
        pts = pts[ok]
        fields = {k: np.asarray(v)[ok] for k, v in fields.items()}
        dropped["non_finite"] = dropped.get("non_finite", 0) + n_bad
    return Station(pts, fields, np.eye(4) if transform is None else transform, name, dropped)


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
    module, reader, writer = _FORMATS[fmt]
    name = (reader, writer)[which]
    if name is None:
        raise FormatError(f"writing {fmt} files is not supported")
    return getattr(importlib.import_module(module), name)


def read_cloud(path: str | Path, format: str | None = None) -> list[Station]:
    """Read every station of a point-cloud file (points in the file's common frame)."""
    path = Path(path)
    fmt = cloud_format(path, format)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: file is empty")
    stations = _function(fmt, 0)(path)
    if not stations:
        raise FormatError(f"{path}: the file holds no scan")
    return stations


def merge_stations(stations: list[Station]) -> Station:
    """All stations in one (fields kept only when every station has them)."""
    if len(stations) == 1:
        return stations[0]
    names = [k for k in stations[0].fields if all(k in s.fields for s in stations)] if stations else []
    dropped: dict = {}
    for s in stations:
        for k, v in s.dropped.items():
            dropped[k] = dropped.get(k, 0) + v
    pts = np.concatenate([s.points for s in stations]) if stations else np.zeros((0, 3))
    fields = {k: np.concatenate([s.fields[k] for s in stations]) for k in names}
    return Station(pts, fields, np.eye(4), "merged", dropped)


def read_points(path: str | Path, format: str | None = None) -> np.ndarray:
    """All points of a cloud file, every station merged, (N, 3) float64 in the common frame."""
    return merge_stations(read_cloud(path, format)).points


def write_stations(
    path: str | Path,
    stations: list[Station],
    format: str | None = None,
    encoding: str | None = None,
    parameters: dict | None = None,
) -> Path:
    """Write stations atomically. Single-station formats get the stations merged.

    ``encoding``: PCD ``ascii|binary|binary_compressed`` (default binary), PLY
    ``ascii|binary_little_endian|binary_big_endian`` (default little endian), LAS/LAZ from
    the suffix. Provenance (with ``parameters``) is embedded in the file or a sidecar.
    """
    from mapqual.core.base.provenance import provenance

    path = Path(path)
    fmt = cloud_format(path, format)
    if not stations:
        raise FormatError(f"{path}: nothing to write (no station)")
    prov = provenance(parameters=parameters or {}, format=fmt)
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
) -> Path:
    """Write one cloud (points (N, 3) + optional per-point fields) atomically."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise FormatError(f"{path}: points must have shape (N, 3); got {pts.shape!r}")
    station = Station(pts, dict(fields or {}), np.eye(4) if transform is None else transform, Path(path).stem)
    return write_stations(path, [station], format, encoding, parameters)


def write_sidecar(path: Path, prov: dict) -> None:
    """Provenance next to a file whose format has no comment syntax: ``<file>.json``."""
    from mapqual.formats.files.atomic import write_json

    write_json(Path(str(path) + ".json"), prov)


def provenance_line(prov: dict) -> str:
    """Provenance as one line of compact JSON (for comment lines)."""
    return json.dumps(prov, separators=(",", ":"))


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
    fields = {}
    for s in stations:
        for k, v in s.fields.items():
            fields.setdefault(
                k, str(np.asarray(v).dtype) + ("" if np.ndim(v) == 1 else f"[{np.shape(v)[1]}]")
            )
    return {
        "path": str(path),
        "kind": "cloud",
        "format": fmt,
        "points": n,
        "fields": fields,
        "bbox": bbox,
        "dropped": merged.dropped,
        "stations": [
            {"name": s.name, "points": len(s), "origin": s.origin.tolist(), "transform": s.transform.tolist()}
            for s in stations
        ],
    }


def lossless_float_dtype(values: np.ndarray) -> np.dtype:
    """float32 when every value survives the float32 round trip, else float64."""
    values = np.asarray(values, dtype=np.float64)
    with np.errstate(over="ignore"):
        same = np.array_equal(values.astype(np.float32).astype(np.float64), values)
    return np.dtype(np.float32) if same else np.dtype(np.float64)


def read_kitti_bin(path: Path) -> list[Station]:
    """KITTI velodyne scan: little-endian float32 records ``x y z intensity``."""
    size = Path(path).stat().st_size  # fromfile would drop a partial float silently
    if size % 16:
        raise FormatError(
            f"{path}: KITTI .bin size {size} bytes is not a multiple of 16 (float32 x y z intensity records); "
            "a truncated file?"
        )
    raw = np.fromfile(path, dtype="<f4")
    rec = raw.reshape(-1, 4)
    return [make_station(rec[:, :3], {"intensity": rec[:, 3].copy()}, None, Path(path).stem)]


def write_kitti_bin(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    from mapqual.formats.files.atomic import atomic_path

    st = merge_stations(stations)
    rec = np.zeros((len(st), 4), dtype="<f4")
    rec[:, :3] = st.points
    if "intensity" in st.fields:
        rec[:, 3] = st.fields["intensity"]
    with atomic_path(path) as tmp:
        rec.tofile(tmp)
    write_sidecar(path, prov)
