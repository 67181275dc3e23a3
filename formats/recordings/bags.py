"""Reading recordings without ROS: ROS 1 ``.bag``, ROS 2 bag folders (sqlite3, mcap), ``.db3``
and bare ``.mcap`` files in ros2 (CDR) or ros1 encoding.

`open_bag(path)` returns a `Bag`: topics with types and counts, time range, a streaming
``messages(topics)`` iterator of raw payloads and ``deserialize``. rosbags reads everything
it can (its MCAP reader wants the ``ros2`` profile); bare MCAP files with another profile or
ros1-encoded channels are read with the ``mcap`` package, their types built from the
schemas they embed. Bags without embedded definitions (old ROS 2 sqlite3 bags) fall back to
the built-in typestores. Every failure becomes a `BagError` naming the file.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from mapqual.core.base.errors import BagError
from mapqual.formats.error_detail import error_detail
from mapqual.formats.recordings import ros_types as rt

if TYPE_CHECKING:
    from mcap.reader import McapReader
    from rosbags.highlevel import AnyReader

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
TF_TOPICS = ("/tf", "/tf_static")
# the types whose fields mapqual reads: their embedded definitions are checked (`Bag.deserialize`)
_CHECKED_TYPES = (rt.POINTCLOUD2, rt.POSE_STAMPED, rt.POSE_COV_STAMPED, rt.ODOMETRY, *TF_TYPES)


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int


def _read_errors():
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as R1
    from rosbags.rosbag2 import ReaderError as R2
    from rosbags.serde import SerdeError

    mcap_error: type[Exception]
    try:
        from mcap.exceptions import McapError as mcap_error
    except ImportError:  # pragma: no cover
        mcap_error = ValueError
    sqlite_error: type[Exception]
    try:  # rosbags reads sqlite3 storage through apsw when it is installed
        from apsw import Error as sqlite_error
    except ImportError:  # pragma: no cover
        sqlite_error = sqlite3.DatabaseError
    return (
        sqlite_error,
        TypeError,  # rosbags' MCAP reader on a file cut inside its magic (ord() of b"")
        OverflowError,  # and on a record length beyond any index
        MemoryError,  # a crafted record length read as one allocation
        AnyReaderError,
        R1,
        R2,
        SerdeError,
        mcap_error,
        struct.error,
        EOFError,
        sqlite3.DatabaseError,
        OSError,
        ValueError,
        KeyError,
        IndexError,
        AssertionError,
        UnicodeDecodeError,
    )


def _mcap_profile(path: Path) -> str | None:
    """The MCAP header profile, or None if the file does not start like an MCAP file."""
    with open(path, "rb") as fh:
        head = fh.read(8 + 1 + 8 + 4 + 64)
    if len(head) < 21 or head[:8] != b"\x89MCAP0\r\n" or head[8] != 0x01:
        return None
    (n,) = struct.unpack_from("<I", head, 17)
    return head[21 : 21 + n].decode("utf-8", "replace")


def _read_metadata_yaml(path: Path) -> dict:
    """A ROS 2 bag folder's metadata.yaml as a mapping; BagError naming it if it does not parse."""
    from mapqual.formats.files.text_file import read_yaml_file

    meta = read_yaml_file(path, "ROS 2 bag metadata file", BagError, "; the bag's metadata is damaged")
    if meta is None:
        raise BagError(
            f"{path}: empty file; expected the ROS 2 bag's description (rosbag2_bagfile_information)"
        )
    if not isinstance(meta, dict):
        raise BagError(
            f"{path}: not ROS 2 bag metadata (expected a YAML mapping; got a {type(meta).__name__})"
        )
    return meta


