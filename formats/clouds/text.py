"""Text exports of total stations and TLS scanners: PTS, PTX and XYZ/TXT/CSV columns.

* PTS (Leica): blocks of ``count`` line + ``count`` lines ``x y z [intensity] [r g b]``;
  each block is one station (identity pose), points already in the common frame.
* PTX (Leica): per scan a 10-line header — columns, rows, scanner position (3), scanner
  axes X, Y, Z (3 lines of 3), a 4x4 transform written row by row with the translation in
  the 4th row — then ``columns*rows`` lines ``x y z intensity [r g b]`` in the scanner
  frame. Points are transformed into the common frame with ``p' = R p + t`` (``R`` the
  transposed upper 3x3, ``t`` the 4th row); ``0 0 0`` lines are no-returns, dropped and
  counted. A wrong header raises `FormatError` naming the line.
* XYZ/TXT/CSV: one point per line, whitespace, comma or semicolon separated; ``#`` and
  ``//`` lines are comments. Column names come from a ``# columns: x y z ...`` comment,
  a CloudCompare ``//X,Y,Z,...`` line or a non-numeric first line; without names the
  extra columns are read like PTS (4: intensity; 6: r g b; 7: intensity r g b; else
  ``col3``, ``col4``, ...).
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError, TransformError
from mapqual.core.base.transforms import check_transform, invert_pose, transform_points
from mapqual.formats.clouds.station import (
    Station,
    make_station,
    merge_stations,
    provenance_line,
    write_sidecar,
)
from mapqual.formats.files.atomic import atomic_path, atomic_set

_ALIASES = {
    "r": "red",
    "g": "green",
    "b": "blue",
    "i": "intensity",
    "red": "red",
    "green": "green",
    "blue": "blue",
    "intensity": "intensity",
}


def _default_names(k: int) -> list[str]:
    base = {3: [], 4: ["intensity"], 6: ["red", "green", "blue"], 7: ["intensity", "red", "green", "blue"]}
    return ["x", "y", "z", *base.get(k, [f"col{i}" for i in range(3, k)])]


def _colour(values: np.ndarray) -> np.ndarray:
    if np.all(values == np.round(values)) and values.size and values.min() >= 0:
        if values.max() <= 255:
            return values.astype(np.uint8)
        if values.max() <= 65535:
            return values.astype(np.uint16)
    return values


def _table(lines: list[str], path: Path, first_line: int, delimiter=None, line_numbers=None) -> np.ndarray:
    """Parse point lines; ``line_numbers`` maps each line to its file line (default consecutive)."""
    try:
        return np.loadtxt(lines, dtype=np.float64, ndmin=2, delimiter=delimiter, comments=None)
    except ValueError as err:
        msg = str(err)
        m = re.search(r"row (\d+)", msg)
        # numpy counts rows from 0 in conversion errors but from 1 in column-count errors
        row = int(m.group(1)) + (0 if "could not convert" in msg else -1) if m else None
        if row is not None and line_numbers is not None and 0 <= row < len(line_numbers):
            where = f"line {line_numbers[row]}"
        elif row is not None:
            where = f"line {first_line + row}"
        else:
            where = f"lines {first_line}-{first_line + len(lines) - 1}"
        text = msg.splitlines()[0].split("; use `usecols`")[0]  # numpy's advice names its own API, not ours
        raise FormatError(f"{path}: {where}: malformed point line: {text}") from err


def _station(table: np.ndarray, names: list[str], transform, name: str, dropped=None) -> Station:
    names = [_ALIASES.get(n.lower(), n) for n in names]
    lower = [n.lower() for n in names]
    idx = [lower.index(a) for a in "xyz"] if all(a in lower for a in "xyz") else [0, 1, 2]
    fields = {}
    for j, n in enumerate(names):
        if j in idx:
            continue
        col = table[:, j]
        fields[n] = _colour(col) if n in ("red", "green", "blue") else col.copy()
    return make_station(table[:, idx], fields, transform, name, dropped)


def read_pts(path: Path) -> list[Station]:
    lines = Path(path).read_text(errors="replace").splitlines()
    stations: list[Station] = []
    i = 0
    while i < len(lines):
        words = lines[i].split()
        if not words:
            i += 1
            continue
        if len(words) == 1:
            try:
                count = int(words[0])
            except ValueError as err:
                raise FormatError(
                    f"{path}: line {i + 1}: expected a point count, got {lines[i].strip()!r}"
                ) from err
            start = i + 1
        else:  # no count line: the rest of the file is one block
            count, start = None, i
        chunk = lines[start:] if count is None else lines[start : start + count]
        if count is not None and len(chunk) < count:
            raise FormatError(
                f"{path}: line {i + 1}: block announces {count} points but the file ends after {len(chunk)}"
            )
        table = _table(chunk, path, start + 1) if chunk else np.zeros((0, 3))
        if table.shape[1] < 3:
            raise FormatError(
                f"{path}: line {start + 1}: PTS point lines need at least x y z; got {table.shape[1]} values"
            )
        stations.append(
            _station(table, _default_names(table.shape[1]), None, f"{Path(path).stem}_{len(stations)}")
        )
        i = start + len(chunk)
    return stations


def _ptx_numbers(line: str, n: int, what: str, path: Path, line_no: int, integer: bool = False) -> np.ndarray:
    words = line.split()
    try:
        vals = np.array([int(w) for w in words] if integer else [float(w) for w in words])
    except ValueError:
        vals = None
    if vals is None or len(words) != n or not np.all(np.isfinite(vals)):
        raise FormatError(
            f"{path}: line {line_no}: PTX header expects {what} ({n} "
            f"{'integer' if integer else 'number'}{'s' if n > 1 else ''}); got {line.strip()!r}"
        )
    return vals


def read_ptx(path: Path) -> list[Station]:
    lines = Path(path).read_text(errors="replace").splitlines()
    stations: list[Station] = []
    i = 0
    while i < len(lines):
        if not lines[i].strip():
            i += 1
            continue
        if len(lines) - i < 10:
            raise FormatError(
                f"{path}: line {i + 1}: PTX scan header needs 10 lines; only {len(lines) - i} left"
            )
        cols = int(_ptx_numbers(lines[i], 1, "the number of columns", path, i + 1, integer=True)[0])
        rows = int(_ptx_numbers(lines[i + 1], 1, "the number of rows", path, i + 2, integer=True)[0])
        if cols <= 0 or rows <= 0:
            raise FormatError(
                f"{path}: line {i + 1}: PTX columns and rows must be positive; got {cols} x {rows}"
            )
        _ptx_numbers(lines[i + 2], 3, "the scanner position x y z", path, i + 3)
        for k, axis in enumerate("XYZ"):
            _ptx_numbers(lines[i + 3 + k], 3, f"the scanner {axis} axis", path, i + 4 + k)
        matrix = np.stack(
            [
                _ptx_numbers(lines[i + 6 + k], 4, f"row {k + 1} of the 4x4 transform", path, i + 7 + k)
                for k in range(4)
            ]
        )
        T = matrix.T
        try:
            check_transform(T, where="PTX transform")
        except TransformError as err:
            raise FormatError(f"{path}: lines {i + 7}-{i + 10}: {err}") from err
        n = cols * rows
        start = i + 10
        chunk = lines[start : start + n]
        if len(chunk) < n:
            raise FormatError(
                f"{path}: line {start + 1}: PTX scan announces {cols} x {rows} = {n} points but the file "
                f"ends after {len(chunk)}"
            )
        table = _table(chunk, path, start + 1)
        if table.shape[1] not in (4, 7):
            raise FormatError(
                f"{path}: line {start + 1}: PTX point lines are 'x y z intensity [r g b]'; got "
                f"{table.shape[1]} values"
            )
        missing = np.all(table[:, :3] == 0.0, axis=1)
        dropped = {}
        if missing.any():
            dropped["no_return"] = int(np.count_nonzero(missing))
            table = table[~missing]
        table[:, :3] = transform_points(T, table[:, :3])
        stations.append(
            _station(table, _default_names(table.shape[1]), T, f"{Path(path).stem}_{len(stations)}", dropped)
        )
        i = start + n
    return stations


def _is_number(word: str) -> bool:
    try:
        float(word)
        return True
    except ValueError:
        return False


def read_xyz(path: Path) -> list[Station]:
    lines = Path(path).read_text(errors="replace").splitlines()
    names = None
    data_start = None
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        low = s.lower()
        if low.startswith("# columns:"):
            names = s.split(":", 1)[1].replace(",", " ").split()
            continue
        if s.startswith("//"):
            words = re.split(r"[,;\s]+", s[2:].strip())
            if words and not any(_is_number(w) for w in words):
                names = words
            continue
        if s.startswith("#"):
            continue
        words = re.split(r"[,;\s]+", s)
        if names is None and not all(_is_number(w) for w in words):
            names = words
            continue
        data_start = i
        break
    if data_start is None:
        raise FormatError(f"{path}: no point lines (only comments or a header)")
    kept = [
        (no, ln)
        for no, ln in enumerate(lines[data_start:], start=data_start + 1)
        if ln.strip() and not ln.lstrip().startswith(("#", "//"))
    ]
    body = [ln for _, ln in kept]
    sep = "," if "," in lines[data_start] else ";" if ";" in lines[data_start] else None
    table = _table(body, path, data_start + 1, delimiter=sep, line_numbers=[no for no, _ in kept])
    if table.shape[1] < 3:
        raise FormatError(
            f"{path}: line {data_start + 1}: point lines need at least x y z; got {table.shape[1]} values"
        )
    if names is not None and len(names) != table.shape[1]:
        raise FormatError(
            f"{path}: the header names {len(names)} columns ({' '.join(names)}) but the point lines have "
            f"{table.shape[1]}"
        )
    return [_station(table, names or _default_names(table.shape[1]), None, Path(path).stem)]


def _columns(st: Station, order: list[str]) -> tuple[np.ndarray, list[str], list[str]]:
    cols, names, fmts = [st.points], ["x", "y", "z"], ["%.17g"] * 3
    for name in order:
        val = np.asarray(st.fields[name])
        if val.ndim != 1:
            raise FormatError(f"field {name!r} has several values per point; text columns are scalar")
        cols.append(val.astype(np.float64)[:, None])
        names.append(name)
        fmts.append("%d" if val.dtype.kind in "iub" else "%.9g" if val.dtype == np.float32 else "%.17g")
    return np.concatenate(cols, axis=1), names, fmts


def _savetxt(table: np.ndarray, fmts: list[str], delimiter: str = " ") -> str:
    buf = io.StringIO()
    np.savetxt(buf, table, fmt=fmts, delimiter=delimiter)
    return buf.getvalue()


def _pts_order(st: Station) -> list[str]:
    order = ["intensity"] if "intensity" in st.fields else []
    if all(c in st.fields for c in ("red", "green", "blue")):
        order += ["red", "green", "blue"]
    return order


def write_pts(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        for st in stations:
            table, _, fmts = _columns(st, _pts_order(st))
            fh.write(f"{len(st)}\n")
            fh.write(_savetxt(table, fmts))
    write_sidecar(path, prov)


def write_ptx(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    """One PTX scan per station: local coordinates, ``columns = N``, ``rows = 1``."""
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        for st in stations:
            T = st.transform
            local = Station(transform_points(invert_pose(T), st.points), dict(st.fields), T, st.name)
            if "intensity" not in local.fields:
                local.fields["intensity"] = np.full(len(st), 0.5)
            table, _, fmts = _columns(local, _pts_order(local))
            head = [f"{len(st)}", "1", " ".join(repr(float(v)) for v in T[:3, 3])]
            head += [" ".join(repr(float(v)) for v in T[:3, k]) for k in range(3)]
            head += [" ".join(repr(float(v)) for v in row) for row in T.T]
            fh.write("\n".join(head) + "\n")
            fh.write(_savetxt(table, fmts))
    write_sidecar(path, prov)


def write_xyz(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    """Columns ``x y z`` + every scalar field; ``encoding='csv'`` separates with commas. A CSV
    starts with its header row (spreadsheets and pandas read it as it is) and keeps the
    provenance in ``NAME.csv.json``, published with it; other text files carry it and the
    column names in ``#`` comment lines."""
    st = merge_stations(stations)
    delimiter = (
        "," if (encoding == "csv" or (encoding is None and Path(path).suffix.lower() == ".csv")) else " "
    )
    table, names, fmts = _columns(st, list(st.fields))
    if delimiter == ",":
        with atomic_set() as stage:
            staged = stage(path)
            with open(staged, "w") as fh:
                fh.write(",".join(names) + "\n")
                fh.write(_savetxt(table, fmts, delimiter))
            write_sidecar(staged, prov)
        return
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(f"# mapqual provenance {provenance_line(prov)}\n")
        fh.write(f"# columns: {' '.join(names)}\n")
        fh.write(_savetxt(table, fmts, delimiter))
