"""Result tables of studies on disk: Parquet (pyarrow) and CSV, both self-describing.

A table is a dict of equal-length 1D columns. Parquet files carry the provenance as the
schema metadata key ``mapqual`` (JSON). CSV files start with the header row, so pandas, R,
DuckDB and spreadsheets read them with their defaults; the provenance is in the sidecar
``NAME.csv.json`` (`table_sidecar`): ``{"format": "mapqual-table", "version", "table",
"columns", "table_rows", "meta"}``. The CSV and its sidecar are published together
(`mapqual.formats.files.atomic.atomic_set`). `read_table_csv` still reads mapqual's older
CSVs, whose first line was the comment ``# mapqual: {json}`` (meta plus ``table_rows``).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.formats.files.atomic import atomic_path, atomic_set
from mapqual.formats.files.text_file import parse_json_object, read_text_file

TABLE_FORMAT = "mapqual-table"  # a table sidecar's ``format``, and the ownership kind of a table
TABLE_SIDECAR_VERSION = 1
OLD_CSV_TAG = "# mapqual: "  # the first line of the CSVs mapqual wrote before the sidecar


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


def table_sidecar(path: str | Path) -> Path:
    """The provenance sidecar of a CSV table: ``NAME.csv.json`` beside ``NAME.csv``."""
    return Path(str(path) + ".json")


def write_table_csv(table: dict, path: str | Path, meta: dict | None = None) -> Path:
    """CSV starting with its header row, NaN written as an empty field, and its sidecar
    ``NAME.csv.json`` holding ``meta`` with the column names and ``table_rows`` (the row
    count, so that a file cut at a line end is still detected). Both files are written to a
    staging folder and published together: neither is replaced unless both were written."""
    cols = {k: _column(v) for k, v in table.items()}
    lengths = {len(v) for v in cols.values()}
    if len(lengths) > 1:
        raise FormatError(f"{path}: columns of different lengths {sorted(lengths)}")
    n_rows = next(iter(lengths)) if lengths else 0
    side = table_sidecar(path)
    for p in (Path(path), side):
        if p.is_dir():  # publishing would swap the folder out
            raise FormatError(f"{p}: is a folder where the table {Path(path).name} is written; move it")
    record = {
        "format": TABLE_FORMAT,
        "version": TABLE_SIDECAR_VERSION,
        "table": Path(path).name,
        "columns": [str(k) for k in cols],
        "table_rows": int(n_rows),
        "meta": meta or {},
    }
    with atomic_set() as stage:
        with open(stage(path), "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(cols))
            for row in zip(*[c.tolist() for c in cols.values()]):
                w.writerow([_fmt(x) for x in row])
        stage(side).write_text(json.dumps(record, indent=1, default=str) + "\n")
    return Path(path)


def read_table_sidecar(path: str | Path) -> dict | None:
    """The sidecar record of the CSV table at ``path`` (None when it has none); FormatError
    naming the sidecar when it is not valid JSON or not a mapqual table's sidecar."""
    side = table_sidecar(path)
    if not side.is_file():
        return None
    record = parse_json_object(side, read_text_file(side, "table sidecar"), "the table sidecar")
    if record.get("format") != TABLE_FORMAT or not isinstance(record.get("meta", {}), dict):
        raise FormatError(
            f"{side}: not the sidecar of a mapqual table (format {record.get('format')!r}, expected "
            f"{TABLE_FORMAT!r}); move it away to read {Path(path).name} as a plain CSV"
        )
    return record


def read_table_csv(path: str | Path) -> tuple[dict[str, list[str]], dict]:
    """Columns as lists of strings (callers convert), and the provenance record: the
    sidecar's ``meta`` plus ``table_rows`` (or an older file's ``# mapqual:`` first line).

    Every row must have as many fields as the header (blank lines are skipped); a table
    written by mapqual (with a sidecar or the old first line) must also end with a newline,
    have the rows it announces and, with a sidecar, the header it records — all catch a file
    cut short, or a table and a sidecar that do not belong together.
    """
    path = Path(path)
    text = read_text_file(path, "CSV table")  # one read: missing, folder, binary and I/O errors name the file
    first = text.splitlines(keepends=True)[0] if text else ""
    record = None if first.startswith(OLD_CSV_TAG) else read_table_sidecar(path)
    if first.startswith(OLD_CSV_TAG):
        meta = _csv_meta(path, first)
    elif record is not None:
        meta = {**record.get("meta", {}), "table_rows": record.get("table_rows")}
    else:
        meta = {}
    tagged = first.startswith(OLD_CSV_TAG) or record is not None
    where = f"its sidecar {table_sidecar(path).name}" if record is not None else "the header"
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
    fix = f" (delete {table_sidecar(path).name} to read the table as it is)" if record is not None else ""
    if record is not None and isinstance(record.get("columns"), list) and record["columns"] != head:
        raise FormatError(
            f"{path}: header {head} differs from the columns {record['columns']} its sidecar "
            f"{table_sidecar(path).name} records (an edited table, or a sidecar of another one){fix}"
        )
    for row, line in zip(rows[1:], line_of[1:]):
        if len(row) != len(head):
            raise FormatError(
                f"{path}: line {line} has {len(row)} fields, the header has {len(head)} (truncated file?)"
            )
    announced = meta.get("table_rows")
    if isinstance(announced, int) and not isinstance(announced, bool) and announced != len(rows) - 1:
        raise FormatError(
            f"{path}: {len(rows) - 1} rows, {where} announces {announced} (truncated file?){fix}"
        )
    if tagged and last_char not in ("\n", "\r"):
        raise FormatError(
            f"{path}: line {line_of[-1]} does not end with a newline; mapqual tables always do "
            "(truncated file?)"
        )
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(head)}, meta


def is_table_csv(path: str | Path) -> bool:
    """Cheaply, whether mapqual wrote the CSV at ``path`` as a table: an older file's
    ``# mapqual:`` first line, or a mapqual table sidecar whose columns are the file's
    header row (a sidecar left beside someone else's CSV does not count)."""
    path = Path(path)
    try:
        with open(path, newline="", errors="replace") as fh:
            first = fh.readline(1 << 20)
    except OSError:
        return False
    if first.startswith(OLD_CSV_TAG):
        return True
    try:
        record = read_table_sidecar(path)
        head = next(csv.reader([first]), [])
    except (FormatError, csv.Error):
        return False
    return record is not None and record.get("columns") == head


def _csv_meta(path: Path, first: str) -> dict:
    return parse_json_object(path, first[len(OLD_CSV_TAG) :], "the '# mapqual:' metadata on line 1")
