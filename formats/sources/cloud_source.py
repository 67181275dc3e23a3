"""Point-cloud files, and folders of them, as scan sources (kind ``cloud``; ``folder`` without a trajectory).

One file (PCD, PLY, LAS/LAZ, E57, PTS, PTX, XYZ, KITTI ``.bin``): each `Station` its reader
returns (`mapqual.formats.clouds.reader.read_cloud`) is one scan, so an E57 or PTX with
several stations gives several scans. A folder: every cloud file in it, in natural name
order (``2.las`` before ``10.las``), each station one scan; KITTI's ``times.txt`` and
``calib.txt`` are not clouds and are skipped.

Which folder is which (`is_cloud_folder`): a folder with a trajectory (a ``*.tum``,
``poses.txt`` or ``trajectory.txt``), or opened with ``--pose tum:FILE|kitti:FILE``, is a
folder of per-scan clouds in the sensor frame placed by that trajectory
(`mapqual.formats.sources.folder_source`, as before); any other folder is a folder of cloud
files read here.

The sensor origin of a scan (where its rays start), in this order:

1. ``--origin X Y Z`` (IngestOptions.origin): every scan starts there; the points stay as
   stored (the file's frame is the fixed frame) and the file's own pose is ignored;
2. ``--pose static[:x y z qx qy qz qw]`` (the same pose for every scan, identity when bare)
   or, for one file, ``--pose tum:FILE|kitti:FILE`` (pose i for station i, the counts must
   agree): the points are read as sensor-frame points and moved by that pose (times
   ``--extrinsics``, sensor -> body, when given), like a folder of scans;
3. the file's own pose: a PCD's ``VIEWPOINT``, an E57 or PTX station pose; points as stored.

A file with none of these (PLY, LAS/LAZ, XYZ, PTS, KITTI ``.bin``, a PCD without
VIEWPOINT) is refused with one line naming ``--origin`` and ``--pose``. So is a folder of
several clouds whose VIEWPOINTs are all the same (PCL writes the identity when it knows no
pose): that is a folder of sensor-frame scans missing its trajectory, and mapping it from
one origin would silently stack every scan. Scan times are nominal (index x 0.1 s) unless a
TUM/KITTI trajectory gives them; selection, noise and ``--transform`` go through the shared
`ScanPipeline`.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.scan import Scan
from mapqual.formats.clouds.cloud_formats import CLOUD_FORMATS, CLOUD_SUFFIX_FORMATS
from mapqual.formats.clouds.precision import CoordinateSteps
from mapqual.formats.sources.base import IngestOptions, IngestSummary
from mapqual.formats.sources.folder_source import NOMINAL_PERIOD_NS, natural_key

if TYPE_CHECKING:
    from mapqual.formats.clouds.station import Station

NOT_CLOUDS = ("times.txt", "calib.txt")  # KITTI sidecars that share the XYZ suffix
# Station.dropped keys of the LAS filters (formats/clouds/survey.py) -> the summary's reasons
LAS_FILTER_DROPS = {"classes": "not in --classes", "returns": "not in --returns"}


def _trajectory_pose(pose: str | None) -> bool:
    return bool(pose) and str(pose).split(":", 1)[0] in ("tum", "kitti")


def _folder_trajectory(folder: Path) -> bool:
    return any(folder.glob("*.tum")) or any((folder / n).is_file() for n in ("poses.txt", "trajectory.txt"))


def is_cloud_folder(folder: Path, options: IngestOptions | None) -> bool:
    """Whether a folder is read as cloud files with their own poses (else: scans + trajectory)."""
    return not (_trajectory_pose(options.pose if options else None) or _folder_trajectory(Path(folder)))


def list_cloud_files(folder: Path) -> list[Path]:
    """The cloud files of a folder (every cloud suffix), in natural name order."""
    files = [
        p
        for p in Path(folder).iterdir()
        if p.is_file()
        and p.suffix.lower() in CLOUD_SUFFIX_FORMATS
        and not p.name.startswith(".")
        and p.name.lower() not in NOT_CLOUDS
    ]
    return sorted(files, key=lambda p: natural_key(p.name))


def _static_pose(pose: str) -> np.ndarray:
    """The 4x4 of ``static`` (identity) or ``static:x y z qx qy qz qw``."""
    _, _, spec = pose.partition(":")
    if not spec.strip():
        return np.eye(4)
    from mapqual.formats.products.transform_file import parse_rigid_transform

    return parse_rigid_transform(spec, "--pose static").matrix


def _file_pose(path: Path) -> np.ndarray | None:
    """The pose a file states, without reading its points (its format row's ``pose`` check:
    a PCD's VIEWPOINT, an identity placeholder for E57/PTX whose stations bring theirs), else None."""
    import importlib

    spec = CLOUD_FORMATS[CLOUD_SUFFIX_FORMATS[path.suffix.lower()]].pose
    if spec is None:
        return None
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)(path)


