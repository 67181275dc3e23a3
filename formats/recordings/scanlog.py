"""mapqual's scan log: one MCAP file that standard tools (Foxglove, rosbags, ros2 bag) read.

Layout (format ``mapqual-scanlog`` version 1):

* MCAP profile ``ros2``, ``ros2msg`` schemas, CDR messages, uncompressed chunks;
* ``/mapqual/cloud`` — ``sensor_msgs/msg/PointCloud2``: the scan's points in the fixed
  frame (``header.frame_id``), float32 x y z, ``height`` 1, no no-returns;
* ``/mapqual/sensor_pose`` — ``geometry_msgs/msg/PoseStamped``: the sensor origin and
  orientation in the fixed frame (the mapping pose, noise included if any);
  both messages of a scan carry the scan's stamp as header stamp and log time;
* MCAP metadata record ``mapqual``: ``format``, ``format_version``, ``fixed_frame``,
  ``scans``, ``points`` and JSON strings ``provenance`` and ``ingest_summary``.

`ScanLogWriter` streams scans into a temporary sibling file renamed on `close` (an aborted
run leaves nothing). `ScanLog` reads it back as `Scan`s; it is also the ``scanlog`` scan
source (selection filters, noise and ``--transform`` apply; pose options do not).
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.core.base.scan import Scan
from mapqual.formats.files.atomic import full_disk_named, make_temp_file, naming_full_disk
from mapqual.formats.files.folder_lock import make_output_folder
from mapqual.formats.recordings import ros_types as rt
from mapqual.formats.sources.base import IngestOptions, IngestSummary

if TYPE_CHECKING:
    from mapqual.formats.recordings.mcap_stream import McapStreamWriter

FORMAT_NAME = "mapqual-scanlog"
FORMAT_VERSION = 1
CLOUD_TOPIC = "/mapqual/cloud"
POSE_TOPIC = "/mapqual/sensor_pose"
META_NAME = "mapqual"


def _cdr_string(text: str) -> bytes:
    b = text.encode("utf-8") + b"\0"
    return struct.pack("<I", len(b)) + b


def _stamp(t: int) -> bytes:
    return struct.pack("<iI", t // 1_000_000_000, t % 1_000_000_000)


def _pad(n: int, k: int) -> bytes:
    """Padding bytes after ``n`` payload bytes (CDR aligns relative to the payload start)."""
    return b"\0" * ((-n) % k)


# the three PointFields x, y, z (FLOAT32, offsets 0/4/8), CDR-encoded, starting 4-aligned
_XYZ_FIELDS = struct.pack("<I", 3) + b"".join(
    _cdr_string(c)
    + _pad(len(_cdr_string(c)), 4)
    + struct.pack("<IB", 4 * i, 7)
    + b"\0\0\0"
    + struct.pack("<I", 1)
    for i, c in enumerate("xyz")
)


def xyz_cloud_cdr_parts(stamp_ns: int, frame_cdr: bytes, pts: np.ndarray) -> list:
    """CDR of a ``sensor_msgs/PointCloud2`` (height 1, x y z float32, dense) as byte pieces,
    the points as a zero-copy memoryview."""
    n = int(pts.shape[0])
    head = b"\x00\x01\x00\x00" + _stamp(stamp_ns) + frame_cdr
    head += _pad(len(head) - 4, 4) + struct.pack("<II", 1, n) + _XYZ_FIELDS + b"\x00"
    head += _pad(len(head) - 4, 4) + struct.pack("<III", 12, 12 * n, 12 * n)
    # numpy's stubs declare ndarray a Buffer only for Python >= 3.12 (__buffer__)
    return [head, memoryview(pts.reshape(-1).view(np.uint8)) if n else b"", b"\x01"]  # type: ignore[arg-type]


def pose_stamped_cdr(stamp_ns: int, frame_cdr: bytes, pose: np.ndarray) -> bytes:
    """CDR of a ``geometry_msgs/PoseStamped`` (position x y z, orientation x y z w)."""
    head = b"\x00\x01\x00\x00" + _stamp(stamp_ns) + frame_cdr
    head += _pad(len(head) - 4, 8)
    return head + struct.pack("<7d", *(float(v) for v in pose))


class _Cdr:
    """Little-endian CDR reader for the two messages of a scan log (alignment relative to the
    payload after the 4-byte encapsulation header); None from `pose`/`cloud` when the bytes are
    not what `ScanLogWriter` writes, and the caller decodes them with rosbags instead. Reading
    without rosbags spares its type store's import (~0.1 s of every command that reads a log)."""

    def __init__(self, data) -> None:
        self.b = bytes(data) if not isinstance(data, (bytes, memoryview)) else data
        self.pos = 4

    def _at(self, k: int) -> int:
        self.pos += (-(self.pos - 4)) % k
        return self.pos

    def u32(self) -> int:
        (v,) = struct.unpack_from("<I", self.b, self._at(4))
        self.pos += 4
        return v

    def u8(self) -> int:
        v = self.b[self.pos]
        self.pos += 1
        return int(v)

    def string(self) -> str:
        n = self.u32()
        raw = bytes(self.b[self.pos : self.pos + n])
        if n == 0 or len(raw) != n or raw[-1:] != b"\0":
            raise ValueError("bad CDR string")
        self.pos += n
        return raw[:-1].decode("utf-8")

    def header(self) -> None:
        if bytes(self.b[:2]) != b"\x00\x01":  # CDR little-endian
            raise ValueError("not little-endian CDR")
        self.u32()
        self.u32()
        self.string()

    @classmethod
    def pose(cls, data) -> tuple[np.ndarray, np.ndarray] | None:
        try:
            r = cls(data)
            r.header()
            v = struct.unpack_from("<7d", r.b, r._at(8))
        except (ValueError, struct.error, IndexError, UnicodeDecodeError):
            return None
        return np.array(v[:3], np.float64), np.array(v[3:], np.float64)

    @classmethod
    def cloud(cls, data):
        from types import SimpleNamespace as NS

        try:
            r = cls(data)
            r.header()
            height, width = r.u32(), r.u32()
            fields = []
            for _ in range(r.u32()):
                name = r.string()
                offset = r.u32()
                datatype = r.u8()
                fields.append(NS(name=name, offset=offset, datatype=datatype, count=r.u32()))
            big = r.u8()
            point_step, row_step = r.u32(), r.u32()
            n = r.u32()
            if r.pos + n + 1 > len(r.b):  # the data, then is_dense
                raise ValueError("truncated data")
            data = memoryview(r.b)[r.pos : r.pos + n]
        except (ValueError, struct.error, IndexError, UnicodeDecodeError):
            return None
        return NS(
            height=height,
            width=width,
            fields=fields,
            is_bigendian=bool(big),
            point_step=point_step,
            row_step=row_step,
            data=data,
        )


