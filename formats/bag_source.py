"""The ``bag`` scan source: PointCloud2 messages of a recording turned into `Scan`s.

Per cloud message (streamed; only the small pose data — /tf, odometry, pose topics,
trajectory files — is loaded first):

* the cloud topic is ``--cloud-topic`` or, when the bag has exactly one PointCloud2 topic,
  that one;
* the scan time is the cloud's header stamp (its log time if the stamp is zero);
* the sensor pose ``T_fixed_sensor`` comes from ``--pose``:
  ``tf`` — the TF chain ``fixed_frame <- cloud frame_id`` at the scan time;
  ``odom:TOPIC`` — nav_msgs/Odometry poses of ``child_frame_id`` in ``header.frame_id``;
  ``pose:TOPIC`` — PoseStamped / PoseWithCovarianceStamped;
  ``tum:FILE`` / ``kitti:FILE[,TIMES]`` — trajectory files (KITTI without times: by index);
  poses are interpolated (linear + slerp) within ``--max-pose-gap``;
* ``--extrinsics`` (sensor -> base, a file or ``"x y z qx qy qz qw"``) overrides the sensor
  mounting: with ``tf`` the chain ends at the base frame (the JSON ``parent`` field, else the
  cloud frame's TF parent, else ``base_link``); with odom it replaces the TF lookup
  ``child_frame_id <- cloud frame``; pose/tum/kitti poses are the sensor's own unless it is
  given;
* then `ScanPipeline` (every, turning and motion filters, noise, --transform).
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Iterator

import numpy as np

from mapqual.core.errors import BagError, IngestError, TransformError
from mapqual.core.scan import Scan
from mapqual.core.transforms import make_pose
from mapqual.formats import ros_types as rt
from mapqual.formats.bags import TF_TOPICS, Bag, load_tf
from mapqual.formats.sources import IngestOptions, IngestSummary, register_source

log = logging.getLogger("mapqual.ingest")

POSE_TYPES = (rt.POSE_STAMPED, rt.POSE_COV_STAMPED)


class BagScanSource:
    """Iterable of `Scan`; fills ``summary`` and ``notes`` (reason -> first message)."""

    def __init__(self, path: str | Path, options: IngestOptions | None = None) -> None:
        from mapqual.formats.scan_filters import validate_options

        self.path = Path(path)
        self.options = options or IngestOptions()
        validate_options(self.options)
        self.summary = IngestSummary()
        self.notes: dict[str, str] = {}
        self.frame_id = self.options.fixed_frame
        with Bag(self.path) as bag:
            self.cloud_topic = self._pick_cloud_topic(bag)
            self._count = bag.topics[self.cloud_topic].count
            self.bag_start_ns = bag.start_ns
        self._extr = None
        if self.options.extrinsics:
            from mapqual.formats.transform_file import parse_rigid_transform

            self._extr = parse_rigid_transform(self.options.extrinsics, "--extrinsics")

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
        raise BagError(f"{self.path}: several PointCloud2 topics ({', '.join(clouds)}); choose one with --cloud-topic")

    def __len__(self) -> int:
        return int(self._count)

    # pose sources ----------------------------------------------------------------------
    def _pose_function(self, bag: Bag):
        """``(fn, by_index)``: ``fn(stamp_ns, cloud_frame, index) -> T_fixed_sensor`` (raises
        TransformError); ``by_index`` when poses match scans by their index in the bag."""
        o = self.options
        spec = o.pose.strip()
        kind, _, arg = spec.partition(":")
        fixed = o.fixed_frame
        extr = self._extr
        if kind == "tf" and not arg:
            if not any(t in bag.topics for t in TF_TOPICS):
                raise BagError(
                    f"{self.path}: no /tf or /tf_static topic for --pose tf; use --pose odom:TOPIC, pose:TOPIC, "
                    "tum:FILE or kitti:FILE"
                )
            tf = load_tf(bag, o.max_pose_gap)
            self.tf = tf
            if extr is None:
                return (lambda t, frame, i: tf.lookup(fixed, frame, t)), False
            base = extr.parent

            def via_base(t, frame, i):
                b = base or (tf._edges[frame].parent if frame in tf._edges else "base_link")
                return tf.lookup(fixed, b, t) @ extr.matrix

            return via_base, False
        if kind in ("odom", "pose") and arg:
            want = (rt.ODOMETRY,) if kind == "odom" else POSE_TYPES
            bag.require_topic(arg, want, f"--pose {kind}")
            traj, frames = self._read_pose_topic(bag, arg)
            tf = load_tf(bag, o.max_pose_gap) if any(t in bag.topics for t in TF_TOPICS) else None
            parent, child = frames
            if parent != fixed and tf is None:
                raise BagError(
                    f"{self.path}: poses on {arg} are in frame {parent!r}, not the fixed frame {fixed!r}, and the bag "
                    f"has no /tf to relate them; pass --fixed-frame {parent}"
                )

            def from_topic(t, frame, i):
                T = traj.interpolate(t, o.max_pose_gap)
                if parent != fixed:
                    T = tf.lookup(fixed, parent, t) @ T
                if extr is not None:
                    return T @ extr.matrix
                if kind == "pose" or child == frame or not child:
                    return T
                if tf is None:
                    raise TransformError(
                        f"{self.path}: no transform from cloud frame {frame!r} to odometry child frame {child!r} "
                        "(the bag has no /tf); give --extrinsics"
                    )
                return T @ tf.lookup(child, frame, t)

            return from_topic, False
        if kind in ("tum", "kitti") and arg:
            from mapqual.formats.trajectory import read_trajectory

            traj = read_trajectory(spec)
            E = extr.matrix if extr is not None else np.eye(4)
            if traj.stamps_ns is None:
                def by_index(t, frame, i):
                    if i >= len(traj):
                        raise TransformError(f"{traj.source}: no pose for scan {i} (the KITTI file has {len(traj)} poses)")
                    return traj.pose(i) @ E

                return by_index, True
            return (lambda t, frame, i: traj.interpolate(t, o.max_pose_gap) @ E), False
        raise BagError(f"--pose {spec!r}; expected tf, odom:TOPIC, pose:TOPIC, tum:FILE or kitti:FILE")

    def _read_pose_topic(self, bag: Bag, topic: str):
        from mapqual.formats.trajectory import Trajectory

        stamps, pos, quats, frames = [], [], [], None
        for _tp, t, msg in bag.read([topic]):
            pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
            p, q = rt.pose_of(pose)
            st = rt.stamp_to_ns(msg.header.stamp) or t
            if frames is None:
                frames = (str(msg.header.frame_id).lstrip("/"), str(getattr(msg, "child_frame_id", "")).lstrip("/"))
            stamps.append(st)
            pos.append(p)
            quats.append(q / np.linalg.norm(q))
        if not stamps:
            raise BagError(f"{self.path}: pose topic {topic!r} has no messages")
        order = np.argsort(np.asarray(stamps), kind="stable")
        traj = Trajectory(np.asarray(stamps, np.int64)[order], np.asarray(pos)[order], np.asarray(quats)[order], f"{self.path} {topic}")
        return traj, frames

    # iteration -------------------------------------------------------------------------
    def _note(self, reason: str, message: str) -> None:
        if reason not in self.notes:
            self.notes[reason] = message
            log.info("%s: %s", reason, message)

    def __iter__(self) -> Iterator[Scan]:
        from mapqual.formats.pointcloud2 import decode_xyz_fast
        from mapqual.formats.scan_filters import DROP_EMPTY, DROP_NO_TRANSFORM, POINTS_NO_RETURN, ScanPipeline

        o = self.options
        self.summary = IngestSummary()
        self.notes = {}
        pipe = ScanPipeline(o, self.summary)
        with Bag(self.path) as bag:
            pose_at, by_index = self._pose_function(bag)
            t0 = bag.start_ns
            start = None if o.start is None else t0 + int(round(o.start * 1e9))
            end = None if o.end is None else t0 + int(round(o.end * 1e9))
            index = -1
            for topic, log_t, msgtype, raw in bag.messages([self.cloud_topic], None if by_index else start, None if by_index else end):
                index += 1
                if by_index and ((start is not None and log_t < start) or (end is not None and log_t > end)):
                    continue
                msg = bag.deserialize(raw, msgtype, topic)
                n_all = int(msg.height) * int(msg.width)
                pipe.read(n_all)
                if not pipe.take_every(n_all):
                    continue
                stamp = rt.stamp_to_ns(msg.header.stamp) or int(log_t)
                where = f"{self.path} {topic} at {stamp * 1e-9:.3f} s"
                pts, n_noret = decode_xyz_fast(msg, where)
                self.summary.drop_points(POINTS_NO_RETURN, n_noret)
                if pts.shape[0] == 0:
                    pipe.drop(DROP_EMPTY, 0)
                    self._note(DROP_EMPTY, f"{where}: no valid point")
                    continue
                frame = str(msg.header.frame_id).lstrip("/")
                try:
                    T = pose_at(stamp, frame, index)
                except TransformError as err:
                    pipe.drop(DROP_NO_TRANSFORM, pts.shape[0])
                    self._note(DROP_NO_TRANSFORM, str(err))
                    continue
                if not pipe.accept_pose(stamp, T, pts.shape[0]):
                    continue
                yield pipe.finish(stamp, T, pts)
        if self.summary.scans_kept == 0 and self.summary.scans_read > 0:
            why = "; ".join(f"{k}: {v}" for k, v in self.notes.items())
            raise IngestError(f"{self.path}: no scan kept out of {self.summary.scans_read} read" + (f" ({why})" if why else ""))


def open_bag_source(path: Path, options: IngestOptions) -> BagScanSource:
    return BagScanSource(path, options)


register_source("bag", open_bag_source)