class CloudSource:
    """Scan source over one cloud file (one scan per station) or a folder of them."""

    def __init__(self, path: Path, options: IngestOptions | None = None):
        from mapqual.formats.sources.scan_filters import validate_options

        self.path = Path(path)
        self.options = options or IngestOptions()
        validate_options(self.options)
        self.frame_id = self.options.fixed_frame
        self.summary = IngestSummary()
        self.notes: dict[str, str] = {}
        self.folder = self.path.is_dir()
        if self.folder:
            self.files = list_cloud_files(self.path)
            if not self.files:
                if any(self.path.glob("*.db3")) or any(self.path.glob("*.mcap")):
                    raise FormatError(
                        f"{self.path}: looks like a ROS 2 bag folder but has no metadata.yaml (restore it, "
                        "or `ros2 bag reindex` the folder)"
                    )
                raise FormatError(
                    f"{self.path}: folder holds no cloud file ({', '.join(CLOUD_SUFFIX_FORMATS)})"
                )
        else:
            if self.path.suffix.lower() not in CLOUD_SUFFIX_FORMATS:
                raise FormatError(f"{self.path}: not a point-cloud file")
            self.files = [self.path]
        self.coordinate_steps = CoordinateSteps()  # float32 files: build-map warns when coarser than res/4
        self.filtered_out: dict = {}  # folder files left empty by --classes/--returns -> the error
        o = self.options
        if (o.classes is not None or o.returns != "all") and not any(
            CLOUD_SUFFIX_FORMATS[f.suffix.lower()] == "las" for f in self.files
        ):
            raise ConfigError(
                "{parameter} filters LAS/LAZ points by their class and return fields; "
                f"{self.path} holds no LAS/LAZ file",
                parameter="classes" if o.classes is not None else "returns",
            )
        self.mode, self.static, self.trajectory = self._origin_mode()
        self.extrinsics = None  # sensor -> body, with a --pose (static, TUM, KITTI) as for a folder of scans
        if self.options.extrinsics:
            if self.mode != "pose":
                raise ConfigError(
                    f"{self.path}: --extrinsics mounts the sensor on a --pose (static, tum:, kitti:); "
                    f"without one the {'--origin' if self.mode == 'origin' else 'file'} gives the sensor pose"
                )
            from mapqual.formats.products.transform_file import parse_rigid_transform

            self.extrinsics = parse_rigid_transform(self.options.extrinsics, "--extrinsics").matrix
        self.stations: list | None = None
        if self.trajectory is not None:  # one file: its stations are counted against the poses
            self.stations = self._read(self.path)
            if len(self.stations) != len(self.trajectory):
                raise FormatError(
                    f"{self.path}: {len(self.stations)} station(s) but {len(self.trajectory)} poses in "
                    f"{self.trajectory.source}; each station needs exactly one pose"
                )

    def _origin_mode(self):
        """(mode, static pose, trajectory): mode ``origin``, ``pose`` or ``file`` (see the module doc)."""
        o = self.options
        pose = str(o.pose or "tf")
        if o.origin is not None:
            origin = np.asarray(o.origin, dtype=np.float64).reshape(-1)
            if origin.size != 3 or not np.all(np.isfinite(origin)):
                raise ConfigError(
                    f"{{parameter}} must be three finite numbers X Y Z; got {o.origin!r}", parameter="origin"
                )
            if pose != "tf":
                raise ConfigError(
                    f"{self.path}: give --origin (points as stored) or --pose {pose} (points in the sensor "
                    "frame), not both"
                )
            T = np.eye(4)
            T[:3, 3] = origin
            return "origin", T, None
        if pose == "static" or pose.startswith("static:"):
            return "pose", _static_pose(pose), None
        if _trajectory_pose(pose):
            if self.folder:  # pragma: no cover  (such a folder is a folder of scans: folder_source)
                raise ConfigError(f"{self.path}: a folder with --pose {pose} is a folder of scans")
            from mapqual.formats.products.trajectory import read_trajectory

            return "pose", None, read_trajectory(pose)
        if pose != "tf":
            raise ConfigError(
                f"{self.path}: --pose {pose!r} does not apply to a point-cloud file; use static[:POSE], "
                "tum:FILE or kitti:FILE, or --origin X Y Z"
            )
        self._check_file_poses()
        return "file", None, None

    def _check_file_poses(self) -> None:
        """Refuse, before reading any point, files that state no pose (and PCD folders whose
        VIEWPOINTs are all one: sensor-frame scans without their trajectory)."""
        fix = "give --origin X Y Z (the sensor position, points as stored) or --pose static[:POSE] / tum:FILE"
        poses = []
        for f in self.files:
            T = _file_pose(f)
            if T is None:
                fmt = CLOUD_SUFFIX_FORMATS[f.suffix.lower()]
                what = "a PCD without VIEWPOINT" if fmt == "pcd" else f"a {fmt.upper()} file"
                if self.folder:
                    raise FormatError(
                        f"{self.path}: no trajectory found for this folder of clouds, and {f.name} ({what}) "
                        f"states no sensor origin; {fix}, or add poses.txt / a .tum trajectory to the folder"
                    )
                raise FormatError(f"{f}: {what} states no sensor origin; {fix}")
            if f.suffix.lower() == ".pcd":
                poses.append(T)
        if self.folder and len(poses) > 1 and len(poses) == len(self.files):
            if all(np.array_equal(poses[0], T) for T in poses[1:]):
                raise FormatError(
                    f"{self.path}: no trajectory found for this folder of clouds, and all {len(poses)} PCD "
                    "VIEWPOINTs are the same (sensor-frame scans?); add poses.txt (KITTI or TUM) or a .tum "
                    "file, give --pose tum:FILE / kitti:FILE, or --origin X Y Z if one origin is right"
                )

    def _read(self, path: Path) -> list:
        """The file's stations; LAS/LAZ files filtered by ``classes`` / ``returns``. In a folder
        (survey tiles), a file the filters leave empty gives empty stations (its points counted as
        dropped, the scan as empty); the filter's error is raised only when every file is empty."""
        from dataclasses import replace

        from mapqual.formats.clouds.reader import read_cloud

        fmt = CLOUD_SUFFIX_FORMATS[path.suffix.lower()]
        o = self.options
        if fmt == "las" and (o.classes is not None or o.returns != "all"):
            try:
                stations = read_cloud(path, classes=o.classes, returns=o.returns)
            except ConfigError as err:
                if not self.folder or err.parameter not in LAS_FILTER_DROPS:
                    raise
                self.filtered_out[path] = err
                if len(self.filtered_out) == len(self.files):  # no file keeps a point
                    raise
                empty = np.empty((0, 3))
                stations = [
                    replace(s, points=empty, fields={}, dropped=s.dropped | {err.parameter: len(s)})
                    for s in read_cloud(path)
                ]
        else:
            stations = read_cloud(path)
        for st in stations:
            self.coordinate_steps.add(path, fmt, st.points)
        return stations

    def __len__(self) -> int:  # one scan per file until read (an E57/PTX may hold more)
        return len(self.stations) if self.stations is not None else len(self.files)

    def _stations(self) -> Iterator[tuple[Path, Station]]:
        if self.stations is not None:
            for st in self.stations:
                yield self.path, st
            return
        for f in self.files:
            for st in self._read(f):
                yield f, st

    def __iter__(self) -> Iterator[Scan]:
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
        stamps = None if self.trajectory is None else self.trajectory.stamps_ns
        t0 = int(stamps[0]) if stamps is not None else 0
        total = 0
        for i, (f, st) in enumerate(self._stations()):
            total += 1
            stamp = int(stamps[i]) if stamps is not None else i * NOMINAL_PERIOD_NS
            rel = (stamp - t0) * 1e-9
            if (opts.start is not None and rel < opts.start) or (opts.end is not None and rel > opts.end):
                continue
            filtered = {k: int(st.dropped.get(k, 0)) for k in LAS_FILTER_DROPS}  # by --classes, --returns
            bad = int(sum(v for k, v in st.dropped.items() if k not in LAS_FILTER_DROPS))
            pipe.read(len(st) + bad + sum(filtered.values()))
            self.summary.drop_points("non-finite", bad)
            for k, n in filtered.items():
                self.summary.drop_points(LAS_FILTER_DROPS[k], n)
            if not pipe.take_every(len(st)):
                continue
            if self.mode == "file":
                if not st.has_pose:
                    raise FormatError(
                        f"{f}: station {st.name!r} states no sensor origin; give --origin X Y Z"
                    )
                T, in_fixed = st.transform, True
            elif self.mode == "origin":
                T, in_fixed = self.static, True
            else:
                T = self.static if self.trajectory is None else self.trajectory.pose(i)
                T = T @ self.extrinsics if self.extrinsics is not None else T
                in_fixed = False
            if not pipe.accept_pose(stamp, T, len(st)):
                continue
            if len(st) == 0:
                pipe.drop(DROP_EMPTY, 0)
                continue
            extra = {"file": f.name} | ({"station": st.name} if st.name and st.name != f.stem else {})
            yield pipe.finish(stamp, T, st.points, points_in_fixed=in_fixed, extra=extra)
        note = outside_window_note(total, self.summary.scans_read, opts)
        if note:
            self.notes[NOTE_WINDOW] = note