class ScanLogWriter:
    """Streaming writer: ``open()``, ``write(scan)`` per scan, ``close(summary)`` (or ``with``)."""

    def __init__(
        self,
        path: str | os.PathLike,
        fixed_frame: str = "map",
        provenance: dict | None = None,
        chunk_size: int = 4 * 1024 * 1024,
    ) -> None:
        from mapqual.core.base.provenance import provenance as make_prov

        self.path = Path(path)
        self.fixed_frame = fixed_frame
        self.provenance: dict = make_prov() if provenance is None else provenance
        self.chunk_size = chunk_size
        self._writer: McapStreamWriter | None = None
        self.scans = 0
        self.points = 0

    def open(self) -> ScanLogWriter:
        from mapqual.core._version import __version__
        from mapqual.formats.recordings.mcap_stream import McapStreamWriter

        make_output_folder(self.path.parent)
        fd, self._tmp = make_temp_file(self.path, self.path.stem, ".part.mcap")  # a killed run's removed
        self._fh = os.fdopen(fd, "wb")
        self._writer = McapStreamWriter(self._fh, chunk_size=self.chunk_size)
        self._writer.start("ros2", f"{FORMAT_NAME} {FORMAT_VERSION} (mapqual {__version__})")
        store = rt.ros2_typestore()
        self._chan = {}
        for i, (topic, msgtype) in enumerate(
            ((CLOUD_TOPIC, rt.POINTCLOUD2), (POSE_TOPIC, rt.POSE_STAMPED)), 1
        ):
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            self._writer.add_schema(i, msgtype, "ros2msg", msgdef.encode())
            self._writer.add_channel(i, i, topic, "cdr", {"offered_qos_profiles": ""})
            self._chan[topic] = i
        self._writer.add_metadata(META_NAME, self._meta())
        self._frame_cdr = _cdr_string(self.fixed_frame)
        return self

    def _meta(self) -> dict:
        """The metadata record; written at open (so a truncated log still says what it is) and,
        complete with counts and the ingest summary, at close (readers use the last one)."""
        return {
            "format": FORMAT_NAME,
            "format_version": str(FORMAT_VERSION),
            "fixed_frame": self.fixed_frame,
            "provenance": json.dumps(self.provenance, default=str),
        }

    def write(self, scan: Scan) -> None:
        """Append one scan (its points are referenced until the chunk is written, not copied)."""
        if self._writer is None:
            raise FormatError(f"{self.path}: scan log writer is not open")
        t = int(scan.stamp_ns)
        pts = np.ascontiguousarray(scan.points, dtype=np.float32)
        pose = np.concatenate([np.asarray(scan.origin, np.float64), np.asarray(scan.orientation, np.float64)])
        with naming_full_disk(self.path, self._tmp):  # a full disk names the scan log
            self._writer.add_message(
                self._chan[POSE_TOPIC], t, [pose_stamped_cdr(t, self._frame_cdr, pose)], sequence=self.scans
            )
            self._writer.add_message(
                self._chan[CLOUD_TOPIC], t, xyz_cloud_cdr_parts(t, self._frame_cdr, pts), sequence=self.scans
            )
        self.scans += 1
        self.points += int(pts.shape[0])

    def close(self, summary: IngestSummary | dict | None = None, **extra) -> Path:
        if self._writer is None:
            raise FormatError(f"{self.path}: scan log writer is not open")
        summ = summary.as_dict() if isinstance(summary, IngestSummary) else (summary or {})
        meta = self._meta()
        meta.update(
            scans=str(self.scans),
            points=str(self.points),
            ingest_summary=json.dumps(summ, default=str),
            complete="true",
        )
        meta.update({k: v if isinstance(v, str) else json.dumps(v, default=str) for k, v in extra.items()})
        try:
            self._writer.add_metadata(META_NAME, meta)
            self._writer.finish()
            self._fh.close()
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(self._tmp, 0o666 & ~mask)  # mkstemp made it private (0600)
            os.replace(self._tmp, self.path)
        except BaseException as err:
            self.abort()
            named = full_disk_named(err, self.path, self._tmp)
            if named is not err:
                raise named from err
            raise
        self._writer = None
        return self.path

    def abort(self) -> None:
        self._writer = None
        try:
            self._fh.close()
        except Exception:
            pass
        try:
            self._tmp.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> ScanLogWriter:
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc_type is None:
            if self._writer is not None:
                self.close()
        else:
            self.abort()
        return False


