"""PLY files (ascii, binary little / big endian), every element and property, read and write.

Our own parser, because open3d drops properties it does not know. ``read_ply`` returns
``{element: {property: array}}``: scalar properties as (count,) arrays, list properties
(faces) as a (count, k) array when every list has k items, else a list of arrays.
Clouds use the ``vertex`` element (x, y, z + every other property as a field); meshes use
``vertex`` and ``face`` (``vertex_indices`` or ``vertex_index``).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.formats.clouds.station import (
    Station,
    lossless_float_dtype,
    make_station,
    merge_stations,
    provenance_line,
)
from mapqual.formats.files.atomic import atomic_path

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
_NAMES = {
    "i1": "char",
    "u1": "uchar",
    "i2": "short",
    "u2": "ushort",
    "i4": "int",
    "u4": "uint",
    "f4": "float",
    "f8": "double",
}
_ENCODINGS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def _parse_header(raw: bytes, path: Path):
    if not raw.startswith(b"ply"):
        raise FormatError(f"{path}: not a PLY file (does not start with 'ply')")
    end = raw.find(b"end_header")
    if end < 0:
        raise FormatError(f"{path}: PLY header has no end_header line (file truncated?)")
    nl = raw.find(b"\n", end)
    start = len(raw) if nl < 0 else nl + 1
    encoding: str | None = None
    elements: list[tuple[str, int, list]] = []
    comments: list[str] = []
    for line_no, line in enumerate(raw[:end].decode("ascii", errors="replace").splitlines()[1:], start=2):
        words = line.split()
        if not words:
            continue
        key = words[0]
        if key == "format":
            if len(words) < 2 or words[1] not in _ENCODINGS:
                raise FormatError(f"{path}: line {line_no}: unknown PLY format {line.strip()!r}")
            encoding = words[1]
        elif key in ("comment", "obj_info"):
            comments.append(line.split(None, 1)[1] if len(words) > 1 else "")
        elif key == "element":
            try:
                elements.append((words[1], int(words[2]), []))
            except (IndexError, ValueError) as err:
                raise FormatError(f"{path}: line {line_no}: bad PLY element line {line.strip()!r}") from err
        elif key == "property":
            if not elements:
                raise FormatError(f"{path}: line {line_no}: PLY property before any element")
            try:
                prop: tuple[str, str, str | None]
                if words[1] == "list":
                    prop = (words[4], _TYPES[words[2]], _TYPES[words[3]])
                else:
                    prop = (words[2], _TYPES[words[1]], None)
            except (IndexError, KeyError) as err:
                raise FormatError(f"{path}: line {line_no}: bad PLY property line {line.strip()!r}") from err
            elements[-1][2].append(prop)
        else:
            raise FormatError(f"{path}: line {line_no}: unknown PLY header keyword {key!r}")
    if encoding is None:
        raise FormatError(f"{path}: PLY header has no format line")
    return encoding, elements, comments, start


def _read_ascii(body: bytes, elements, path: Path) -> dict:
    lines = body.decode("ascii", errors="replace").splitlines()
    out, row = {}, 0
    for name, count, props in elements:
        chunk = lines[row : row + count]
        if len(chunk) < count:
            raise FormatError(
                f"{path}: PLY element {name!r} announces {count} rows but the file ends after {len(chunk)}"
            )
        row += count
        if all(p[2] is None for p in props):
            try:
                table = np.array(" ".join(chunk).split(), dtype=np.float64)
            except ValueError as err:
                raise FormatError(f"{path}: PLY element {name!r} has a non-numeric value: {err}") from err
            if table.size != count * len(props):
                raise FormatError(
                    f"{path}: PLY element {name!r} has {table.size} values; expected {count} rows of "
                    f"{len(props)}"
                )
            table = table.reshape(count, len(props))
            out[name] = {p[0]: table[:, i].astype(p[1]) for i, p in enumerate(props)}
            continue
        cols: dict = {p[0]: [] for p in props}
        for i, text in enumerate(chunk):
            vals = text.split()
            k = 0
            try:
                for pname, _ptype, itype in props:
                    if itype is None:
                        cols[pname].append(float(vals[k]))
                        k += 1
                    else:
                        m = int(vals[k])
                        cols[pname].append(np.array(vals[k + 1 : k + 1 + m], dtype=np.float64).astype(itype))
                        if len(cols[pname][-1]) != m:
                            raise IndexError
                        k += 1 + m
            except (IndexError, ValueError) as err:
                raise FormatError(
                    f"{path}: PLY element {name!r} row {i} is malformed: {text.strip()!r}"
                ) from err
        out[name] = {p[0]: _pack(cols[p[0]], p) for p in props}
    return out


def _pack(values, prop):
    if prop[2] is None:
        return np.asarray(values, dtype=prop[1])
    lengths = {len(v) for v in values}
    if len(lengths) == 1:
        return np.stack(values) if values else np.zeros((0, 0), dtype=prop[2])
    return values


def _read_binary(body: bytes, elements, order: str, path: Path) -> dict:
    out, pos = {}, 0
    arr: np.ndarray | None
    for name, count, props in elements:
        if all(p[2] is None for p in props):
            dt = np.dtype([(p[0], order + p[1]) for p in props])
            need = count * dt.itemsize
            if len(body) - pos < need:
                raise FormatError(
                    f"{path}: PLY element {name!r} is truncated: {len(body) - pos} of {need} bytes present"
                )
            arr = np.frombuffer(body, dtype=dt, count=count, offset=pos)
            pos += need
            out[name] = {p[0]: arr[p[0]].astype(p[1]) for p in props}
            continue
        arr = _fixed_list_rows(body, pos, count, props, order) if count else None
        if arr is not None:
            pos += arr.nbytes
            out[name] = {
                p[0]: (arr[p[0]].astype(p[1]) if p[2] is None else arr[p[0]].astype(p[2])) for p in props
            }
            continue
        cols: dict = {p[0]: [] for p in props}
        for _ in range(count):  # lists of varying length: row by row
            for pname, ptype, itype in props:
                size = np.dtype(ptype).itemsize
                if pos + size > len(body):
                    raise FormatError(f"{path}: PLY element {name!r} is truncated")
                val = np.frombuffer(body, dtype=order + ptype, count=1, offset=pos)[0]
                pos += size
                if itype is None:
                    cols[pname].append(val)
                else:
                    isz = np.dtype(itype).itemsize * int(val)
                    if pos + isz > len(body):
                        raise FormatError(f"{path}: PLY element {name!r} is truncated")
                    cols[pname].append(
                        np.frombuffer(body, dtype=order + itype, count=int(val), offset=pos).astype(itype)
                    )
                    pos += isz
        out[name] = {p[0]: _pack(cols[p[0]], p) for p in props}
    return out


def _fixed_list_rows(body: bytes, pos: int, count: int, props, order: str):
    """Read a list element in one go when every list has the length of the first row's."""
    fields: list[tuple] = []
    off = pos
    for pname, ptype, itype in props:
        if itype is None:
            fields.append((pname, order + ptype))
            off += np.dtype(ptype).itemsize
        else:
            if off + np.dtype(ptype).itemsize > len(body):
                return None
            m = int(np.frombuffer(body, dtype=order + ptype, count=1, offset=off)[0])
            fields.append((f"__n_{pname}", order + ptype))
            fields.append((pname, order + itype, (m,)))
            off += np.dtype(ptype).itemsize + m * np.dtype(itype).itemsize
    dt = np.dtype(fields)
    if len(body) - pos < count * dt.itemsize:
        return None
    arr = np.frombuffer(body, dtype=dt, count=count, offset=pos)
    for pname, _ptype, itype in props:
        if itype is not None and not np.all(arr[f"__n_{pname}"] == dt[pname].shape[0]):
            return None
    return arr


