"""A small streaming MCAP writer with scatter-gather payloads (no copies of message data).

Why not the ``mcap`` package's writer: it copies every payload several times (record
builder, chunk buffer, chunk flush) and CRCs it; for point clouds that is most of the cost
of writing a scan log. Here a message is a list of byte pieces (small CDR header bytes plus
a memoryview of the points), kept by reference until its chunk is written with one
``write`` per piece.

The output is a standard indexed MCAP file (format version 0): header, schemas and channels,
uncompressed chunks each followed by its message indexes, metadata records, data end, and a
summary section (schemas, channels, statistics, chunk and metadata indexes, summary offsets).
CRCs are written as 0 ("not computed"), which the specification allows. Read it with the
``mcap`` package, rosbags, Foxglove or the ``mcap`` CLI.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import BinaryIO

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX = 0x07, 0x08, 0x0B, 0x0C, 0x0D
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F

_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time


def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return struct.pack("<I", len(b)) + b


def _map_ss(d: dict) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


class McapStreamWriter:
    """``start``, ``add_schema``/``add_channel``, ``add_message(parts)``, ``add_metadata``, ``finish``."""

    def __init__(self, stream: BinaryIO, chunk_size: int = 4 * 1024 * 1024) -> None:
        self.f = stream
        self.chunk_size = int(chunk_size)
        self.schemas: list[bytes] = []  # serialized records, repeated in the summary
        self.channels: list[bytes] = []
        self.metadata_index: list[bytes] = []
        self.chunk_indexes: list[bytes] = []
        self.counts: dict[int, int] = {}
        self.n_messages = 0
        self.t_min: int | None = None
        self.t_max: int | None = None
        self._reset_chunk()

    def _tell(self) -> int:
        return self.f.tell()

    def _reset_chunk(self) -> None:
        self._parts: list = []
        self._size = 0
        self._index: dict[int, list[tuple[int, int]]] = {}
        self._c_min: int | None = None
        self._c_max: int | None = None

    def start(self, profile: str, library: str) -> None:
        self.f.write(MAGIC)
        self.f.write(_record(OP_HEADER, _string(profile) + _string(library)))

    def add_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        rec = _record(
            OP_SCHEMA,
            struct.pack("<H", schema_id)
            + _string(name)
            + _string(encoding)
            + struct.pack("<I", len(data))
            + data,
        )
        self.schemas.append(rec)
        self.f.write(rec)

    def add_channel(
        self, channel_id: int, schema_id: int, topic: str, message_encoding: str, metadata: dict | None = None
    ) -> None:
        rec = _record(
            OP_CHANNEL,
            struct.pack("<HH", channel_id, schema_id)
            + _string(topic)
            + _string(message_encoding)
            + _map_ss(metadata or {}),
        )
        self.channels.append(rec)
        self.counts[channel_id] = 0
        self.f.write(rec)

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        parts: Sequence,
        sequence: int = 0,
        publish_time: int | None = None,
    ) -> None:
        """One message whose data is the concatenation of ``parts`` (bytes / memoryviews, kept by
        reference)."""
        size = sum(len(p) if not isinstance(p, memoryview) else p.nbytes for p in parts)
        t = int(log_time)
        head = _MSG.pack(
            OP_MESSAGE,
            2 + 4 + 8 + 8 + size,
            channel_id,
            sequence,
            t,
            t if publish_time is None else int(publish_time),
        )
        self._index.setdefault(channel_id, []).append((t, self._size))
        self._parts.append(head)
        self._parts.extend(parts)
        self._size += len(head) + size
        self._c_min = t if self._c_min is None else min(self._c_min, t)
        self._c_max = t if self._c_max is None else max(self._c_max, t)
        self.t_min = t if self.t_min is None else min(self.t_min, t)
        self.t_max = t if self.t_max is None else max(self.t_max, t)
        self.counts[channel_id] += 1
        self.n_messages += 1
        if self._size >= self.chunk_size:
            self._flush_chunk()

    def _flush_chunk(self) -> None:
        if not self._parts:
            return
        f = self.f
        start = self._tell()
        body_head = (
            struct.pack("<QQQI", self._c_min, self._c_max, self._size, 0)
            + _string("")
            + struct.pack("<Q", self._size)
        )
        f.write(_REC.pack(OP_CHUNK, len(body_head) + self._size))
        f.write(body_head)
        for p in self._parts:
            f.write(p)
        end = self._tell()
        offsets = {}
        for cid, entries in self._index.items():
            offsets[cid] = self._tell()
            arr = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            f.write(_record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(arr)) + arr))
        idx_len = self._tell() - end
        offs = b"".join(struct.pack("<HQ", c, o) for c, o in offsets.items())
        self.chunk_indexes.append(
            _record(
                OP_CHUNK_INDEX,
                struct.pack("<QQQQ", self._c_min, self._c_max, start, end - start)
                + struct.pack("<I", len(offs))
                + offs
                + struct.pack("<Q", idx_len)
                + _string("")
                + struct.pack("<QQ", self._size, self._size),
            )
        )
        self._reset_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._flush_chunk()  # metadata records live outside chunks
        off = self._tell()
        rec = _record(OP_METADATA, _string(name) + _map_ss(data))
        self.f.write(rec)
        self.metadata_index.append(
            _record(OP_METADATA_INDEX, struct.pack("<QQ", off, len(rec)) + _string(name))
        )

    def finish(self) -> None:
        f = self.f
        self._flush_chunk()
        f.write(_record(OP_DATA_END, struct.pack("<I", 0)))
        summary_start = self._tell()
        groups = []

        def group(op: int, records: list[bytes]) -> None:
            if records:
                s = self._tell()
                for r in records:
                    f.write(r)
                groups.append((op, s, self._tell() - s))

        group(OP_SCHEMA, self.schemas)
        group(OP_CHANNEL, self.channels)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self.counts.items()))
        stats = _record(
            OP_STATISTICS,
            struct.pack(
                "<QHIIII",
                self.n_messages,
                len(self.schemas),
                len(self.channels),
                0,
                len(self.metadata_index),
                len(self.chunk_indexes),
            )
            + struct.pack("<QQ", self.t_min or 0, self.t_max or 0)
            + struct.pack("<I", len(counts))
            + counts,
        )
        group(OP_STATISTICS, [stats])
        group(OP_CHUNK_INDEX, self.chunk_indexes)
        group(OP_METADATA_INDEX, self.metadata_index)
        offset_start = self._tell()
        for op, s, n in groups:
            f.write(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, s, n)))
        f.write(_record(OP_FOOTER, struct.pack("<QQI", summary_start, offset_start, 0)))
        f.write(MAGIC)
