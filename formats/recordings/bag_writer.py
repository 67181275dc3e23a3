"""Writing real bags (ROS 2 MCAP/sqlite3 folders, bare MCAP, ROS 1 ``.bag``) through rosbags.

The simulator streams its scans into a `BagWriter`; tests use it to build fixtures.
Messages are rosbags ROS 2 message instances (see `mapqual.formats.recordings.ros_types` builders and
`mapqual.formats.recordings.pointcloud2.encode_pointcloud2`); for ROS 1 they are converted to the ROS 1
classes (``Header.seq`` = 0) and the ROS 1 message definitions are embedded.

Formats (``format``, ``storage``):

* ``"ros2"`` + ``"mcap"`` (default): a ROS 2 bag folder ``PATH/`` with ``metadata.yaml`` and
  ``PATH.mcap`` — or, when ``PATH`` ends in ``.mcap``, that single bare MCAP file (ros2
  profile, CDR), which Foxglove and ``ros2 bag play`` read directly;
* ``"ros2"`` + ``"sqlite3"``: a ROS 2 bag folder with a ``.db3`` file;
* ``"ros1"``: a ROS 1 ``.bag`` file (``PATH`` must end in ``.bag``).

Outputs are atomic (written in a hidden sibling folder, renamed on `close`): a previous bag
at the path survives any failure and is replaced only by a complete new one, and a folder
that is not a ROS 2 bag is never replaced (`BagError` at `open`). Outputs are
deterministic: the same messages give byte-identical files (the log time of each message is
its stamp; no wall-clock time is written). ``/tf_static`` is written latched (ROS 1) /
transient-local (ROS 2), as the TF tools expect.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

from mapqual.core.base.errors import BagError
from mapqual.formats.files.atomic import _swap_in, full_disk_named, make_temp_dir, naming_full_disk
from mapqual.formats.files.folder_lock import make_output_folder
from mapqual.formats.recordings import ros_types as rt
from mapqual.formats.recordings.bag_versions import DEFAULT_ROSBAG2_VERSION, checked_rosbag2_version

FORMATS = ("ros2", "ros1")
STORAGES = ("mcap", "sqlite3")


def _static_qos():
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return [
        Qos(
            QosHistory.KEEP_LAST,
            1,
            QosReliability.RELIABLE,
            QosDurability.TRANSIENT_LOCAL,
            zero,
            zero,
            QosLiveliness.AUTOMATIC,
            zero,
            False,
        )
    ]


class BagWriter:
    """Streaming bag writer: ``open()``, any number of ``write*()``, ``close()`` (or ``with``)."""

    def __init__(
        self,
        path: str | os.PathLike,
        format: str = "ros2",
        storage: str = "mcap",
        version: int = DEFAULT_ROSBAG2_VERSION,
    ) -> None:
        self.path = Path(path)
        if format not in FORMATS:
            raise BagError(f"{self.path}: bag format {format!r}; expected one of {FORMATS}")
        checked_version = checked_rosbag2_version(version)
        if storage not in STORAGES:
            raise BagError(f"{self.path}: bag storage {storage!r}; expected one of {STORAGES}")
        if format == "ros1" and self.path.suffix != ".bag":
            raise BagError(f"{self.path}: a ROS 1 bag must be named *.bag")
        if format == "ros2" and self.path.suffix == ".bag":
            raise BagError(f"{self.path}: a ROS 2 bag cannot be named *.bag (that suffix means ROS 1)")
        self.format = format
        self.bare_mcap = format == "ros2" and storage == "mcap" and self.path.suffix == ".mcap"
        self.storage = storage
        self.version = checked_version
        self._writer: Any = None  # rosbags' rosbag1 or rosbag2 Writer, by self.format
        self._tmpdir: Path | None = None
        self._inner: Path | None = None
        self._connections: dict[tuple[str, str], object] = {}
        self.counts: dict[str, int] = {}

    # lifecycle -------------------------------------------------------------------------
    def open(self) -> BagWriter:
        if self._writer is not None:
            raise BagError(f"{self.path}: writer already open")
        self._check_destination()
        make_output_folder(self.path.parent)
        self._tmpdir = make_temp_dir(self.path, ".part")  # after removing a killed run's
        try:
            if self.format == "ros1":
                from rosbags.rosbag1 import Writer as Writer1

                self._inner = self._tmpdir / self.path.name
                self._writer = Writer1(self._inner)
            else:
                from rosbags.rosbag2 import StoragePlugin
                from rosbags.rosbag2 import Writer as Writer2

                plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
                self._inner = self._tmpdir / (self.path.stem if self.bare_mcap else self.path.name)
                self._writer = Writer2(self._inner, version=self.version, storage_plugin=plugin)
            self._writer.open()
        except Exception as err:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._writer = None
            raise BagError(f"{self.path}: cannot open bag for writing ({err})") from err
        return self

    def _check_destination(self) -> None:
        """Refuse to replace anything but a bag: a folder without ``metadata.yaml`` that holds
        files is someone's data, never deleted to make room for a bag."""
        p = self.path
        if p.is_dir() and not (p / "metadata.yaml").exists() and any(p.iterdir()):
            raise BagError(
                f"{p}: exists and is a folder that is not a ROS 2 bag; refusing to replace it (choose "
                "another path)"
            )

    def close(self) -> Path:
        """Finish the bag and move it into place; returns the final path.

        A previous bag at the path is replaced only once the new one is complete: a file is
        replaced atomically; a folder is moved aside, the new bag moved in, then the old one
        deleted (and restored if the move fails), so a failure never loses the previous bag.
        """
        if self._writer is None:
            raise BagError(f"{self.path}: writer is not open")
        writer, self._writer = self._writer, None
        assert self._inner is not None and self._tmpdir is not None  # set by open()
        try:
            writer.close()
            src = self._inner
            if self.bare_mcap:
                src = self._inner / f"{self._inner.name}.mcap"
            self._check_destination()
            _publish(src)
            dest = self.path
            if dest.exists() and (dest.is_dir() or src.is_dir()):
                _swap_in(src, dest)  # the old one moved aside under a name a rerun recognises
            else:
                os.replace(src, dest)  # a file replaces a file atomically
        except BaseException as err:
            named = full_disk_named(err, self.path, self._tmpdir, inside=False)
            if named is not err:
                raise named from err
            raise
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Drop everything written; the destination is untouched."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort() if hasattr(writer, "abort") else None
            except Exception:  # pragma: no cover - best effort clean-up
                pass
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    # writing ---------------------------------------------------------------------------
    def _connection(self, topic: str, msgtype: str):
        key = (topic, msgtype)
        conn = self._connections.get(key)
        if conn is None:
            if any(t == topic for t, _ in self._connections):
                raise BagError(f"{self.path}: topic {topic!r} already has another message type")
            static = topic == "/tf_static"
            if self.format == "ros1":
                conn = self._writer.add_connection(
                    topic, msgtype, typestore=rt.ros1_typestore(), latching=1 if static else None
                )
            else:
                conn = self._writer.add_connection(
                    topic,
                    msgtype,
                    typestore=rt.ros2_typestore(),
                    offered_qos_profiles=_static_qos() if static else (),
                )
            self._connections[key] = conn
        return conn

    def write(self, topic: str, stamp_ns: int, msg, log_time_ns: int | None = None) -> None:
        """Write one ROS 2 message instance; its log time is ``log_time_ns`` or ``stamp_ns``."""
        if self._writer is None:
            raise BagError(f"{self.path}: writer is not open")
        msgtype = type(msg).__msgtype__
        conn = self._connection(topic, msgtype)
        if self.format == "ros1":
            data = rt.ros1_typestore().serialize_ros1(rt.to_ros1(msg), msgtype)
        else:
            data = rt.ros2_typestore().serialize_cdr(msg, msgtype)
        with naming_full_disk(self.path, self._tmpdir, inside=False):  # a full disk names the bag
            self._writer.write(conn, int(stamp_ns if log_time_ns is None else log_time_ns), data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_cloud(
        self, topic: str, stamp_ns: int, points, frame_id: str, fields=None, shape=None, is_bigendian=False
    ) -> None:
        """Encode and write a ``sensor_msgs/PointCloud2`` (see `encode_pointcloud2`)."""
        from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2

        self.write(
            topic,
            stamp_ns,
            encode_pointcloud2(
                points, frame_id, stamp_ns, fields=fields, shape=shape, is_bigendian=is_bigendian
            ),
        )

    def write_tf(self, stamp_ns: int, transforms: Iterable[tuple], static: bool = False) -> None:
        """Write one ``tf2_msgs/TFMessage`` on ``/tf`` (or ``/tf_static``).

        transforms: ``(parent, child, translation (3,), quaternion xyzw (4,))`` tuples, all
        stamped ``stamp_ns``.
        """
        items = [rt.make_transform_stamped(stamp_ns, p, c, t, q) for p, c, t, q in transforms]
        self.write("/tf_static" if static else "/tf", stamp_ns, rt.make_tf_message(items))

    def write_odometry(
        self, topic: str, stamp_ns: int, frame_id: str, child_frame_id: str, translation, quat
    ) -> None:
        self.write(topic, stamp_ns, rt.make_odometry(stamp_ns, frame_id, child_frame_id, translation, quat))

    def write_pose(self, topic: str, stamp_ns: int, frame_id: str, translation, quat) -> None:
        """Write a ``geometry_msgs/PoseStamped``."""
        self.write(topic, stamp_ns, rt.make_pose_stamped(stamp_ns, frame_id, translation, quat))


def _publish(path: Path) -> None:
    """Plain umask permissions on the finished bag (the private temporary folder is 0700)."""
    mask = os.umask(0)
    os.umask(mask)
    for p in [path, *(path.rglob("*") if path.is_dir() else [])]:
        try:
            os.chmod(p, (0o777 if p.is_dir() else 0o666) & ~mask)
        except OSError:  # pragma: no cover - best effort
            pass


def write_scan_bag(
    path: str | os.PathLike,
    messages: Iterable[tuple[str, int, object]],
    format: str = "ros2",
    storage: str = "mcap",
    version: int = DEFAULT_ROSBAG2_VERSION,
) -> Path:
    """Write ``(topic, stamp_ns, ros2_message)`` tuples to a bag in one call; returns the path."""
    writer = BagWriter(path, format=format, storage=storage, version=version)
    with writer:
        for topic, stamp_ns, msg in messages:
            writer.write(topic, stamp_ns, msg)
    return writer.path
