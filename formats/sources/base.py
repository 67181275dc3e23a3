"""The shared types of scan sources: options, the summary a source fills, the protocol.

Every scan source (`mapqual.formats.recordings.scanlog`, `mapqual.formats.sources.bag_source`,
`mapqual.formats.octomap.graph`, `mapqual.formats.sources.folder_source`,
`mapqual.formats.sources.cloud_source`) imports these from
here, never from `mapqual.formats.sources.registry`: the registry names the sources' openers
(through `mapqual.formats.kinds`), so a source importing the registry back would close a cycle.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:  # numpy stays unloaded: the CLI reads IngestOptions' defaults at start
    from mapqual.core.base.scan import Scan


STAMPS = ("header", "log")  # IngestOptions.stamp: a scan's time is its header stamp or its log time
DESKEW = ("auto", "on", "off")  # IngestOptions.deskew (mapqual.core.base.deskew)


@dataclass
class IngestOptions:
    """Options shared by `mapqual ingest` and every command that ingests on the fly."""

    cloud_topic: str | None = None
    fixed_frame: str = "map"
    pose: str = "tf"  # tf | odom:TOPIC | pose:TOPIC | tum:FILE | kitti:FILE | static[:x y z qx qy qz qw]
    extrinsics: str | None = None  # file or "x y z qx qy qz qw" override of sensor->base
    start: float | None = None  # seconds from the first message
    end: float | None = None
    every: int = 1
    max_pose_gap: float = 0.1  # seconds
    stamp: str = "header"  # scan time: the cloud's header stamp (log time if zero) | its log time
    motion_filter: bool = False  # keep scan only if moved > min_translation or turned > min_rotation
    min_translation: float = 0.005
    min_rotation: float = 0.0043
    max_yaw_rate: float | None = None  # turning filter (rad/s)
    pose_noise_level: int = 0
    noise_all_axes: bool = False  # perturb roll/pitch/yaw (default yaw only, as the reference code)
    seed: int = 0
    transform: str | None = None  # rigid transform file applied to poses and points (mapqual align)
    origin: tuple[float, float, float] | None = None  # sensor origin of a cloud file's scans (fixed frame)
    classes: tuple[int, ...] | None = None  # LAS/LAZ cloud files: classification codes kept (None: all)
    returns: str = "all"  # LAS/LAZ cloud files: all | first | last returns
    deskew: str = "auto"  # bags: auto (per-point time and a pose moving in the sweep) | on | off
    point_time: str | None = None  # bags: "FIELD[:unit]" per-point time (default: the drivers' fields)
    recentre: str = "auto"  # auto | none | "X Y Z" | a file with a stored shift (formats/clouds/georef.py)


@dataclass
class IngestSummary:
    """Counts a source fills while it is read; the CLI prints them."""

    scans_read: int = 0
    scans_kept: int = 0
    points_read: int = 0
    points_kept: int = 0
    dropped: dict = field(default_factory=dict)  # reason -> scans dropped
    points_dropped: dict = field(default_factory=dict)  # reason -> points dropped
    point_time: str = ""  # the per-point time field found (label), '' when none
    sweeps_deskewed: int = 0
    deskew_max_correction: float = 0.0  # m, the largest point correction of any deskewed sweep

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
        out = {
            "scans_read": self.scans_read,
            "scans_kept": self.scans_kept,
            "points_read": self.points_read,
            "points_kept": self.points_kept,
            "scans_dropped": dict(self.dropped),
            "points_dropped": dict(self.points_dropped),
        }
        if self.point_time:  # the deskewing counts, for sources whose clouds carry per-point times
            out.update(
                point_time=self.point_time,
                sweeps_deskewed=self.sweeps_deskewed,
                deskew_max_correction_m=self.deskew_max_correction,
            )
        return out


class ScanSource(Protocol):
    """What every scan source offers: an iterable of `Scan` that fills its `IngestSummary`."""

    path: Path
    summary: IngestSummary
    frame_id: str

    def __iter__(self) -> Iterator[Scan]: ...

    def __len__(self) -> int:  # number of scans expected (an upper bound when filters apply)
        ...


Opener = Callable[[Path, IngestOptions], ScanSource]
"""``opener(path, options)`` -> a `ScanSource`; `mapqual.formats.kinds` names one per kind."""
