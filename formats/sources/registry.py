"""Scan sources: every input that yields `Scan`s, chosen from the path with a registry.

Every command that consumes scans calls ``open_scan_source(path, options)``. A source is
an iterable of `Scan` (points already in the fixed frame, float32, no-returns dropped)
that also fills an `IngestSummary` as it goes (scans/points read, kept, dropped and why).

Kinds (``detect_kind``): ``scanlog`` (mapqual's MCAP scan log), ``bag`` (ROS1 .bag, ROS2
bag folder, bare .mcap), ``graph`` (OctoMap .graph / .log scan graph), ``folder`` (a
folder of per-scan clouds plus a trajectory file). Each kind registers an opener here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from mapqual.core.base.errors import FormatError
from mapqual.core.base.scan import Scan


@dataclass
class IngestOptions:
    """Options shared by `mapqual ingest` and every command that ingests on the fly."""

    cloud_topic: str | None = None
    fixed_frame: str = "map"
    pose: str = "tf"  # tf | odom:TOPIC | pose:TOPIC | tum:FILE | kitti:FILE
    extrinsics: str | None = None  # file or "x y z qx qy qz qw" override of sensor->base
    start: float | None = None  # seconds from the first message
    end: float | None = None
    every: int = 1
    max_pose_gap: float = 0.1  # seconds
    motion_filter: bool = False  # keep scan only if moved > min_translation or turned > min_rotation
    min_translation: float = 0.005
    min_rotation: float = 0.0043
    max_yaw_rate: float | None = None  # turning filter (rad/s)
    pose_noise_level: int = 0
    noise_all_axes: bool = False  # perturb roll/pitch/yaw (default yaw only, as the reference code)
    seed: int = 0
    transform: str | None = None  # rigid transform file applied to poses and points (mapqual align)


@dataclass
class IngestSummary:
    """Counts a source fills while it is read; the CLI prints them."""

    scans_read: int = 0
    scans_kept: int = 0
    points_read: int = 0
    points_kept: int = 0
    dropped: dict = field(default_factory=dict)  # reason -> scans dropped
    points_dropped: dict = field(default_factory=dict)  # reason -> points dropped

    def drop_scan(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    def drop_points(self, reason: str, n: int) -> None:
        if n:
            self.points_dropped[reason] = self.points_dropped.get(reason, 0) + int(n)

    def loss_note(self, share: float = 0.1) -> str | None:
        """A sentence when more than ``share`` of the scans read were dropped for a problem of
        the recording (no transform, a pose not finite, an empty cloud) rather than by a
        filter asked for; None otherwise."""
        problems = {
            k: v
            for k, v in self.dropped.items()
            if k in ("no transform", "pose not finite", "empty", "unreadable")
        }
        lost = sum(problems.values())
        if problems.get("unreadable"):  # any message lost to a damaged file is worth a word
            share = 0.0
        total = self.scans_read + problems.get("unreadable", 0)  # unreadable ones were never read
        if not total or lost <= share * total:
            return None
        reasons = ", ".join(f"{k}: {v}" for k, v in problems.items())
        return f"{lost} of {total} scans dropped ({reasons}); the output holds {self.scans_kept}"

    def why_none(self) -> str:
        """`` (of N read; dropped: reason: n, ...)`` for a "no scan kept" message; '' if none were read."""
        if not self.scans_read:
            return " (none read: the --start/--end window, or the topic, holds no scan?)"
        reasons = "; ".join(f"{k}: {v}" for k, v in self.dropped.items())
        return f" (of {self.scans_read} read" + (f"; dropped: {reasons}" if reasons else "") + ")"

    def as_dict(self) -> dict:
        return {
            "scans_read": self.scans_read,
            "scans_kept": self.scans_kept,
            "points_read": self.points_read,
            "points_kept": self.points_kept,
            "scans_dropped": dict(self.dropped),
            "points_dropped": dict(self.points_dropped),
        }


class ScanSource(Protocol):
    path: Path
    summary: IngestSummary
    frame_id: str

    def __iter__(self) -> Iterator[Scan]: ...

    def __len__(self) -> int:  # number of scans expected (an upper bound when filters apply)
        ...


Opener = Callable[[Path, IngestOptions], ScanSource]
_OPENERS: dict[str, Opener] = {}


def register_source(kind: str, opener: Opener) -> None:
    _OPENERS[kind] = opener


def detect_kind(path: Path) -> str:
    """Which kind of scan source a path is (by suffix and content, never by guessing)."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "bag"
        return "folder"
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        from mapqual.formats.recordings.scanlog import is_scanlog

        return "scanlog" if is_scanlog(path) else "bag"
    if suffix in (".bag", ".db3"):
        return "bag"
    if suffix in (".graph", ".log"):
        return "graph"
    raise FormatError(
        f"{path}: unknown scan source type {suffix!r}; expected a scan log or bag (.mcap), "
        "a ROS1 .bag, a ROS2 bag folder, an OctoMap .graph/.log, or a folder of clouds"
    )


def _load_openers() -> None:
    # Importing each module registers its opener; explicit list, no discovery.
    import importlib

    for mod in (
        "mapqual.formats.recordings.scanlog",
        "mapqual.formats.sources.bag_source",
        "mapqual.formats.octomap.graph",
        "mapqual.formats.sources.folder_source",
    ):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as err:
            if err.name != mod:
                raise


def open_scan_source(path: str | Path, options: IngestOptions | None = None) -> ScanSource:
    """Open any scan source; raises `FormatError` naming the file when it cannot."""
    path = Path(path)
    kind = detect_kind(path)
    _load_openers()
    if kind not in _OPENERS:
        raise FormatError(f"{path}: no reader available for scan sources of kind {kind!r}")
    return _OPENERS[kind](path, options or IngestOptions())