class Bag:
    """An open recording. Use as a context manager or call `close()`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such file or folder")
        self._errors = _read_errors()
        self._mcap: McapReader | None = None
        self._reader: AnyReader | None = None
        self._defs_checked: set[tuple[str, str]] = set()  # (topic, type) whose definition is checked
        try:
            self._open()
        except BagError:
            raise
        except self._errors as err:
            self.close()
            raise BagError(
                f"{self.path}: cannot read bag: {error_detail(err)} (reading its header and index; truncated "
                "or corrupt?)"
            ) from err

    # opening ---------------------------------------------------------------------------
    def _open(self) -> None:
        p = self.path
        if p.is_dir():
            if not (p / "metadata.yaml").exists():
                raise BagError(f"{p}: a folder but not a ROS 2 bag (no metadata.yaml)")
            meta = _read_metadata_yaml(p / "metadata.yaml")
            info = meta.get("rosbag2_bagfile_information")
            if not isinstance(info, dict):
                raise BagError(
                    f"{p / 'metadata.yaml'}: not ROS 2 bag metadata (no 'rosbag2_bagfile_information' "
                    "mapping)"
                )
            self.storage = f"rosbag2 ({info.get('storage_identifier', '?')})"
            self.ros_version = 2
            self._open_rosbags()
        elif p.suffix == ".bag":
            self.storage, self.ros_version = "rosbag1", 1
            self._open_rosbags()
        elif p.suffix == ".db3":
            self.storage, self.ros_version = "rosbag2 (sqlite3)", 2
            self._open_rosbags()
        elif p.suffix == ".mcap":
            profile = _mcap_profile(p)
            if profile is None:
                raise BagError(f"{p}: not an MCAP file (bad magic or header)")
            if profile == "ros2":
                self.storage, self.ros_version = "mcap (ros2)", 2
                self._open_rosbags()
            else:
                self._open_mcap(profile)
        else:
            raise BagError(
                f"{p}: unknown recording type {p.suffix!r}; expected .bag, .mcap, .db3 or a ROS 2 bag folder"
            )

    def _open_rosbags(self) -> None:
        from rosbags.highlevel import AnyReader

        default = rt.ros1_typestore() if self.ros_version == 1 else rt.ros2_typestore()
        self._reader = AnyReader([self.path], default_typestore=default)
        self._reader.open()
        self._conns: dict[str, list] = {}
        topics: dict[str, TopicInfo] = {}
        for c in self._reader.connections:
            self._conns.setdefault(c.topic, []).append(c)
            ti = topics.get(c.topic)
            topics[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount + (ti.count if ti else 0))
        self.topics = dict(sorted(topics.items()))
        n = self._reader.message_count
        self.message_count = int(n)
        self.start_ns = int(self._reader.start_time) if n else 0
        self.end_ns = int(self._reader.end_time) - 1 if n else 0
        self._store = self._reader.typestore
        if self.ros_version == 1:
            self._deser = self._reader.typestore.deserialize_ros1
        else:
            self._deser = self._reader.typestore.deserialize_cdr

    def _open_mcap(self, profile: str) -> None:
        from mcap.reader import make_reader
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self._fh = open(self.path, "rb")
        self._mcap = make_reader(self._fh)
        summary = self._mcap.get_summary()
        if summary is None:
            raise BagError(f"{self.path}: MCAP file has no summary section (unfinished recording?)")
        encodings = {ch.message_encoding for ch in summary.channels.values()}
        unsupported = encodings - {"ros1", "cdr"}
        if unsupported:
            raise BagError(
                f"{self.path}: MCAP message encoding(s) {sorted(unsupported)} are not ROS (expected ros1 or "
                "cdr)"
            )
        self.ros_version = 1 if encodings == {"ros1"} else 2
        self.storage = f"mcap ({profile or 'no profile'}, {'/'.join(sorted(encodings))})"
        store = get_typestore(Stores.EMPTY)
        typs = {}
        self._chan_type: dict[int, tuple[str, str]] = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            if schema is None:
                raise BagError(f"{self.path}: channel {ch.topic!r} has no schema")
            if schema.encoding not in ("ros1msg", "ros2msg"):
                raise BagError(
                    f"{self.path}: schema encoding {schema.encoding!r} of {ch.topic!r} is not supported"
                )
            found = get_types_from_msg(schema.data.decode(), schema.name)
            typs.update(found)
            msgtype = next(iter(found))  # the first type is the schema's own
            self._chan_type[cid] = (msgtype, ch.message_encoding)
        store.register(typs)
        self._store = store
        stats = summary.statistics
        counts = dict(stats.channel_message_counts) if stats else {}
        topics: dict[str, TopicInfo] = {}
        for cid, ch in summary.channels.items():
            ti = topics.get(ch.topic)
            topics[ch.topic] = TopicInfo(
                ch.topic, self._chan_type[cid][0], counts.get(cid, 0) + (ti.count if ti else 0)
            )
        self.topics = dict(sorted(topics.items()))
        self.message_count = int(stats.message_count) if stats else sum(t.count for t in topics.values())
        self.start_ns = int(stats.message_start_time) if stats else 0
        self.end_ns = int(stats.message_end_time) if stats else 0
        enc = {self._chan_type[c][1] for c in self._chan_type}
        self._deser = store.deserialize_ros1 if enc == {"ros1"} else store.deserialize_cdr

    # access ----------------------------------------------------------------------------
    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9 if self.message_count else 0.0

    def topic_names(self) -> list[str]:
        return list(self.topics)

    def topics_of_type(self, *msgtypes: str) -> list[str]:
        return [t.name for t in self.topics.values() if t.msgtype in msgtypes]

    def require_topic(self, topic: str, msgtypes: Iterable[str], role: str = "topic") -> str:
        """The type of ``topic``; BagError if absent (listing the topics) or of another type."""
        msgtypes = tuple(msgtypes)
        info = self.topics.get(topic)
        if info is None:
            listing = ", ".join(f"{t.name} ({t.msgtype})" for t in self.topics.values()) or "none"
            raise BagError(f"{self.path}: no topic {topic!r} for the {role}; available topics: {listing}")
        if msgtypes and info.msgtype not in msgtypes:
            raise BagError(
                f"{self.path}: {role} topic {topic!r} has type {info.msgtype}; expected "
                f"{' or '.join(msgtypes)}"
            )
        return info.msgtype

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Generator[tuple[str, int, str, bytes], None, None]:
        """Stream ``(topic, log_time_ns, msgtype, raw)`` in log-time order, ``start <= t <= end``."""
        topics = list(self.topics) if topics is None else list(topics)
        try:
            if self._mcap is not None:
                yield from self._mcap_messages(topics, start_ns, end_ns)
                return
            conns = [c for t in topics for c in self._conns.get(t, [])]
            if not conns:
                return
            stop = None if end_ns is None else int(end_ns) + 1
            assert self._reader is not None  # a rosbags bag
            for conn, t, raw in self._reader.messages(connections=conns, start=start_ns, stop=stop):
                yield conn.topic, t, conn.msgtype, raw
        except BagError:
            raise
        except self._errors as err:
            raise BagError(
                f"{self.path}: cannot read messages: {error_detail(err)} (truncated or corrupt bag?)"
            ) from err

    def _mcap_messages(self, topics, start_ns, end_ns):
        assert self._mcap is not None  # an MCAP file
        kw: dict = {}  # starting_at / ending_at
        if start_ns is not None:
            kw["starting_at"] = int(start_ns)
        if end_ns is not None:
            kw["ending_at"] = int(end_ns)
        for _schema, ch, m in self._mcap.iter_messages(topics=topics, **kw):
            yield ch.topic, m.log_time, self._chan_type[ch.id][0], m.data

    def _check_definition(self, msgtype: str, topic: str) -> None:
        """A `BagError` naming the file, the topic and the field if the definition of ``msgtype``
        (one mapqual reads, `_CHECKED_TYPES`) the bag embeds, or one it uses, lacks a field of
        the standard definition of that name (a damaged or hand-edited schema), instead of an
        AttributeError where the field is read. Checked once per topic and type."""
        checked = self._defs_checked
        if (topic, msgtype) in checked or msgtype not in _CHECKED_TYPES:
            return
        ours = getattr(self, "_store", None)
        ref = rt.ros1_typestore() if self.ros_version == 1 else rt.ros2_typestore()
        todo, seen = [msgtype], set()
        while ours is not None and todo:
            name = todo.pop()
            if name in seen or name not in ref.fielddefs or name not in ours.fielddefs:
                continue
            seen.add(name)
            have = {f[0] for f in ours.fielddefs[name][1]}
            for field, desc in ref.fielddefs[name][1]:
                if field not in have:
                    part = "" if name == msgtype else f" (in its {name})"
                    raise BagError(
                        f"{self.path}: topic {topic or '?'}: the {msgtype} definition stored in the bag has "
                        f"no field {field!r}{part}; the recording's message definition is damaged or not the "
                        "standard one: rewrite the bag with the standard definition"
                    )
                kind, sub = desc
                while getattr(kind, "name", "") in ("SEQUENCE", "ARRAY"):  # element type of a list
                    kind, sub = sub[0]
                if getattr(kind, "name", "") == "NAME":
                    todo.append(sub)
        checked.add((topic, msgtype))

    def deserialize(self, raw: bytes, msgtype: str, topic: str = ""):
        """A message object; arrays (e.g. PointCloud2 ``data``) are read-only views into ``raw``."""
        self._check_definition(msgtype, topic)
        try:
            return self._deser(memoryview(raw), msgtype)
        except self._errors as err:
            raise BagError(
                f"{self.path}: cannot decode a {msgtype} message on {topic or '?'}: {err}"
            ) from err

    def read(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ):
        """Stream ``(topic, log_time_ns, message)``, deserialised."""
        for topic, t, msgtype, raw in self.messages(topics, start_ns, end_ns):
            yield topic, t, self.deserialize(raw, msgtype, topic)

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:
                pass
            self._reader = None
        if self._mcap is not None:
            self._fh.close()
            self._mcap = None

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, *exc) -> Literal[False]:
        self.close()
        return False


def open_bag(path: str | Path) -> Bag:
    return Bag(path)


def load_tf(bag: Bag, max_pose_gap: float = 0.1):
    """A `TfBuffer` filled from the bag's ``/tf`` and ``/tf_static`` (one pass over those topics)."""
    from mapqual.formats.recordings.tf_buffer import TfBuffer

    buf = TfBuffer(max_pose_gap=max_pose_gap, source=str(bag.path))
    topics = [t for t in TF_TOPICS if t in bag.topics and bag.topics[t].msgtype in TF_TYPES]
    for topic, _t, msg in bag.read(topics):
        buf.add_tf_message(msg, static=topic == "/tf_static")
    return buf


