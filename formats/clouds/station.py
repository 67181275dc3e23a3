"""What every point-cloud reader returns: `Station`s, and the helpers all format modules share.

A `Station` is one scan of a cloud file: points in the file's common frame (float64), per-point
fields, the sensor's 4x4 pose and a name; `make_station` drops non-finite points and counts them.
The format modules (`pcd`, `ply`, `text`, `survey`, and KITTI ``.bin`` here) build stations and
embed provenance with `provenance_line` / `write_sidecar`; `mapqual.formats.clouds.reader`
dispatches to them by suffix. Kept apart from the reader so that the format modules, which the
reader names lazily, never import the reader back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError


@dataclass
class Station:
    """One scan of a cloud file: points in the file's common frame and the sensor pose."""

    points: np.ndarray  # (N, 3) float64, common frame of the file
    fields: dict = field(default_factory=dict)  # name -> (N,) or (N, k) array
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))  # station pose in the common frame
    name: str = ""
    dropped: dict = field(default_factory=dict)  # reason -> points dropped while reading
    has_pose: bool = False  # the file gives the pose (PCD VIEWPOINT, E57/PTX station); else identity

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
    """A `Station` keeping only points with finite x, y, z (the others are counted); a
    ``transform`` given is the file's own pose (``has_pose``), None the identity of a file without one."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    fields = dict(fields or {})
    dropped = dict(dropped or {})
    ok = np.isfinite(pts).all(axis=1)
    n_bad = int(pts.shape[0] - np.count_nonzero(ok))
    if n_bad:
        pts = pts[ok]
        fields = {k: np.asarray(v)[ok] for k, v in fields.items()}
        dropped["non_finite"] = dropped.get("non_finite", 0) + n_bad
    has_pose = transform is not None
    return Station(pts, fields, np.eye(4) if transform is None else transform, name, dropped, has_pose)


def station_poses(path: Path) -> np.ndarray:
    """The ``pose`` check of formats whose every station carries its pose (E57, PTX): the
    identity as a placeholder, the stations bring their own when read."""
    return np.eye(4)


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


def write_sidecar(path: Path, prov: dict) -> None:
    """Provenance next to a file whose format has no comment syntax: ``<file>.json``."""
    from mapqual.formats.files.atomic import write_json

    write_json(Path(str(path) + ".json"), prov)


def provenance_line(prov: dict) -> str:
    """Provenance as one line of compact JSON (for comment lines)."""
    return json.dumps(prov, separators=(",", ":"))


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
            f"{path}: KITTI .bin size {size} bytes is not a multiple of 16 (float32 x y z intensity "
            "records); a truncated file?"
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
