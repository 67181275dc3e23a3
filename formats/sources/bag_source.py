"""The ``bag`` scan source: PointCloud2 messages of a recording turned into `Scan`s.

Per cloud message (streamed, see below):

* the cloud topic is ``--cloud-topic`` or, when the bag has exactly one PointCloud2 topic,
  that one;
* the scan time is the cloud's header stamp (its log time if the stamp is zero), or with
  ``--stamp log`` its log time (pose messages keep their own header stamps);
* the sensor pose ``T_fixed_sensor`` comes from ``--pose``:
  ``tf`` — the TF chain ``fixed_frame <- cloud frame_id`` at the scan time (identity when the
  cloud frame is the fixed frame: a bag without TF whose clouds are already in the map frame);
  ``static[:x y z qx qy qz qw]`` — one pose for every scan (identity when bare; also
  ``x y z roll pitch yaw`` or a transform file): a sensor that did not move;
  ``odom:TOPIC`` — nav_msgs/Odometry poses of ``child_frame_id`` in ``header.frame_id``;
  ``pose:TOPIC`` — PoseStamped / PoseWithCovarianceStamped;
  ``tum:FILE`` / ``kitti:FILE[,TIMES]`` — trajectory files (KITTI without times: by index);
  poses are interpolated (linear + slerp) within ``--max-pose-gap``; when no scan finds a
  pose because the scan and pose times lie on different clocks (simulation time against
  epoch, a log time days away), the error gives both ranges and names ``--stamp``;
* ``--extrinsics`` (sensor -> base, a file or ``"x y z qx qy qz qw"``) overrides the sensor
  mounting: with ``tf`` the chain ends at the base frame (the JSON ``parent`` field, else the
  cloud frame's TF parent, else ``base_link``); with odom it replaces the TF lookup
  ``child_frame_id <- cloud frame``; pose/tum/kitti/static poses are of a body whose frame they do
  not name: sensor pose = body pose x ``--extrinsics``, else x the cloud frame's *static*
  TF link to its parent (base_link -> os_sensor), else the poses are the sensor's own;
* ``--deskew auto|on|off`` (motion compensation): a cloud's per-point times (the drivers'
  fields or ``--point-time``, `mapqual.formats.recordings.point_time`) and the pose source
  looked up every 2 ms across the sweep move each point by the pose at its own time into
  the sensor frame at the scan time (`mapqual.core.base.deskew`); ``auto`` only when the pose
  moves during the sweep; the scan's origin stays the pose at the scan time;
* then `ScanPipeline` (every, turning and motion filters, noise, --transform).

One pass over the bag: pose messages (/tf, /tf_static, the odometry or pose topic) are read
in the same stream as the clouds, and each cloud waits until the stream is
``--max-pose-gap + TF_LOOKAHEAD_S`` seconds (log time) past it before its pose is looked up,
so transforms published up to ``TF_LOOKAHEAD_S`` late are still found. Only a few clouds
are held at a time; nothing else is kept in memory.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import BagError, IngestError, TransformError
from mapqual.core.base.scan import Scan
from mapqual.formats.recordings import ros_types as rt
from mapqual.formats.recordings.bags import TF_TOPICS, TF_TYPES, Bag
from mapqual.formats.sources.base import IngestOptions, IngestSummary

log = logging.getLogger("mapqual.ingest")

POSE_TYPES = (rt.POSE_STAMPED, rt.POSE_COV_STAMPED)
TF_LOOKAHEAD_S = 1.0  # how late (log time) a transform may arrive after the cloud needing it
CLOCK_MISMATCH_RUNS = 10  # scan and pose times further apart than this many run lengths: two clocks
POSE_SOURCES = "tf, static[:x y z qx qy qz qw], odom:TOPIC, pose:TOPIC, tum:FILE or kitti:FILE"
NO_CHILD_FRAME = "(empty child_frame_id)"  # the body of odometry without child_frame_id
POSE_BODY = "(pose body)"  # the body PoseStamped messages give the pose of (they name no frame)


def frame_label(frame: str) -> str:
    """A frame id for a message: quoted, or ``(empty frame_id)``."""
    return repr(frame) if frame else "(empty frame_id)"


def _span(lo_hi) -> str:
    return f"{lo_hi[0] * 1e-9:.3f} .. {lo_hi[1] * 1e-9:.3f} s"


def _apart(seconds: float) -> str:
    return f"{seconds:.4g} s" if seconds < 86400 else f"{seconds / 86400:.4g} days"


class BagScanSource:
    """Iterable of `Scan`; fills ``summary`` and ``notes`` (reason -> first message)."""

    def __init__(self, path: str | Path, options: IngestOptions | None = None) -> None:
        from mapqual.formats.sources.scan_filters import validate_options

        self.path = Path(path)
        self.options = options or IngestOptions()
        validate_options(self.options)
        self.summary = IngestSummary()
        self.notes: dict[str, str] = {}
        self.frame_id = self.options.fixed_frame
        self._bag: Bag | None = Bag(self.path)  # kept open for the first iteration
        try:
            self.cloud_topic = self._pick_cloud_topic(self._bag)
        except BaseException:
            self.close()
            raise
        self._count = self._bag.topics[self.cloud_topic].count
        self.bag_start_ns = self._bag.start_ns
        self._pose_clock: Callable[[], tuple[str, tuple[int, int]] | None] | None = None
        # --stamp choice -> (first, last) scan time (ns) of the clouds read under it
        self.scan_times: dict[str, tuple[int, int]] = {}
        self._by_index = False  # poses matched to scans by index (no times: no deskewing)
        from mapqual.formats.recordings.point_time import parse_point_time

        self._time_spec = parse_point_time(self.options.point_time)
        self._extr = None
        if self.options.extrinsics:
            from mapqual.formats.products.transform_file import parse_rigid_transform

            self._extr = parse_rigid_transform(self.options.extrinsics, "--extrinsics")

    def close(self) -> None:
        if self._bag is not None:
            self._bag.close()
            self._bag = None

    def _pick_cloud_topic(self, bag: Bag) -> str:
        if self.options.cloud_topic:
            bag.require_topic(self.options.cloud_topic, [rt.POINTCLOUD2], "cloud")
            return self.options.cloud_topic
        clouds = bag.topics_of_type(rt.POINTCLOUD2)
        if len(clouds) == 1:
            return clouds[0]
        listing = ", ".join(f"{t.name} ({t.msgtype})" for t in bag.topics.values()) or "none"
        if not clouds:
            raise BagError(f"{self.path}: no sensor_msgs/PointCloud2 topic; topics: {listing}")
        raise BagError(
            f"{self.path}: several PointCloud2 topics ({', '.join(clouds)}); choose one with --cloud-topic"
        )

    def __len__(self) -> int:
        return int(self._count)

    # pose sources ----------------------------------------------------------------------
    def _pose_setup(self, bag: Bag):
        """``(pose_at, by_index, feeders)``.

        ``pose_at(stamp_ns, cloud_frame, index) -> T_fixed_sensor`` raises TransformError;
        ``by_index`` when poses match scans by their index in the bag; ``feeders`` maps the
        pose topics to ``fn(msg, log_time_ns)`` that the stream feeds.
        """
        from mapqual.formats.recordings.tf_buffer import TfBuffer

        o = self.options
        spec = o.pose.strip()
        kind, _, arg = spec.partition(":")
        fixed = o.fixed_frame.lstrip("/")
        extr = self._extr
        tf = TfBuffer(max_pose_gap=o.max_pose_gap, source=str(self.path))
        self.tf = tf
        tf_topics = [t for t in TF_TOPICS if t in bag.topics and bag.topics[t].msgtype in TF_TYPES]
        feeders: dict[str, Callable] = {
            t: (lambda m, _t, static=(t == "/tf_static"): tf.add_tf_message(m, static=static))
            for t in tf_topics
        }

        def mount(frame: str) -> np.ndarray:
            """Body -> sensor for pose sources that give a body pose without a frame name:
            --extrinsics, else the cloud frame's *static* TF link to its parent (e.g.
            base_link -> os_sensor), else identity (the poses are the sensor's own)."""
            if extr is not None:
                return extr.matrix
            edge = tf._edges.get(frame)
            if edge is not None and edge.static:
                if "pose frame" not in self.notes:
                    self.notes["pose frame"] = (
                        f"--pose {spec} taken as the pose of {edge.parent!r}, the static TF parent of "
                        f"{frame!r}"
                    )
                assert edge._static_matrix is not None  # a static edge's
                return edge._static_matrix
            return np.eye(4)

        self._pose_clock = lambda: self._tf_clock(tf)
        if kind == "tf" and not arg:
            if not tf_topics and (extr is not None or self._first_cloud_frame(bag) != fixed):
                frame = self._first_cloud_frame(bag)
                other = f", not the fixed frame {fixed!r}" if extr is None else ""
                same = f", --fixed-frame {frame} (clouds already in the map frame)" if frame else ""
                raise BagError(
                    f"{self.path}: no /tf or /tf_static topic for --pose tf, and the clouds on "
                    f"{self.cloud_topic} are in frame {frame_label(frame)}{other}; use --pose static "
                    f"(a sensor that did not move){same}, or --pose odom:TOPIC, pose:TOPIC, tum:FILE or "
                    "kitti:FILE"
                )
            if extr is None:

                def via_tf(t, frame, i):
                    if frame == fixed:  # already in the fixed frame: identity, with or without TF
                        return np.eye(4)
                    if not frame:
                        raise TransformError(
                            f"{self.path}: a cloud on {self.cloud_topic} has an empty frame_id, so TF "
                            "cannot place it; use --pose static or another --pose source"
                        )
                    if not tf_topics:
                        raise TransformError(
                            f"{self.path}: a cloud on {self.cloud_topic} is in frame {frame_label(frame)}, "
                            f"not the fixed frame {fixed!r}, and the bag has no /tf"
                        )
                    return tf.lookup(fixed, frame, t)

                return via_tf, False, feeders

            def via_base(t, frame, i):
                base = extr.parent or tf.parent_of(frame) or "base_link"
                return tf.lookup(fixed, base, t) @ extr.matrix

            return via_base, False, feeders
        if kind == "static":
            P = np.eye(4)
            if arg.strip():
                from mapqual.formats.products.transform_file import parse_rigid_transform

                P = parse_rigid_transform(arg, "--pose static:").matrix
            self._pose_clock = lambda: None  # timeless
            return (lambda t, frame, i: P @ mount(frame)), False, feeders
        if kind in ("odom", "pose") and arg:
            bag.require_topic(arg, (rt.ODOMETRY,) if kind == "odom" else POSE_TYPES, f"--pose {kind}")
            poses = TfBuffer(max_pose_gap=o.max_pose_gap, source=f"{self.path} {arg}")
            frames: list[str] = []
            label = NO_CHILD_FRAME if kind == "odom" else POSE_BODY

            def feed_pose(msg, log_t):
                pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
                p, q = rt.pose_of(pose)
                parent = str(msg.header.frame_id).lstrip("/") or fixed
                child = (
                    str(getattr(msg, "child_frame_id", "")).lstrip("/") if kind == "odom" else ""
                ) or label
                if not frames:
                    frames.extend((parent, child))
                poses.add_transform(parent, child, rt.stamp_to_ns(msg.header.stamp) or int(log_t), p, q)

            feeders[arg] = feed_pose
            self._pose_clock = lambda: self._tf_clock(poses, f"poses on {arg}") or self._tf_clock(tf)

            def from_topic(t, frame, i):
                if not frames:
                    raise TransformError(f"{self.path}: no message on {arg} before this scan")
                parent, child = frames
                T = poses.lookup(parent, child, t)
                if parent != fixed:
                    if not tf_topics:
                        raise TransformError(
                            f"{self.path}: poses on {arg} are in frame {parent!r}, not the fixed frame "
                            f"{fixed!r}, and the bag has no /tf to relate them; pass --fixed-frame {parent}"
                        )
                    T = tf.lookup(fixed, parent, t) @ T
                if extr is not None:
                    return T @ extr.matrix
                if child == label:
                    return T @ mount(frame)
                if child == frame:
                    return T
                if not tf_topics:
                    raise TransformError(
                        f"{self.path}: no transform from cloud frame {frame_label(frame)} to odometry child "
                        f"frame {child!r} (the bag has no /tf); give --extrinsics"
                    )
                return T @ tf.lookup(child, frame, t)

            return from_topic, False, feeders
        if kind in ("tum", "kitti") and arg:
            from mapqual.formats.products.trajectory import read_trajectory

            traj = read_trajectory(spec)
            self._pose_clock = lambda: (
                None
                if traj.stamps_ns is None or not len(traj)
                else (f"trajectory {traj.source}", (int(traj.stamps_ns[0]), int(traj.stamps_ns[-1])))
            )
            if traj.stamps_ns is None:

                def by_index(t, frame, i):
                    if i >= len(traj):
                        raise TransformError(
                            f"{traj.source}: no pose for scan {i} (the KITTI file has {len(traj)} poses)"
                        )
                    return traj.pose(i) @ mount(frame)

                return by_index, True, feeders
            return (lambda t, frame, i: traj.interpolate(t, o.max_pose_gap) @ mount(frame)), False, feeders
        raise BagError(f"--pose {spec!r}; expected {POSE_SOURCES}")

    def _first_cloud_frame(self, bag: Bag) -> str:
        """The frame_id of the first cloud on the cloud topic ('' if none or empty)."""
        if not hasattr(self, "_first_frame"):
            self._first_frame = ""
            it = bag.messages([self.cloud_topic])
            try:
                for topic, _t, msgtype, raw in it:
                    self._first_frame = str(bag.deserialize(raw, msgtype, topic).header.frame_id).lstrip("/")
                    break
            finally:
                it.close()
        return self._first_frame

    @staticmethod
    def _tf_clock(buf, label: str = "/tf") -> tuple[str, tuple[int, int]] | None:
        """``(label, (first, last))`` stamps (ns) of the dynamic transforms of ``buf``; None if none."""
        stamps = [(e.stamps[0], e.stamps[-1]) for e in buf._edges.values() if not e.static and e.stamps]
        if not stamps:
            return None
        return label, (min(a for a, _ in stamps), max(b for _, b in stamps))

    def clock_problem(self) -> str | None:
        """A sentence when the scan times and the pose times lie on different clocks: their
        ranges more than `CLOCK_MISMATCH_RUNS` run lengths apart (simulation time against
        epoch, a log time days away); None otherwise or before the bag was read."""
        pose = self._pose_clock() if self._pose_clock is not None else None
        scans = self.scan_times.get(self.options.stamp)
        if pose is None or scans is None:
            return None
        label, (lo, hi) = pose

        def gap(r) -> int:
            return max(lo - r[1], r[0] - hi, 0)

        run = max(scans[1] - scans[0], hi - lo, 1_000_000_000)
        if gap(scans) <= CLOCK_MISMATCH_RUNS * run:
            return None
        which = {"header": "header stamps", "log": "log times"}
        mine, other = self.options.stamp, "log" if self.options.stamp == "header" else "header"
        text = (
            f"scan times ({which[mine]} of {self.cloud_topic}) {_span(scans)} and pose times ({label}) "
            f"{_span((lo, hi))} are {_apart(gap(scans) * 1e-9)} apart, far more than the run's "
            f"{run * 1e-9:.3g} s: two different clocks (simulation time against epoch?)"
        )
        alt = self.scan_times.get(other)
        if alt is not None and gap(alt) <= CLOCK_MISMATCH_RUNS * run:
            return text + f"; the clouds' {which[other]} ({_span(alt)}) match: use --stamp {other}"
        alt_text = f" ({_span(alt)})" if alt is not None else ""
        return (
            text + f"; the clouds' {which[other]}{alt_text} do not match either (--stamp {other}): "
            "give poses on the scans' clock or --pose static"
        )

    # iteration -------------------------------------------------------------------------
    def _note(self, reason: str, message: str) -> None:
        if reason not in self.notes:
            self.notes[reason] = message
            log.info("%s: %s", reason, message)

    def _process(self, pipe, pose_at, log_t: int, index: int, msg):
        """One selected cloud -> Scan, or None when dropped (reason recorded)."""
        from mapqual.formats.recordings.pointcloud2 import decode_xyz_fast
        from mapqual.formats.sources.scan_filters import DROP_EMPTY, DROP_NO_TRANSFORM, POINTS_NO_RETURN

        by = {"header": rt.stamp_to_ns(msg.header.stamp) or int(log_t), "log": int(log_t)}
        stamp = by[self.options.stamp]
        for key, t in by.items():
            lo_hi = self.scan_times.get(key)
            self.scan_times[key] = (t, t) if lo_hi is None else (min(lo_hi[0], t), max(lo_hi[1], t))
        where = f"{self.path} {self.cloud_topic} at {stamp * 1e-9:.3f} s"
        times = None
        if self.options.deskew != "off" and not self._by_index:
            from mapqual.formats.recordings.point_time import decode_with_times

            pts, times, label, n_noret = decode_with_times(msg, by["header"], stamp, self._time_spec, where)
            if times is None and self.options.deskew == "on":
                from mapqual.formats.recordings.point_time import KNOWN

                names = ", ".join(str(f.name) for f in msg.fields)
                raise IngestError(
                    f"{self.path}: --deskew on, but the clouds on {self.cloud_topic} carry no per-point time "
                    f"(fields: {names}; the drivers' time fields are {KNOWN}); name the field with "
                    "--point-time FIELD[:s|ms|us|ns], or use --deskew off"
                )
            self.summary.point_time = self.summary.point_time or label
        else:
            pts, n_noret = decode_xyz_fast(msg, where)
        self.summary.drop_points(POINTS_NO_RETURN, n_noret)
        if pts.shape[0] == 0:
            pipe.drop(DROP_EMPTY, 0)
            self._note(DROP_EMPTY, f"{where}: no valid point")
            return None
        frame = str(msg.header.frame_id).lstrip("/")
        try:
            T = pose_at(stamp, frame, index)
        except TransformError as err:
            pipe.drop(DROP_NO_TRANSFORM, pts.shape[0])
            self._note(DROP_NO_TRANSFORM, str(err))
            return None
        if not pipe.accept_pose(stamp, T, pts.shape[0]):
            return None
        if times is not None and times.size:
            pts = self._deskew(pipe, pose_at, frame, index, T, pts, times, where)
            if pts is None:
                return None
        return pipe.finish(stamp, T, pts, inplace=True)

    def _deskew(self, pipe, pose_at, frame: str, index: int, T, pts, times, where: str):
        """The sweep's points moved by the pose at each point's time into the sensor frame at
        the scan time (`mapqual.core.base.deskew`); ``pts`` unchanged when the pose does not
        move during the sweep (``auto``); None when ``--deskew on`` finds no pose over the sweep."""
        from mapqual.core.base import deskew as dk
        from mapqual.formats.sources.scan_filters import DROP_NO_TRANSFORM

        lo, hi = int(times.min()), int(times.max())
        if hi == lo:
            return pts
        knots = dk.knot_times(lo, hi)
        try:
            poses = np.stack([pose_at(int(t), frame, index) for t in knots])
        except TransformError as err:
            span = f"{lo * 1e-9:.3f} .. {hi * 1e-9:.3f} s"
            if self.options.deskew == "on":
                pipe.drop(DROP_NO_TRANSFORM, pts.shape[0])
                self._note(
                    DROP_NO_TRANSFORM, f"{err} (--deskew on needs the pose over the whole sweep, {span})"
                )
                return None
            self._note(
                "not deskewed", f"{where}: no pose over the whole sweep ({span}), mapped with one pose: {err}"
            )
            return pts
        if self.options.deskew == "auto" and not dk.moves(poses):
            return pts
        out, correction = dk.deskew_points(pts, times, knots, poses, T)
        self.summary.sweeps_deskewed += 1
        self.summary.deskew_max_correction = max(self.summary.deskew_max_correction, correction)
        return out

    def __iter__(self) -> Iterator[Scan]:
        from mapqual.formats.sources.scan_filters import (
            DROP_NO_TRANSFORM,
            DROP_UNREADABLE,
            NOTE_WINDOW,
            ScanPipeline,
            outside_window_note,
        )

        o = self.options
        self.summary = IngestSummary()
        self.notes = {}
        self.scan_times = {}
        pipe = ScanPipeline(o, self.summary, recentring=getattr(self, "recentring", None))
        bag, self._bag = (self._bag or Bag(self.path)), None
        try:
            pose_at, by_index, feeders = self._pose_setup(bag)
            self._by_index = by_index
            if by_index and o.deskew == "on":
                raise IngestError(
                    f"{self.path}: --deskew on needs poses with times; --pose {o.pose} matches poses to "
                    "scans by index (give the KITTI file its times: kitti:FILE,TIMES), or use --deskew off"
                )
            t0 = bag.start_ns
            start = None if o.start is None else t0 + int(round(o.start * 1e9))
            end = None if o.end is None else t0 + int(round(o.end * 1e9))
            wait = int(round((o.max_pose_gap + TF_LOOKAHEAD_S) * 1e9))
            # from the bag's start (static transforms come first), to `wait` past the window
            stop = None if end is None else end + wait
            cloud_topic = self.cloud_topic
            pending: deque = deque()
            index = -1
            in_window = 0
            for topic, log_t, msgtype, raw in bag.messages([cloud_topic, *feeders], None, stop):
                if topic == cloud_topic:
                    index += 1
                    if (start is not None and log_t < start) or (end is not None and log_t > end):
                        continue
                    in_window += 1
                    msg = bag.deserialize(raw, msgtype, topic)
                    n_all = int(msg.height) * int(msg.width)
                    pipe.read(n_all)
                    if not pipe.take_every(n_all):
                        continue
                    if not feeders:
                        scan = self._process(pipe, pose_at, log_t, index, msg)
                        if scan is not None:
                            yield scan
                        continue
                    pending.append((log_t, index, msg))
                else:
                    feeders[topic](bag.deserialize(raw, msgtype, topic), log_t)
                while pending and log_t >= pending[0][0] + wait:
                    scan = self._process(pipe, pose_at, *pending.popleft())
                    if scan is not None:
                        yield scan
            while pending:
                scan = self._process(pipe, pose_at, *pending.popleft())
                if scan is not None:
                    yield scan
            note = outside_window_note(self._count, in_window, o)
            if note:
                self._note(NOTE_WINDOW, note)
            missing = int(self._count) - (index + 1)
            if stop is None and missing > 0:  # the file's summary lists clouds the reader never returned
                self.summary.drop_scan(DROP_UNREADABLE, missing)
                self._note(
                    DROP_UNREADABLE,
                    f"{self.path}: the file lists {self._count} messages on {cloud_topic} but "
                    f"{index + 1} could be read (a damaged file?)",
                )
        finally:
            bag.close()
        if self.summary.scans_kept == 0 and self.summary.scans_read > 0:
            clock = self.clock_problem() if DROP_NO_TRANSFORM in self.summary.dropped else None
            if clock:
                raise IngestError(f"{self.path}: no scan kept out of {self.summary.scans_read} read: {clock}")
            why = "; ".join(f"{k}: {v}" for k, v in self.notes.items())
            raise IngestError(
                f"{self.path}: no scan kept out of {self.summary.scans_read} read"
                + (f" ({why})" if why else "")
            )


def open_bag_source(path: Path, options: IngestOptions) -> BagScanSource:
    return BagScanSource(path, options)