CLOCK_MISMATCH_RUNS = 10  # two time ranges further apart than this many of their lengths: two clocks


def _header_parser(ros1: bool, with_child: bool):
    """``parse(raw) -> (stamp_ns, frame_id, child_frame_id | None)`` of a message whose first
    field is a std_msgs/Header (and, with ``with_child``, whose second is a string, as
    nav_msgs/Odometry's ``child_frame_id``), read from the serialised bytes without
    deserialising the rest (a PointCloud2's data). ROS 1: seq, secs, nsecs, frame_id;
    CDR: 4-byte encapsulation, sec, nanosec, frame_id with its NUL, 4-byte alignment."""

    def text(raw, at: int, n: int) -> str:
        return bytes(raw[at : at + n]).decode("utf-8", "replace")

    def parse(raw):
        if ros1:
            _seq, sec, nsec, n = struct.unpack_from("<IIII", raw, 0)
            frame, pos = text(raw, 16, n), 16 + n
            child = None
            if with_child:
                (m,) = struct.unpack_from("<I", raw, pos)
                child = text(raw, pos + 4, m)
            return sec * 1_000_000_000 + nsec, frame, child
        e = "<" if raw[1] & 1 else ">"
        sec, nsec, n = struct.unpack_from(e + "iII", raw, 4)
        frame, pos = text(raw, 16, max(n - 1, 0)), 16 + n
        child = None
        if with_child:
            pos = 4 + ((pos - 4 + 3) & ~3)
            (m,) = struct.unpack_from(e + "I", raw, pos)
            child = text(raw, pos + 4, max(m - 1, 0))
        return sec * 1_000_000_000 + nsec, frame, child

    return parse