def read_scanlog_meta(path: str | Path) -> dict:
    """The ``mapqual`` metadata record (JSON fields decoded); FormatError if not a scan log."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            reader = make_reader(fh)
            recs = [m for m in reader.iter_metadata() if m.name == META_NAME]
            summary = reader.get_summary()
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except (McapError, OSError, ValueError, EOFError, AssertionError) as err:
        raise FormatError(f"{path}: cannot read MCAP file ({err}; truncated or corrupt?)") from err
    if not recs or recs[-1].metadata.get("format") != FORMAT_NAME:
        raise FormatError(
            f"{path}: not a mapqual scan log (no '{META_NAME}' metadata record of format {FORMAT_NAME})"
        )
    meta: dict = dict(recs[-1].metadata)  # str values, parsed here
    for k in ("provenance", "ingest_summary", "notes"):
        if k in meta:
            try:
                meta[k] = json.loads(meta[k])
            except json.JSONDecodeError as err:
                raise FormatError(f"{path}: metadata field {k!r} is not valid JSON ({err})") from err
    for k in ("format_version", "scans", "points"):
        if k in meta:
            meta[k] = int(meta[k])
    if meta.get("format_version", 0) > FORMAT_VERSION:
        raise FormatError(
            f"{path}: scan log format version {meta['format_version']} is newer than this mapqual "
            f"({FORMAT_VERSION})"
        )
    meta["_channels"] = sorted(ch.topic for ch in summary.channels.values()) if summary else []
    if summary and summary.statistics:
        meta["_start_ns"] = int(summary.statistics.message_start_time)
        meta["_end_ns"] = int(summary.statistics.message_end_time)
    return meta


def is_scanlog(path: str | Path) -> bool:
    """True when ``path`` is an MCAP file written as a mapqual scan log.

    Reads only the MCAP header (library ``mapqual-scanlog ...``), so a truncated scan log is
    still recognised (and then reported as truncated rather than as a strange bag).
    """
    import struct

    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError:
        return False
    if len(head) < 21 or head[:8] != b"\x89MCAP0\r\n" or head[8] != 0x01:
        return False
    try:
        (n,) = struct.unpack_from("<I", head, 17)
        off = 21 + n
        (m,) = struct.unpack_from("<I", head, off)
        library = head[off + 4 : off + 4 + m].decode("utf-8", "replace")
    except struct.error:
        return False
    return library.startswith(FORMAT_NAME)


class ScanLog:
    """A scan log read as a scan source (``for scan in ScanLog(path): ...``)."""

    def __init__(self, path: str | Path, options: IngestOptions | None = None) -> None:
        from mapqual.formats.sources.scan_filters import validate_options

        self.path = Path(path)
        self.meta = read_scanlog_meta(self.path)
        self.frame_id = self.meta.get("fixed_frame", "map")
        self.options = options or IngestOptions(fixed_frame=self.frame_id)
        validate_options(self.options)
        o = self.options
        ignored = [
            name
            for name, on in (
                ("--cloud-topic", o.cloud_topic),
                ("--pose", o.pose not in ("tf", "")),
                ("--extrinsics", o.extrinsics),
                ("--max-pose-gap", o.max_pose_gap != 0.1),
                ("--stamp", getattr(o, "stamp", "header") != "header"),
                ("--point-time", getattr(o, "point_time", None)),
                ("--fixed-frame", o.fixed_frame not in (self.frame_id, "map")),
            )
            if on
        ]
        if ignored:
            import logging

            logging.getLogger("mapqual.ingest").warning(
                "%s: a scan log already holds posed scans in %r; %s ignored",
                self.path,
                self.frame_id,
                ", ".join(ignored),
            )
        self.summary = IngestSummary()
        self.notes: dict[str, str] = {}

    def __len__(self) -> int:
        return int(self.meta.get("scans", 0))

    def describe(self) -> dict:
        m = {k: v for k, v in self.meta.items() if not k.startswith("_")}
        start, end = self.meta.get("_start_ns", 0), self.meta.get("_end_ns", 0)
        return {
            "path": str(self.path),
            "kind": "scanlog",
            **m,
            "start_s": start * 1e-9,
            "end_s": end * 1e-9,
            "duration_s": (end - start) * 1e-9,
            "topics": self.meta.get("_channels", []),
        }

    def _raw_scans(self) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """(stamp_ns, origin (3,), quaternion (4,), points in the fixed frame), in time order."""
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        from mapqual.formats.recordings.pointcloud2 import decode_xyz_fast

        store = None  # rosbags' type store, only for messages `_Cdr` does not read
        o = self.options
        t0 = self.meta.get("_start_ns", 0)
        kw = {}
        if o.start is not None:
            kw["starting_at"] = t0 + int(round(o.start * 1e9))
        if o.end is not None:
            kw["ending_at"] = t0 + int(round(o.end * 1e9))
        poses: dict[int, tuple] = {}
        clouds: dict[int, np.ndarray] = {}
        try:
            with open(self.path, "rb") as fh:
                for _s, ch, m in make_reader(fh).iter_messages(topics=[CLOUD_TOPIC, POSE_TOPIC], **kw):
                    t = int(m.log_time)
                    if ch.topic == POSE_TOPIC:
                        pose = _Cdr.pose(m.data)
                        if pose is None:
                            store = store or rt.ros2_typestore()
                            pose = rt.pose_of(store.deserialize_cdr(memoryview(m.data), rt.POSE_STAMPED).pose)
                        poses[t] = pose
                    else:
                        cloud = _Cdr.cloud(m.data)
                        if cloud is None:
                            store = store or rt.ros2_typestore()
                            cloud = store.deserialize_cdr(memoryview(m.data), rt.POINTCLOUD2)
                        clouds[t] = decode_xyz_fast(cloud, f"{self.path} {CLOUD_TOPIC} at {t}")[0]
                    if t in poses and t in clouds:
                        p, q = poses.pop(t)
                        yield t, p, q, clouds.pop(t)
        except (McapError, OSError, ValueError, EOFError, AssertionError) as err:
            raise FormatError(
                f"{self.path}: cannot read scan log messages ({err}; truncated or corrupt?)"
            ) from err
        if clouds:
            raise FormatError(
                f"{self.path}: {len(clouds)} clouds have no {POSE_TOPIC} message with the same stamp"
            )

    def __iter__(self) -> Iterator[Scan]:
        from mapqual.core.base.transforms import make_pose
        from mapqual.formats.sources.scan_filters import (
            DROP_EMPTY,
            NOTE_WINDOW,
            ScanPipeline,
            outside_window_note,
        )

        self.summary = IngestSummary()
        self.notes = {}
        rc = getattr(self, "recentring", None)  # --recentre (open_scan_source); decided on the first scan
        pipe = ScanPipeline(self.options, self.summary, fixed_frame=self.frame_id, recentring=rc)
        plain = pipe.align is None and pipe.sigma_pos == 0 and pipe.sigma_rot == 0
        needs_pose = self.options.motion_filter or self.options.max_yaw_rate is not None or not plain
        for t, p, q, pts in self._raw_scans():
            if rc is not None and rc.pending and plain:
                rc.decide_points(pts, None, p)
            if rc is not None and rc.shifting:
                plain, needs_pose = False, True
            n = int(pts.shape[0])
            pipe.read(n)
            if not pipe.take_every(n):
                continue
            if n == 0:
                pipe.drop(DROP_EMPTY, 0)
                continue
            T = make_pose(p, q) if needs_pose else None
            if T is not None and not pipe.accept_pose(t, T, n):  # T: needs_pose
                continue
            if plain:
                self.summary.scans_kept += 1
                self.summary.points_kept += n
                yield Scan(t, p, q, pts, self.frame_id)
            else:
                assert T is not None  # not plain: needs_pose
                yield pipe.finish(t, T, pts, points_in_fixed=True, inplace=True)
        note = outside_window_note(len(self), self.summary.scans_read, self.options)
        if note:
            self.notes[NOTE_WINDOW] = note


def open_scanlog(path: str | Path, options: IngestOptions | None = None) -> ScanLog:
    """The ``scanlog`` scan source (named in `mapqual.formats.kinds`)."""
    return ScanLog(path, options)


def describe_scanlog(path: str | Path) -> dict:
    """Frame, counts, time span, topics and ingest summary of a scan log (``mapqual info``)."""
    return ScanLog(path).describe()


def write_scanlog(path: str | Path, scans, fixed_frame: str = "map", summary=None, provenance=None) -> Path:
    """Write an iterable of `Scan` in one call."""
    with ScanLogWriter(path, fixed_frame, provenance) as w:
        for s in scans:
            w.write(s)
        return w.close(summary)
