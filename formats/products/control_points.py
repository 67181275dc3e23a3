"""Control-point files for ``mapqual align``: CSV with a header naming the columns.

Required columns (any order, case-insensitive, extra columns ignored)::

    name,x_src,y_src,z_src,x_dst,y_dst,z_dst
    P1,12.31,4.02,0.35,651203.118,5410022.870,201.442

``src`` is the frame the transform maps *from* (e.g. the robot's RTK-GPS frame), ``dst``
the frame it maps *to* (e.g. the total-station frame). Blank lines and lines starting
with ``#`` are skipped; the delimiter is a comma (a semicolon or tab is accepted when the
header uses it).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError

COLUMNS = ("name", "x_src", "y_src", "z_src", "x_dst", "y_dst", "z_dst")


def read_control_points(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``(names, src (N, 3), dst (N, 3))`` from a control-point CSV."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise FormatError(f"{path}: control-point file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"{path}: cannot read control-point file ({err})") from err
    lines = [
        (no, ln)
        for no, ln in enumerate(text.splitlines(), 1)
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise FormatError(f"{path}: control-point file is empty; expected a header {','.join(COLUMNS)}")
    header_no, header_line = lines[0]
    delimiter = next((d for d in (",", ";", "\t") if d in header_line), ",")
    header = [h.strip().lower() for h in next(csv.reader([header_line], delimiter=delimiter))]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise FormatError(
            f"{path}:{header_no}: header {header!r} lacks columns {missing}; expected a header line "
            f"with {','.join(COLUMNS)}"
        )
    col = {c: header.index(c) for c in COLUMNS}
    names, src, dst = [], [], []
    for no, line in lines[1:]:
        row = [v.strip() for v in next(csv.reader([line], delimiter=delimiter))]
        if len(row) < len(header):
            raise FormatError(f"{path}:{no}: {len(row)} values for {len(header)} columns")
        vals = []
        for c in COLUMNS[1:]:
            try:
                vals.append(float(row[col[c]]))
            except ValueError:
                raise FormatError(f"{path}:{no}: column {c} is not a number: {row[col[c]]!r}") from None
        name = row[col["name"]] or f"row{no}"
        if name in names:
            raise FormatError(f"{path}:{no}: duplicate control point name {name!r}")
        names.append(name)
        src.append(vals[:3])
        dst.append(vals[3:])
    return (
        names,
        np.asarray(src, dtype=np.float64).reshape(-1, 3),
        np.asarray(dst, dtype=np.float64).reshape(-1, 3),
    )


def write_control_points(path: str | Path, names, src, dst) -> Path:
    """Write a control-point CSV (atomic; for examples and tests)."""
    from mapqual.formats.files.atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for n, a, b in zip(names, np.asarray(src, float), np.asarray(dst, float)):
            w.writerow([n, *(f"{v:.17g}" for v in a), *(f"{v:.17g}" for v in b)])
    return path