class _TopicTimes:
    """Frame ids and time ranges of one topic's messages (`describe_bag`)."""

    def __init__(self) -> None:
        self.log: list[int] = []  # [first, last]
        self.header: list[int] = []  # [first, last] of the non-zero header stamps
        self.zero_stamps = 0
        self.frames: set[str] = set()
        self.children: set[str] | None = None
        # raw -> (stamp, frame, child); "full": deserialise; "tf": a TF message; None: no header
        self.parse: Callable | str | None = None

    @staticmethod
    def _widen(lo_hi: list[int], t: int) -> None:
        if not lo_hi:
            lo_hi.extend((t, t))
        elif t < lo_hi[0]:
            lo_hi[0] = t
        elif t > lo_hi[1]:
            lo_hi[1] = t

    def add_log(self, t: int) -> None:
        self._widen(self.log, int(t))

    def add_header(self, stamp: int, frame: str, child: str | None = None) -> None:
        if stamp:
            self._widen(self.header, int(stamp))
        else:
            self.zero_stamps += 1
        self.frames.add(frame)
        if child is not None:
            if self.children is None:
                self.children = set()
            self.children.add(child)

    def as_dict(self) -> dict:
        out: dict = {}
        if self.parse is not None or self.frames:
            out["frame_ids"] = sorted(self.frames)
            if self.children is not None:
                out["child_frame_ids"] = sorted(self.children)
            out["header_stamps_s"] = [t * 1e-9 for t in self.header] or None
            if self.zero_stamps:
                out["zero_stamps"] = self.zero_stamps
        out["log_times_s"] = [t * 1e-9 for t in self.log] or None
        return out