def read_ply(path: str | Path) -> tuple[dict, list[str]]:
    """Every element of a PLY file, and its comments."""
    path = Path(path)
    raw = path.read_bytes()
    encoding, elements, comments, start = _parse_header(raw, path)
    body = raw[start:]
    if encoding == "ascii":
        return _read_ascii(body, elements, path), comments
    order = _ENCODINGS[encoding]
    assert order is not None  # a binary encoding
    return _read_binary(body, elements, order, path), comments


def read_ply_cloud(path: Path) -> list[Station]:
    elements, _ = read_ply(path)
    vertex = elements.get("vertex")
    if vertex is None or not all(a in vertex for a in "xyz"):
        raise FormatError(f"{path}: PLY file has no vertex element with x, y, z properties")
    xyz = np.stack([vertex[a].astype(np.float64) for a in "xyz"], axis=1)
    fields = {k: v for k, v in vertex.items() if k not in ("x", "y", "z")}
    return [make_station(xyz, fields, None, Path(path).stem)]


def write_ply(path: str | Path, elements: dict, encoding: str | None = None, comments=()) -> None:
    """Write ``{element: {property: array}}`` (list properties as (count, k) int arrays)."""
    encoding = encoding or "binary_little_endian"
    if encoding not in _ENCODINGS:
        raise FormatError(f"{path}: unknown PLY encoding {encoding!r}; expected one of {list(_ENCODINGS)}")
    order = _ENCODINGS[encoding] or "<"
    head = ["ply", f"format {encoding} 1.0", *(f"comment {c}" for c in comments)]
    blocks = []
    for name, props in elements.items():
        count = len(next(iter(props.values()))) if props else 0
        head.append(f"element {name} {count}")
        fields = []
        for pname, val in props.items():
            val = np.asarray(val)
            key = val.dtype.str[1:] if val.dtype != bool else "u1"
            if key not in _NAMES:
                raise FormatError(
                    f"{path}: property {pname!r} of type {val.dtype} cannot be stored in a PLY file"
                )
            if val.ndim == 2:
                head.append(f"property list uchar {_NAMES[key]} {pname}")
                fields += [(f"__n_{pname}", "u1"), (pname, order + key, (val.shape[1],))]
            else:
                head.append(f"property {_NAMES[key]} {pname}")
                fields.append((pname, order + key))
        arr = np.empty(count, dtype=np.dtype(fields))
        for pname, val in props.items():
            arr[pname] = val
            if np.ndim(val) == 2:
                arr[f"__n_{pname}"] = np.shape(val)[1]
        blocks.append(arr)
    head.append("end_header")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(head) + "\n").encode("ascii"))
        for arr in blocks:
            if encoding != "ascii":
                fh.write(arr.tobytes())
                continue
            names = arr.dtype.names
            assert names is not None  # a structured array, made above
            if all(arr.dtype[n].shape == () for n in names):
                fmts = [
                    "%.9g" if arr.dtype[n] == np.float32 else "%.17g" if arr.dtype[n].kind == "f" else "%d"
                    for n in names
                ]
                table = np.stack([arr[n].astype(np.float64) for n in names], axis=1)
                buf = io.StringIO()
                np.savetxt(buf, table.reshape(len(arr), -1), fmt=fmts, delimiter=" ")
                fh.write(buf.getvalue().encode("ascii"))
                continue
            lines = []
            cols = []
            for name in names:
                col = arr[name]
                fmt = (
                    "%.9g"
                    if col.dtype.kind == "f" and col.dtype.itemsize == 4
                    else "%.17g"
                    if col.dtype.kind == "f"
                    else "%d"
                )
                cols.append((col.reshape(len(arr), -1), fmt))
            for i in range(len(arr)):
                lines.append(" ".join(fmt % v for col, fmt in cols for v in col[i]))
            fh.write(("\n".join(lines) + ("\n" if lines else "")).encode("ascii"))


def write_ply_cloud(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    st = merge_stations(stations)
    dt = lossless_float_dtype(st.points)
    vertex = {a: st.points[:, i].astype(dt) for i, a in enumerate("xyz")}
    for name, val in st.fields.items():
        if np.ndim(val) != 1:
            raise FormatError(
                f"{path}: field {name!r} has several values per point; PLY vertex properties are scalar"
            )
        vertex[name] = np.asarray(val)
    write_ply(path, {"vertex": vertex}, encoding, [f"mapqual provenance {provenance_line(prov)}"])
