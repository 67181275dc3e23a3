"""A folder of per-scan clouds plus a trajectory, as odometry datasets ship (kind ``folder``).

A folder without a trajectory file (and without ``--pose tum:|kitti:``) is a folder of cloud
files with their own poses instead (`mapqual.formats.sources.cloud_source.is_cloud_folder`).

Clouds: every ``.pcd``, ``.ply`` and KITTI ``.bin`` file of the folder, in the sensor frame,
sorted by name in natural order (``2.pcd`` before ``10.pcd``; zero-padded names sort the
same either way). The i-th cloud gets the i-th pose: the counts must be equal.

Trajectory, in this order:

1. ``--pose tum:FILE`` or ``--pose kitti:FILE[,TIMES]`` (IngestOptions.pose);
2. else one trajectory file in the folder: ``*.tum`` (TUM), or ``poses.txt`` /
   ``trajectory.txt`` (KITTI with 12 numbers a line, TUM with 8), with ``times.txt``
   giving KITTI times. Several candidates is an error (say which with ``--pose``).

Times: the trajectory's (TUM, or KITTI with times.txt), else nominal (index x 0.1 s).
Poses are sensor poses unless ``--extrinsics`` (sensor -> body) is given; a KITTI
``calib.txt`` with a ``Tr:`` line (velodyne -> camera) is used as the extrinsics when no
``--extrinsics`` is given, so KITTI odometry folders map in the camera-0 world frame.
A PCD's VIEWPOINT is ignored (the trajectory is the pose). Selection, noise and
``--transform`` go through the shared `ScanPipeline`; scans outside ``--start/--end`` are
not read.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.scan import Scan
from mapqual.formats.sources.base import IngestOptions, IngestSummary

CLOUD_FILE_SUFFIXES = (".pcd", ".ply", ".bin")
NOMINAL_PERIOD_NS = 100_000_000


def natural_key(name: str) -> list:
    """Sort key comparing digit runs as numbers: ``scan2`` < ``scan10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


def list_clouds(folder: Path) -> list[Path]:
    files = [
        p
        for p in folder.iterdir()
        if p.is_file() and p.suffix.lower() in CLOUD_FILE_SUFFIXES and not p.name.startswith(".")
    ]
    return sorted(files, key=lambda p: natural_key(p.name))


def _columns(path: Path) -> int:
    for line in path.read_text(errors="replace").splitlines():
        s = line.strip()
        if s and not s.startswith("#"):
            return len(s.replace(",", " ").split())
    raise FormatError(f"{path}: trajectory file has no pose line")


def find_trajectory(folder: Path, pose: str | None) -> str:
    """The trajectory spec (``tum:FILE`` / ``kitti:FILE``) of a scan folder."""
    if pose and pose.split(":", 1)[0] in ("tum", "kitti"):
        return pose
    if pose and pose != "tf":
        raise ConfigError(
            f"{folder}: --pose {pose!r} does not apply to a folder of clouds; use tum:FILE or kitti:FILE"
        )
    candidates = sorted(folder.glob("*.tum")) + [
        folder / n for n in ("poses.txt", "trajectory.txt") if (folder / n).is_file()
    ]
    if not candidates:
        raise FormatError(
            f"{folder}: no trajectory found for this folder of clouds; add poses.txt (KITTI or TUM) or a "
            ".tum file, or give --pose tum:FILE / kitti:FILE"
        )
    if len(candidates) > 1:
        raise FormatError(
            f"{folder}: several trajectory files ({', '.join(p.name for p in candidates)}); choose one with "
            "--pose tum:FILE or kitti:FILE"
        )
    path = candidates[0]
    if path.suffix == ".tum":
        return f"tum:{path}"
    cols = _columns(path)
    if cols == 12:
        return f"kitti:{path}"
    if cols == 8:
        return f"tum:{path}"
    raise FormatError(f"{path}: trajectory lines have {cols} values; expected 12 (KITTI) or 8 (TUM)")


def read_kitti_calib_tr(path: Path) -> np.ndarray | None:
    """The ``Tr:`` velodyne -> camera transform of a KITTI ``calib.txt`` (None if absent)."""
    if not path.is_file():
        return None
    for line_no, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if line.startswith("Tr:"):
            try:
                vals = np.array([float(v) for v in line[3:].split()])
            except ValueError as err:
                raise FormatError(f"{path}: line {line_no}: Tr is not numeric ({err})") from err
            if vals.size != 12:
                raise FormatError(
                    f"{path}: line {line_no}: Tr has {vals.size} values; expected 12 (3x4 matrix)"
                )
            T = np.eye(4)
            T[:3] = vals.reshape(3, 4)
            return T
    return None


