"""PCL's PCD files: ascii, binary and binary_compressed (LZF), read and write.

Header lines (``#`` comments allowed): VERSION, FIELDS, SIZE, TYPE, COUNT, WIDTH, HEIGHT,
VIEWPOINT ``tx ty tz qw qx qy qz`` (the station pose), POINTS, DATA. ``binary`` stores one
packed record per point; ``binary_compressed`` stores ``uint32 compressed size, uint32
raw size`` then LZF data whose raw form is field by field (all x, then all y, ...).
Padding fields named ``_`` are skipped. A packed ``rgb``/``rgba`` field becomes uint8
``red``, ``green``, ``blue``; writing turns those three back into a packed float ``rgb``
(what PCL and open3d read as colour).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.core.base.transforms import make_pose, matrix_to_quat
from mapqual.formats.clouds.lzf import lzf_compress, lzf_decompress
from mapqual.formats.clouds.station import (
    Station,
    lossless_float_dtype,
    make_station,
    merge_stations,
    provenance_line,
)
from mapqual.formats.files.atomic import atomic_path

_ENCODINGS = ("ascii", "binary", "binary_compressed")
_KNOWN_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _numpy_type(type_char: str, size: int, path: Path, name: str) -> np.dtype:
    kinds = {"F": "f", "I": "i", "U": "u"}
    if type_char not in kinds or size not in (1, 2, 4, 8) or (type_char == "F" and size not in (4, 8)):
        raise FormatError(f"{path}: field {name!r} has unsupported TYPE {type_char!r} with SIZE {size}")
    return np.dtype(f"<{kinds[type_char]}{size}")


def _parse_header(raw: bytes, path: Path) -> tuple[dict, int]:
    header: dict = {}
    pos = 0
    line_no = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise FormatError(f"{path}: PCD header has no DATA line (file truncated or not a PCD)")
        line_no += 1
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        key = key.upper()
        if key not in _KNOWN_KEYS:
            raise FormatError(f"{path}: line {line_no}: unknown PCD header entry {key!r}")
        header[key] = vals
        if key == "DATA":
            return header, pos


def _layout(header: dict, path: Path) -> tuple[list[str], list[np.dtype], list[int], int]:
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "DATA"):
        if key not in header:
            raise FormatError(f"{path}: PCD header lacks {key}")
    names = header["FIELDS"]
    try:
        sizes = [int(v) for v in header["SIZE"]]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(names))]
        width = int(header["WIDTH"][0])
        height = int(header.get("HEIGHT", ["1"])[0])
        points = int(header.get("POINTS", [width * height])[0])
    except (ValueError, IndexError) as err:
        raise FormatError(
            f"{path}: PCD header has a non-integer SIZE/COUNT/WIDTH/HEIGHT/POINTS: {err}"
        ) from err
    types = header["TYPE"]
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise FormatError(
            f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT disagree: {len(names)} fields, {len(sizes)} sizes, "
            f"{len(types)} types, {len(counts)} counts"
        )
    if points != width * height:
        raise FormatError(f"{path}: PCD POINTS {points} differs from WIDTH*HEIGHT = {width}*{height}")
    for axis in "xyz":
        if axis not in names:
            raise FormatError(f"{path}: PCD file has no {axis!r} field; FIELDS are {names!r}")
    for name, count in zip(names, counts):
        if count < 1 or (name in ("x", "y", "z") and count != 1):
            rule = "x, y and z hold one value each" if name in ("x", "y", "z") else "a field holds >= 1 value"
            raise FormatError(f"{path}: PCD field {name!r} has COUNT {count}; {rule}")
    dtypes = [_numpy_type(t.upper(), s, path, n) for n, t, s in zip(names, types, sizes)]
    return names, dtypes, counts, points


def _viewpoint(header: dict, path: Path) -> np.ndarray | None:
    """The VIEWPOINT as a 4x4 pose; None when the header has none (the station then has no pose)."""
    if "VIEWPOINT" not in header:
        return None
    try:
        tx, ty, tz, qw, qx, qy, qz = (float(v) for v in header["VIEWPOINT"])
    except ValueError as err:
        raise FormatError(
            f"{path}: PCD VIEWPOINT must be 7 numbers 'tx ty tz qw qx qy qz'; got {header['VIEWPOINT']!r}"
        ) from err
    return make_pose([tx, ty, tz], [qx, qy, qz, qw])


def _columns_to_station(columns: dict, viewpoint: np.ndarray | None, name: str) -> Station:
    xyz = np.stack([columns.pop(a).astype(np.float64) for a in "xyz"], axis=1)
    for packed in ("rgb", "rgba"):
        if packed in columns and columns[packed].ndim == 1 and columns[packed].dtype.itemsize == 4:
            bits = np.ascontiguousarray(columns.pop(packed)).view(np.uint32)
            columns["red"] = ((bits >> 16) & 0xFF).astype(np.uint8)
            columns["green"] = ((bits >> 8) & 0xFF).astype(np.uint8)
            columns["blue"] = (bits & 0xFF).astype(np.uint8)
    return make_station(xyz, columns, viewpoint, name)


def _ascii_column(values: np.ndarray, dt: np.dtype, path: Path, name: str) -> np.ndarray:
    """An ascii column (parsed as float64) in its field's type, without numpy's cast warnings:
    a float too large for a ``SIZE 4`` field (1e39) keeps its float64 value (the cloud's real
    extent, not inf), an integer field refuses values outside its type."""
    if not values.size:
        return values.astype(dt)
    if dt.kind == "f":
        finite = np.abs(values[np.isfinite(values)])
        return values if finite.size and finite.max() > np.finfo(dt).max else values.astype(dt)
    info = np.iinfo(dt)
    if not np.isfinite(values).all() or values.min() < info.min or values.max() > info.max:
        bad = values[~np.isfinite(values) | (values < info.min) | (values > info.max)]
        raise FormatError(
            f"{path}: PCD ascii field {name!r} is {dt.name} ({info.min}..{info.max}) but holds "
            f"{bad.flat[0]:g}"
        )
    return values.astype(dt)


def read_pcd(path: Path) -> list[Station]:
    raw = Path(path).read_bytes()
    header, start = _parse_header(raw, path)
    names, dtypes, counts, n = _layout(header, path)
    encoding = header["DATA"][0].lower() if header["DATA"] else ""
    body = raw[start:]
    columns: dict[str, np.ndarray] = {}
    if encoding == "ascii":
        width = sum(counts)
        text = body.decode("ascii", errors="replace")
        try:
            table = (
                np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2)
                if text.strip()
                else np.zeros((0, width))
            )
        except ValueError as err:
            raise FormatError(f"{path}: PCD ascii data is malformed: {err}") from err
        if table.shape[0] != n or (n and table.shape[1] != width):
            raise FormatError(
                f"{path}: PCD ascii data has {table.shape[0]} rows of {table.shape[1]} values; header "
                f"announces {n} points of {width}"
            )
        col = 0
        for name, dt, c in zip(names, dtypes, counts):
            block = table[:, col : col + c]
            col += c
            if name != "_":
                columns[name] = _ascii_column(block[:, 0] if c == 1 else block, dt, path, name)
    elif encoding == "binary":
        rec = np.dtype([(f"f{i}", dt, (c,)) for i, (dt, c) in enumerate(zip(dtypes, counts))])
        need = n * rec.itemsize
        if len(body) < need:
            raise FormatError(
                f"{path}: PCD binary data is truncated: {len(body)} bytes for {n} points of {rec.itemsize} "
                f"bytes ({need} expected)"
            )
        arr = np.frombuffer(body, dtype=rec, count=n)
        for i, (name, c) in enumerate(zip(names, counts)):
            if name != "_":
                columns[name] = arr[f"f{i}"][:, 0].copy() if c == 1 else arr[f"f{i}"].copy()
    elif encoding == "binary_compressed":
        if len(body) < 8:
            raise FormatError(
                f"{path}: PCD binary_compressed data is truncated: no size words after the header"
            )
        comp_size, raw_size = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
        point_size = sum(dt.itemsize * c for dt, c in zip(dtypes, counts))
        if raw_size != n * point_size:
            raise FormatError(
                f"{path}: PCD binary_compressed uncompressed size {raw_size} does not match {n} points of "
                f"{point_size} bytes ({n * point_size} expected)"
            )
        if len(body) - 8 < comp_size:
            raise FormatError(
                f"{path}: PCD binary_compressed data is truncated: {len(body) - 8} of {comp_size} compressed "
                "bytes present"
            )
        data = (
            lzf_decompress(body[8 : 8 + comp_size], raw_size, where=f"{path}: PCD binary_compressed")
            if raw_size
            else b""
        )
        offset = 0
        for name, dt, c in zip(names, dtypes, counts):
            nbytes = n * c * dt.itemsize
            block = np.frombuffer(data, dtype=dt, count=n * c, offset=offset)
            offset += nbytes
            if name != "_":
                columns[name] = block.copy() if c == 1 else block.reshape(n, c).copy()
    else:
        raise FormatError(f"{path}: unknown PCD DATA encoding {encoding!r}; expected one of {_ENCODINGS}")
    return [_columns_to_station(columns, _viewpoint(header, path), Path(path).stem)]


def read_pcd_viewpoint(path: Path) -> np.ndarray | None:
    """The VIEWPOINT of a PCD file as a 4x4 pose, reading only its header (None without one)."""
    with open(path, "rb") as fh:
        raw = fh.read(1 << 20)  # a header is a few hundred bytes; 1 MiB is far more than any
    header, _ = _parse_header(raw, Path(path))
    return _viewpoint(header, Path(path))


def _pcd_type(dt: np.dtype) -> tuple[str, int]:
    return {"f": "F", "i": "I", "u": "U", "b": "U"}[dt.kind], dt.itemsize


def write_pcd(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    encoding = (encoding or "binary").lower()
    if encoding not in _ENCODINGS:
        raise FormatError(f"{path}: unknown PCD encoding {encoding!r}; expected one of {_ENCODINGS}")
    st = merge_stations(stations)
    n = len(st)
    xyz_dt = lossless_float_dtype(st.points)
    columns: list[tuple[str, np.ndarray]] = [(a, st.points[:, i].astype(xyz_dt)) for i, a in enumerate("xyz")]
    fields = dict(st.fields)
    if all(c in fields for c in ("red", "green", "blue")):
        rgb = (np.asarray(fields.pop("red")).astype(np.uint32) & 0xFF) << 16
        rgb |= (np.asarray(fields.pop("green")).astype(np.uint32) & 0xFF) << 8
        rgb |= np.asarray(fields.pop("blue")).astype(np.uint32) & 0xFF
        columns.append(("rgb", rgb.view(np.float32)))
    for name, val in fields.items():
        val = np.asarray(val)
        if val.dtype == bool:
            val = val.astype(np.uint8)
        if val.dtype.kind not in "fiu":
            raise FormatError(f"{path}: field {name!r} of type {val.dtype} cannot be stored in a PCD file")
        columns.append((name, val.reshape(n, -1) if val.ndim > 1 else val))
    counts = [1 if v.ndim == 1 else v.shape[1] for _, v in columns]
    types = [_pcd_type(v.dtype) for _, v in columns]
    q = matrix_to_quat(st.transform[:3, :3])
    t = st.transform[:3, 3]
    head = [
        f"# .PCD v0.7 - written by mapqual; provenance: {provenance_line(prov)}",
        "VERSION 0.7",
        "FIELDS " + " ".join(name for name, _ in columns),
        "SIZE " + " ".join(str(s) for _, s in types),
        "TYPE " + " ".join(k for k, _ in types),
        "COUNT " + " ".join(str(c) for c in counts),
        f"WIDTH {n}",
        "HEIGHT 1",
        "VIEWPOINT " + " ".join(repr(float(v)) for v in (*t, q[3], q[0], q[1], q[2])),
        f"POINTS {n}",
        f"DATA {encoding}",
    ]
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(head) + "\n").encode("ascii"))
        if encoding == "ascii":
            flat = [v.reshape(n, -1) for _, v in columns]
            fmts = []
            for (_, v), c in zip(columns, counts):
                f = "%.9g" if v.dtype == np.float32 else "%.17g" if v.dtype.kind == "f" else "%d"
                fmts += [f] * c
            table = (
                np.concatenate([b.astype(np.float64) for b in flat], axis=1)
                if n
                else np.zeros((0, sum(counts)))
            )
            buf = io.StringIO()
            np.savetxt(buf, table, fmt=fmts, delimiter=" ")
            fh.write(buf.getvalue().encode("ascii"))
        elif encoding == "binary":
            rec = np.dtype(
                [
                    (f"f{i}", v.dtype.newbyteorder("<"), (c,))
                    for i, ((_, v), c) in enumerate(zip(columns, counts))
                ]
            )
            arr = np.empty(n, dtype=rec)
            for i, (_, v) in enumerate(columns):
                arr[f"f{i}"] = v.reshape(n, -1)
            fh.write(arr.tobytes())
        else:
            raw = b"".join(
                np.ascontiguousarray(v, dtype=v.dtype.newbyteorder("<")).tobytes() for _, v in columns
            )
            comp = lzf_compress(raw)
            fh.write(np.array([len(comp), len(raw)], dtype="<u4").tobytes())
            fh.write(comp)