def _first_header_kind(msg, raw, ros1: bool):
    """The raw header parser for a topic whose first message is ``msg`` (checked against the
    deserialised header), "full" when the bytes do not read back the same, None without a header."""
    import dataclasses

    fields = dataclasses.fields(msg) if dataclasses.is_dataclass(msg) else ()
    if not fields or fields[0].name != "header" or not hasattr(msg.header, "frame_id"):
        return None
    with_child = len(fields) > 1 and fields[1].name == "child_frame_id"
    parse = _header_parser(ros1, with_child)
    want: tuple = (rt.stamp_to_ns(msg.header.stamp), str(msg.header.frame_id))
    want += (str(msg.child_frame_id) if with_child else None,)
    try:
        return parse if parse(raw) == want else "full"
    except (struct.error, IndexError):
        return "full"


def _far_apart(a: list[int], b: list[int]) -> float | None:
    """Seconds between two [first, last] ranges when more than `CLOCK_MISMATCH_RUNS` times
    their longest span (at least 1 s) apart, else None."""
    if not a or not b:
        return None
    gap = max(a[0] - b[1], b[0] - a[1], 0)
    run = max(a[1] - a[0], b[1] - b[0], 1_000_000_000)
    return gap * 1e-9 if gap > CLOCK_MISMATCH_RUNS * run else None


def _span(lo_hi: list[int]) -> str:
    return f"{lo_hi[0] * 1e-9:.3f} .. {lo_hi[1] * 1e-9:.3f} s"


def _apart(seconds: float) -> str:
    return f"{seconds:.4g} s" if seconds < 86400 else f"{seconds / 86400:.4g} days"


def _clock_notes(times: dict[str, _TopicTimes], clouds: list[str]) -> list[str]:
    """Sentences for the clock mismatches a mapping run would stumble on: a cloud topic whose
    header stamps are far from its log times, or from the stamps of a pose topic (/tf, odometry)."""
    notes = []
    for c in clouds:
        tc = times[c]
        gap = _far_apart(tc.header, tc.log)
        if gap is not None:
            notes.append(
                f"{c}: header stamps {_span(tc.header)} are {_apart(gap)} from its log times "
                f"{_span(tc.log)}: two clocks; scans take the header stamp unless --stamp log"
            )
        for name, tp in times.items():
            if name == c or name == "/tf_static" or name in clouds:
                continue
            for mode, rng in (("header", tc.header), ("log", tc.log)):
                gap = _far_apart(rng, tp.header)
                if gap is None:
                    continue
                fix = _far_apart(tc.log if mode == "header" else tc.header, tp.header)
                hint = f"; its {'log times' if mode == 'header' else 'header stamps'} match (--stamp "
                hint = (hint + ("log)" if mode == "header" else "header)")) if fix is None else ""
                notes.append(
                    f"{c}: {'header stamps' if mode == 'header' else 'log times'} {_span(rng)} are "
                    f"{_apart(gap)} from the stamps on {name} ({_span(tp.header)}){hint}"
                )
                break
    return notes