class FolderSource:
    """Scan source over a folder of per-scan clouds and its trajectory."""

    def __init__(self, path: Path, options: IngestOptions | None = None):
        from mapqual.formats.products.trajectory import read_trajectory
        from mapqual.formats.sources.scan_filters import validate_options

        self.path = Path(path)
        self.options = options or IngestOptions()
        validate_options(self.options)
        self.frame_id = self.options.fixed_frame
        self.summary = IngestSummary()
        self.notes: dict[str, str] = {}  # reason -> message, printed in the summary
        if not self.path.is_dir():
            raise FormatError(f"{self.path}: not a folder")
        self.files = list_clouds(self.path)
        if not self.files:
            if any(self.path.glob("*.db3")) or any(self.path.glob("*.mcap")):
                raise FormatError(
                    f"{self.path}: looks like a ROS 2 bag folder but has no metadata.yaml (restore it, or "
                    "`ros2 bag reindex` the folder)"
                )
            raise FormatError(f"{self.path}: folder holds no cloud file ({', '.join(CLOUD_FILE_SUFFIXES)})")
        self.trajectory_spec = find_trajectory(self.path, self.options.pose)
        self.trajectory = read_trajectory(self.trajectory_spec)
        if len(self.trajectory) != len(self.files):
            raise FormatError(
                f"{self.path}: {len(self.files)} cloud files but {len(self.trajectory)} poses in "
                f"{self.trajectory.source}; each cloud needs exactly one pose (matched in name order)"
            )
        self.extrinsics = self._extrinsics()
        st = self.trajectory.stamps_ns
        self.stamps_ns = (
            np.asarray(st, dtype=np.int64)
            if st is not None
            else np.arange(len(self.files), dtype=np.int64) * NOMINAL_PERIOD_NS
        )
        self.nominal_times = st is None

    def _extrinsics(self) -> np.ndarray | None:
        if self.options.extrinsics:
            from mapqual.formats.products.transform_file import parse_rigid_transform

            return parse_rigid_transform(self.options.extrinsics, "--extrinsics").matrix
        if self.trajectory_spec.startswith("kitti:"):
            return read_kitti_calib_tr(self.path / "calib.txt")
        return None

    def __len__(self) -> int:
        return len(self.files)

    def sensor_pose(self, i: int) -> np.ndarray:
        T = self.trajectory.pose(i)
        return T @ self.extrinsics if self.extrinsics is not None else T

    def __iter__(self) -> Iterator[Scan]:
        from mapqual.formats.clouds.reader import merge_stations, read_cloud
        from mapqual.formats.sources.scan_filters import (
            DROP_EMPTY,
            NOTE_WINDOW,
            ScanPipeline,
            outside_window_note,
        )

        opts = self.options
        self.summary = IngestSummary()
        self.notes = {}
        pipe = ScanPipeline(opts, self.summary, self.frame_id, recentring=getattr(self, "recentring", None))
        t0 = int(self.stamps_ns[0])
        for i, path in enumerate(self.files):
            stamp = int(self.stamps_ns[i])
            rel = (stamp - t0) * 1e-9
            if (opts.start is not None and rel < opts.start) or (opts.end is not None and rel > opts.end):
                continue
            station = merge_stations(read_cloud(path))
            bad = int(sum(station.dropped.values()))
            n = len(station) + bad
            pipe.read(n)
            self.summary.drop_points("non-finite", bad)
            if not pipe.take_every(len(station)):
                continue
            T = self.sensor_pose(i)
            if not pipe.accept_pose(stamp, T, len(station)):
                continue
            if len(station) == 0:
                pipe.drop(DROP_EMPTY, 0)
                continue
            yield pipe.finish(stamp, T, station.points, extra={"file": path.name})
        note = outside_window_note(len(self.files), self.summary.scans_read, opts)
        if note:
            self.notes[NOTE_WINDOW] = note


def open_folder_source(path: Path, options: IngestOptions) -> FolderSource:
    return FolderSource(path, options)


def describe_folder(path: str | Path) -> dict:
    """What a folder holds: a world folder (its mesh) or per-scan clouds and their trajectory.

    Cheap: the clouds themselves are not read, only listed.
    """
    path = Path(path)
    if (path / "world.json").is_file():
        from mapqual.formats.clouds.meshes import describe_mesh
        from mapqual.formats.files.text_file import read_json_file

        meta = read_json_file(path / "world.json", "world description")
        desc = describe_mesh(path)
        table = path / str(meta.get("placements") or "placements.csv")
        assets = None
        if table.is_file():
            with open(table, errors="replace") as fh:
                assets = max(sum(1 for line in fh if line.strip()) - 1, 0)  # rows below the header
        return {
            **desc,
            "path": str(path),
            "kind": "world",
            "world": meta.get("name", path.name),
            "mesh_file": desc["path"],
            "placements": meta.get("placements"),
            "assets": assets,
            "size": meta.get("size"),
            "parameters": meta.get("parameters"),
        }
    src = FolderSource(path, IngestOptions())
    traj = src.trajectory
    pos = traj.positions
    suffixes: dict = {}
    for f in src.files:
        suffixes[f.suffix.lower()] = suffixes.get(f.suffix.lower(), 0) + 1
    return {
        "path": str(path),
        "kind": "folder",
        "clouds": len(src.files),
        "cloud_types": suffixes,
        "first": src.files[0].name,
        "last": src.files[-1].name,
        "trajectory": src.trajectory_spec,
        "poses": len(traj),
        "times": "nominal (0.1 s per scan)" if src.nominal_times else "from the trajectory",
        "duration_s": float((src.stamps_ns[-1] - src.stamps_ns[0]) * 1e-9),
        "trajectory_length": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())
        if len(pos) > 1
        else 0.0,
        "extrinsics": None if src.extrinsics is None else src.extrinsics.tolist(),
    }
