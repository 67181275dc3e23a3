"""Result tables of studies on disk: Parquet (pyarrow) and CSV, both self-describing.

A table is a dict of equal-length 1D columns. Parquet files carry the provenance as the
schema metadata key ``mapqual`` (JSON); CSV files start with one comment line
``# mapqual: {json}`` (read them with ``pandas.read_csv(path, comment="#")`` or
`read_table_csv`). Both are written atomically.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.formats.files.atomic import atomic_path
from mapqual.formats.files.text_file import parse_json_object, read_text_file


def parquet_available() -> bool:
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def _column(v):
    a = np.asarray(v)
    if a.dtype.kind == "O":
        a = a.astype(str)
    return a


def write_table_parquet(
    table: dict, path: str | Path, meta: dict | None = None, categorical: tuple[str, ...] = ()
) -> Path:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as err:
        raise FormatError(
            f"{path}: writing Parquet needs pyarrow (pip install 'mapqual[parquet]'); use CSV"
        ) from err
    arrays, names = [], []
    for k, v in table.items():
        a = _column(v)
        arr = pa.array(a.tolist() if a.dtype.kind == "U" else a)
        if k in categorical:
            arr = arr.dictionary_encode()
        arrays.append(arr)
        names.append(k)
    t = pa.Table.from_arrays(arrays, names=names)
    t = t.replace_schema_metadata({"mapqual": json.dumps(meta or {}, default=str)})
    with atomic_path(path) as tmp:
        pq.write_table(t, tmp, compression="zstd")
    return Path(path)


def read_table_parquet(path: str | Path) -> tuple[dict, dict]:
    try:
        import pyarrow.parquet as pq
    except ImportError as err:
        raise FormatError(f"{path}: reading Parquet needs pyarrow") from err
    try:
        t = pq.read_table(path)
    except (OSError, ValueError) as err:
        raise FormatError(f"{path}: unreadable Parquet table ({err})") from err
    meta = parse_json_object(
        path, (t.schema.metadata or {}).get(b"mapqual", b"{}"), "the 'mapqual' schema metadata"
    )
    out = {}
    for name in t.column_names:
        col = t.column(name)
        if str(col.type).startswith("dictionary") or str(col.type) in ("string", "large_string"):
            out[name] = np.asarray(col.to_pylist(), dtype=str)
        else:
            out[name] = col.to_numpy()
    return out, meta


def _fmt(x) -> str:
    if isinstance(x, (float, np.floating)):
        return "" if not np.isfinite(x) else repr(float(x))
    return str(x)


def write_table_csv(table: dict, path: str | Path, meta: dict | None = None) -> Path:
    """CSV with a ``# mapqual: {...}`` first line (``meta`` plus ``table_rows``, the row
    count, so that a file cut at a line end is still detected); NaN written as an empty field."""
    cols = {k: _column(v) for k, v in table.items()}
    lengths = {len(v) for v in cols.values()}
    if len(lengths) > 1:
        raise FormatError(f"{path}: columns of different lengths {sorted(lengths)}")
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            n_rows = next(iter(lengths)) if lengths else 0
            fh.write(
                "# mapqual: " + json.dumps({**(meta or {}), "table_rows": int(n_rows)}, default=str) + "\n"
            )
            w = csv.writer(fh)
            w.writerow(list(cols))
            for row in zip(*[c.tolist() for c in cols.values()]):
                w.writerow([_fmt(x) for x in row])
    return Path(path)


def read_table_csv(path: str | Path) -> tuple[dict[str, list[str]], dict]:
    """Columns as lists of strings (callers convert), and the provenance record.

    Every row must have as many fields as the header (blank lines are skipped); a table
    written by mapqual (``# mapqual:`` first line) must also end with a newline — both
    catch a file cut short mid-line.
    """
    path = Path(path)
    text = read_text_file(path, "CSV table")  # one read: missing, folder, binary and I/O errors name the file
    first = text.splitlines(keepends=True)[0] if text else ""
    tagged = first.startswith("# mapqual: ")
    meta = _csv_meta(path, first) if tagged else {}
    skipped = 1 if first.startswith("#") else 0
    try:
        reader = csv.reader(io.StringIO(text[len(first) :] if skipped else text, newline=""))
        rows: list[list[str]] = []
        line_of: list[int] = []
        start = 1 + skipped  # file line number where the next row begins
        for row in reader:
            if row or not rows:  # blank lines below the header are skipped
                rows.append(row)
                line_of.append(start)
            start = reader.line_num + 1 + skipped
    except csv.Error as err:
        raise FormatError(f"{path}: unreadable CSV table ({err})") from err
    last_char = text[-1:]
    if not rows:
        raise FormatError(f"{path}: empty CSV table")
    head = rows[0]
    for row, line in zip(rows[1:], line_of[1:]):
        if len(row) != len(head):
            raise FormatError(
                f"{path}: line {line} has {len(row)} fields, the header has {len(head)} (truncated file?)"
            )
    announced = meta.get("table_rows")
    if isinstance(announced, int) and not isinstance(announced, bool) and announced != len(rows) - 1:
        raise FormatError(f"{path}: {len(rows) - 1} rows, the header announces {announced} (truncated file?)")
    if tagged and last_char not in ("\n", "\r"):
        raise FormatError(
            f"{path}: line {line_of[-1]} does not end with a newline; mapqual tables always do "
            "(truncated file?)"
        )
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(head)}, meta


def _csv_meta(path: Path, first: str) -> dict:
    return parse_json_object(path, first[len("# mapqual: ") :], "the '# mapqual:' metadata on line 1")