def open_cloud_source(path: Path, options: IngestOptions) -> CloudSource:
    return CloudSource(path, options)


def open_folder(path: Path, options: IngestOptions):
    """The opener of kind ``folder``: cloud files with their own poses (`is_cloud_folder`), or
    per-scan clouds and their trajectory (`mapqual.formats.sources.folder_source.FolderSource`)."""
    from mapqual.formats.sources.folder_source import FolderSource

    if is_cloud_folder(path, options):
        return CloudSource(path, options)
    if options.origin is not None:
        raise ConfigError(
            f"{path}: --origin applies to cloud files without a trajectory; this folder's scans are placed "
            "by its trajectory (--pose)"
        )
    return FolderSource(path, options)


def describe_folder(path: str | Path) -> dict:
    """``mapqual info`` on a folder: a folder of cloud files (listed, not read), else a world
    folder or per-scan clouds with a trajectory (`mapqual.formats.sources.folder_source.describe_folder`)."""
    from mapqual.formats.sources import folder_source

    path = Path(path)
    if (path / "world.json").is_file() or not is_cloud_folder(path, None):
        return folder_source.describe_folder(path)
    files = list_cloud_files(path)
    if not files:
        return folder_source.describe_folder(path)  # its messages for an empty folder
    formats: dict = {}
    for f in files:
        fmt = CLOUD_SUFFIX_FORMATS[f.suffix.lower()]
        formats[fmt] = formats.get(fmt, 0) + 1
    return {
        "path": str(path),
        "kind": "cloud folder",
        "clouds": len(files),
        "cloud_formats": formats,
        "first": files[0].name,
        "last": files[-1].name,
        "origin": "each file's own pose (PCD VIEWPOINT, E57/PTX station), or --origin / --pose static",
    }