def describe_bag(path: str | Path) -> dict:
    """What `mapqual info` prints for a recording: storage, times, topics (with their frame ids,
    header-stamp and log-time ranges), clouds, TF tree, and the clock mismatches it shows.

    One pass over the bag: headers are read from the serialised bytes (a cloud's points are
    not decoded), TF messages are deserialised into a `TfBuffer`."""
    from mapqual.core.base.errors import TransformError
    from mapqual.formats.recordings.point_time import time_fields
    from mapqual.formats.recordings.pointcloud2 import cloud_fields
    from mapqual.formats.recordings.tf_buffer import TfBuffer

    with open_bag(path) as bag:
        ros1 = bag.ros_version == 1
        clouds = {}
        tf_topics = {t for t in TF_TOPICS if t in bag.topics and bag.topics[t].msgtype in TF_TYPES}
        buf: TfBuffer | None = TfBuffer(source=str(bag.path))
        tf_problem = None
        times = {name: _TopicTimes() for name in bag.topics}
        seen: set[str] = set()
        for topic, log_t, msgtype, raw in bag.messages():
            tt = times[topic]
            tt.add_log(log_t)
            if topic in tf_topics:
                msg = bag.deserialize(raw, msgtype, topic)
                tt.parse = "tf"
                for ts in msg.transforms:
                    tt.add_header(
                        rt.stamp_to_ns(ts.header.stamp), str(ts.header.frame_id), str(ts.child_frame_id)
                    )
                if buf is not None:
                    try:
                        buf.add_tf_message(msg, static=topic == "/tf_static")
                    except TransformError as err:  # described, not fatal: info says what ingest would refuse
                        buf, tf_problem = None, str(err)
                continue
            if topic not in seen:
                seen.add(topic)
                msg = bag.deserialize(raw, msgtype, topic)
                tt.parse = _first_header_kind(msg, raw, ros1)
                if msgtype == rt.POINTCLOUD2:
                    clouds[topic] = {
                        "frame_id": str(msg.header.frame_id),
                        "height": int(msg.height),
                        "width": int(msg.width),
                        "point_step": int(msg.point_step),
                        "is_bigendian": bool(msg.is_bigendian),
                        "fields": cloud_fields(msg),
                        # the per-point time deskewing would use (--point-time names another)
                        "point_time": time_fields(msg, None, topic)[2] or None,
                    }
            if tt.parse is None:
                continue
            if tt.parse == "full":
                msg = bag.deserialize(raw, msgtype, topic)
                child = getattr(msg, "child_frame_id", None)
                tt.add_header(rt.stamp_to_ns(msg.header.stamp), str(msg.header.frame_id), child)
                continue
            assert callable(tt.parse)  # a raw header parser
            try:
                tt.add_header(*tt.parse(raw))
            except (struct.error, IndexError) as err:
                raise BagError(f"{bag.path}: a message on {topic} has a damaged header ({err})") from err
        dur = bag.duration_s
        return {
            "path": str(bag.path),
            "kind": "bag",
            "storage": bag.storage,
            "ros_version": bag.ros_version,
            "message_count": bag.message_count,
            "start_s": bag.start_ns * 1e-9,
            "end_s": bag.end_ns * 1e-9,
            "duration_s": dur,
            "topics": [
                {
                    "name": t.name,
                    "type": t.msgtype,
                    "count": t.count,
                    "rate_hz": round((t.count - 1) / dur, 3) if dur > 0 and t.count > 1 else None,
                    **times[t.name].as_dict(),
                }
                for t in bag.topics.values()
            ],
            "clouds": clouds,
            "tf_tree": buf.frames() if buf is not None else None,
            **({"tf_problem": tf_problem} if tf_problem else {}),
            **({"clock_notes": notes} if (notes := _clock_notes(times, list(clouds))) else {}),
        }
