"""The LAS/LAZ public header checked against the file's size before laspy reads it.

laspy believes the header: a 2 KB file claiming 4,294,967,295 variable length records, or
``LASF`` followed by random bytes, makes it loop and allocate for minutes. `check_las_header`
parses the public header block itself (layout of the ASPRS LAS specification 1.0-1.4, and
laspy's 1.5 extension) and refuses, naming the file and the field, a header whose numbers
cannot describe the file:

* the version is 1.0-1.5 and the file is at least as long as that version's header
  (227 bytes for 1.0-1.2, 235 for 1.3, 375 for 1.4, 393 for 1.5); the header size field is
  at least that and at most the offset to point data, which is at most the file size;
* the VLRs fit between the header and the point data: their count × 54 bytes (the VLR
  header), then each VLR's header and record length, walked one by one;
* the point data format is 0-10 (bit 7 marks LAZ compression) and the point data record
  length at least that format's size;
* uncompressed points: number of point records × record length fits between the offset to
  point data and the first EVLR (or the end of the file); compressed (LAZ) points: at most
  1000 points per compressed byte (LAZ reaches about 150 on constant points), and a fixed
  LASzip chunk size (lazrs allocates a whole chunk at once) of at most the point count or
  2**20 points, and a chunk table inside the point data with no more chunks than its bytes
  can hold (lazrs allocates the table from that count; a crafted count aborted the process);
* LAS 1.4+: the EVLRs start at or after the point data, and their count × 60 bytes (the EVLR
  header) and each EVLR's record length fit in the file;
* the x, y, z scale factors are finite and non-zero, the offsets finite (a zero scale would
  put every point at the offset).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

from mapqual.core.base.errors import FormatError
from mapqual.formats.error_detail import error_detail

# header size by minor version (LAS 1.0-1.2: 227; 1.3 adds the waveform start; 1.4 the EVLRs
# and 64-bit counts; 1.5, laspy's, the GPS time range)
HEADER_SIZES = {0: 227, 1: 227, 2: 227, 3: 235, 4: 375, 5: 393}
# the size of each point data record format without extra bytes
POINT_SIZES = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}
VLR_HEADER = 54  # reserved u16, user id char[16], record id u16, record length u16, description char[32]
EVLR_HEADER = 60  # the same with a u64 record length
LAZ_POINTS_PER_BYTE = 1000  # a sanity bound on the compression of LAZ point data
LAZ_CHUNK = 1 << 20  # the largest LASzip chunk accepted beyond the point count (LASzip writes 50,000)


def check_las_header(path: str | Path) -> None:
    """Raise `FormatError` naming ``path`` and the field when the LAS header cannot describe the file."""
    path = Path(path)
    size = path.stat().st_size

    def bad(problem: str) -> FormatError:
        return FormatError(f"{path}: cannot read LAS/LAZ file: {problem}")

    with open(path, "rb") as fh:
        head = fh.read(max(HEADER_SIZES.values()))
        if head[:4] != b"LASF":
            raise bad(f"file signature {head[:4]!r} is not b'LASF' (not a LAS/LAZ file)")
        if len(head) < HEADER_SIZES[0]:
            raise bad(
                f"the file is {size} bytes, shorter than the smallest LAS public header "
                f"({HEADER_SIZES[0]} bytes; truncated?)"
            )
        major, minor = head[24], head[25]
        if major != 1 or minor not in HEADER_SIZES:
            raise bad(f"version {major}.{minor} (header byte 24) is not a LAS version (1.0-1.5)")
        need = HEADER_SIZES[minor]
        if len(head) < need:
            raise bad(
                f"the file is {size} bytes, shorter than the LAS 1.{minor} header ({need} bytes; truncated?)"
            )
        header_size, offset, n_vlrs = struct.unpack_from("<HII", head, 94)
        format_id, record_length, legacy_count = struct.unpack_from("<BHI", head, 104)
        scales = struct.unpack_from("<3d", head, 131)
        offsets = struct.unpack_from("<3d", head, 155)
        if header_size < need:
            raise bad(f"header size {header_size} is smaller than the LAS 1.{minor} header ({need} bytes)")
        if offset < header_size:
            raise bad(f"offset to point data {offset} lies inside the public header ({header_size} bytes)")
        if offset > size:
            raise bad(f"offset to point data {offset} is past the end of the file ({size} bytes; truncated?)")
        room = offset - header_size
        if n_vlrs * VLR_HEADER > room:
            raise bad(
                f"number of variable length records {n_vlrs} needs at least {n_vlrs * VLR_HEADER} bytes, "
                f"but only {room} lie between the header ({header_size} bytes) and the point data "
                f"(offset {offset})"
            )
        pos = header_size
        chunk_size = None  # the LASzip VLR's points per chunk (0xFFFFFFFF: variable chunks)
        laszip = b""  # that VLR's record
        for i in range(n_vlrs):
            if pos + VLR_HEADER > offset:
                raise bad(
                    f"variable length record {i + 1} of {n_vlrs} starts at byte {pos}; its header runs "
                    f"past the offset to point data ({offset})"
                )
            fh.seek(pos)
            vlr = fh.read(VLR_HEADER)
            user_id, record_id, length = vlr[2:18].rstrip(b"\0"), *struct.unpack_from("<HH", vlr, 18)
            if pos + VLR_HEADER + length > offset:
                raise bad(
                    f"variable length record {i + 1} of {n_vlrs} (at byte {pos}) has record length {length}, "
                    f"which runs past the offset to point data ({offset})"
                )
            if user_id == b"laszip encoded" and record_id == 22204 and length >= 16:
                fh.seek(pos + VLR_HEADER + 12)  # compressor, coder, version (4 bytes), options, chunk size
                (chunk_size,) = struct.unpack("<I", fh.read(4))
                fh.seek(pos + VLR_HEADER)
                laszip = fh.read(length)
            pos += VLR_HEADER + length
        compressed = bool(format_id & 0x80) and not format_id & 0x40  # laspy's (and LASzip's) convention
        point_format = format_id & 0x3F
        if point_format not in POINT_SIZES:
            raise bad(f"point data format {format_id} (header byte 104) is not a LAS point format (0-10)")
        if record_length < POINT_SIZES[point_format]:
            raise bad(
                f"point data record length {record_length} is shorter than point format {point_format} "
                f"({POINT_SIZES[point_format]} bytes)"
            )
        count, evlr_start, n_evlrs = legacy_count, 0, 0
        if minor >= 4:
            evlr_start, n_evlrs, count = struct.unpack_from("<QIQ", head, 235)
        end = size
        if n_evlrs:
            if not offset <= evlr_start <= size:
                raise bad(
                    f"start of the first extended VLR {evlr_start} lies outside the point data and EVLRs "
                    f"(bytes {offset}-{size})"
                )
            if n_evlrs * EVLR_HEADER > size - evlr_start:
                raise bad(
                    f"number of extended VLRs {n_evlrs} needs at least {n_evlrs * EVLR_HEADER} bytes, but "
                    f"only {size - evlr_start} follow their start (byte {evlr_start})"
                )
            pos = evlr_start
            for i in range(n_evlrs):
                if pos + EVLR_HEADER > size:
                    raise bad(
                        f"extended VLR {i + 1} of {n_evlrs} starts at byte {pos}; its header runs past the "
                        "end of the file"
                    )
                fh.seek(pos + 20)
                (length,) = struct.unpack("<Q", fh.read(8))
                if pos + EVLR_HEADER + length > size:
                    raise bad(
                        f"extended VLR {i + 1} of {n_evlrs} (at byte {pos}) has record length {length}, "
                        f"which runs past the end of the file ({size} bytes; truncated?)"
                    )
                pos += EVLR_HEADER + length
            end = evlr_start
        data = end - offset
        if compressed:
            if count > data * LAZ_POINTS_PER_BYTE:
                raise bad(
                    f"number of point records {count} cannot be compressed into the {data} bytes of point "
                    "data (LAZ holds at most about 150 points per byte)"
                )
            # lazrs allocates a whole chunk up front: 2**32 - 1 means variable-size chunks
            if chunk_size is not None and chunk_size != 0xFFFFFFFF and chunk_size > max(count, LAZ_CHUNK):
                raise bad(
                    f"LASzip chunk size {chunk_size} exceeds the {count} point records (and {LAZ_CHUNK}, "
                    "the most mapqual decompresses at once)"
                )
            if count:
                _check_chunk_table(fh, offset, end, count, record_length, laszip, bad)
        elif count * record_length > data:
            raise bad(
                f"number of point records {count} × point data record length {record_length} = "
                f"{count * record_length} bytes, but only {data} follow the offset to point data ({offset}; "
                "truncated?)"
            )
    for axis, scale, off in zip("xyz", scales, offsets):
        if not math.isfinite(scale) or scale == 0:
            raise bad(f"{axis} scale factor {scale} must be finite and non-zero")
        if not math.isfinite(off):
            raise bad(f"{axis} offset {off} must be finite")


def _check_chunk_table(fh, offset: int, end: int, count: int, record_length: int, laszip: bytes, bad) -> None:
    """The LAZ chunk table: its offset (the first 8 bytes of the point data; -1: the last 8 bytes
    of it) inside the point data, version 0, and no more chunks than the compressed bytes can
    hold (each chunk stores its first point raw, at least 20 bytes); lazrs allocates the table
    from its chunk count before reading it. Then the entries (read by lazrs): their compressed
    sizes fit before the table, their point counts (variable chunks) within the point count; in
    layered chunks (LAS 1.4 point formats 6-10) the layer sizes within the chunk (lazrs allocates
    each layer as one buffer)."""
    if offset + 8 > end:
        raise bad(f"the compressed point data ({end - offset} bytes) is too short for its chunk table offset")
    fh.seek(offset)
    (table,) = struct.unpack("<q", fh.read(8))
    if table == -1:  # written by a streaming writer: the offset follows the point data
        fh.seek(end - 8)
        (table,) = struct.unpack("<q", fh.read(8))
    if not offset + 8 <= table <= end - 8:
        raise bad(
            f"LAZ chunk table offset {table} lies outside the compressed point data "
            f"(bytes {offset + 8}-{end})"
        )
    fh.seek(table)
    version, n_chunks = struct.unpack("<II", fh.read(8))
    most = (table - offset - 8) // min(POINT_SIZES.values()) + 1
    if version != 0 or not 1 <= n_chunks <= most:  # called for a non-empty cloud: at least one chunk
        raise bad(
            f"LAZ chunk table at byte {table} (version {version}, {n_chunks} chunks) cannot describe "
            f"{table - offset - 8} bytes of compressed points (1 to {most} chunks)"
        )
    try:
        import lazrs
    except ImportError:  # pragma: no cover - laspy then cannot read LAZ either
        return
    if not laszip:
        return  # laspy names the missing LASzip VLR
    try:
        fh.seek(offset)
        chunks = lazrs.read_chunk_table(fh, lazrs.LazVlr(laszip))
    except BaseException as err:  # lazrs raises LazrsError, and PanicException (a BaseException)
        if not isinstance(err, Exception) and type(err).__name__ != "PanicException":
            raise
        raise bad(f"LAZ chunk table at byte {table} cannot be read ({error_detail(err)})") from err
    variable = lazrs.LazVlr(laszip).uses_variable_size_chunks()
    total = 0
    for i, (points, size) in enumerate(chunks):
        total += size
        if total > table - offset - 8 or (variable and points > count):
            raise bad(
                f"LAZ chunk {i + 1} of {len(chunks)} ({points} points, {size} bytes) does not fit the "
                f"{count} point records and {table - offset - 8} compressed bytes of the file"
            )
    layers = _layer_count(laszip)
    if not layers:
        return
    start = offset + 8
    head = record_length + 4 + 4 * layers  # the raw first point, the chunk's point count, the layer sizes
    for i, (_points, size) in enumerate(chunks):
        in_chunk, sizes = 0, [size]  # a chunk too short for its own header fails below
        if size >= head:
            fh.seek(start + record_length)
            in_chunk, *sizes = struct.unpack(f"<{layers + 1}I", fh.read(4 + 4 * layers))
        if size < head or in_chunk > count or sum(sizes) > size - head:
            raise bad(
                f"LAZ chunk {i + 1} of {len(chunks)} (byte {start}, {size} bytes) claims {in_chunk} points "
                f"and {sum(sizes)} bytes of layers; it holds at most {max(size - head, 0)}"
            )
        start += size


def _layer_count(laszip: bytes) -> int:
    """How many layer sizes open each chunk of a layered LAZ (0: not layered): per LASzip item,
    POINT14 9, RGB14 1, RGBNIR14 2, WAVEPACKET14 1, BYTE14 one per byte."""
    if len(laszip) < 34:
        return 0
    (n_items,) = struct.unpack_from("<H", laszip, 32)
    total = 0
    for k in range(min(n_items, (len(laszip) - 34) // 6)):
        kind, size, _version = struct.unpack_from("<HHH", laszip, 34 + 6 * k)
        total += {10: 9, 11: 1, 12: 2, 13: 1}.get(kind, size if kind == 14 else 0)
    return total


__all__ = ["check_las_header"]
