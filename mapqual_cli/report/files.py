"""Light readers for `mapqual report`: peek at what a mapqual output file says about itself.

Nothing here loads a whole study: JSON records, the sidecars of CSV tables, the ``meta``
member of ``.npz`` files and the first rows of small tables. Every reader is tolerant (a
file it cannot read yields ``None`` and a note, never an exception), because a report must
be written from folders that contain only some outputs, or outputs of other versions.
"""

from __future__ import annotations

import csv
import json
import zipfile
from pathlib import Path

import numpy as np

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
JPEG_MAGIC = b"\xff\xd8\xff"
IMAGE_SUFFIXES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".svg": "image/svg+xml"}
SET_OCC = {"occ", "u_occ", "occupied"}
SET_EMPTY = {"empty", "u_empty", "free"}


def read_json(path: Path) -> dict | None:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


def png_description(path: Path) -> dict | None:
    """The JSON of a PNG's ``Description`` text chunk (where mapqual's pictures keep their
    provenance), read chunk by chunk up to the image data; None when absent or unreadable."""
    import struct

    try:
        with open(path, "rb") as fh:
            if fh.read(8) != PNG_MAGIC:
                return None
            while True:
                head = fh.read(8)
                if len(head) < 8:
                    return None
                n, kind = struct.unpack(">I4s", head)
                if kind in (b"IDAT", b"IEND") or n > 1 << 24:
                    return None
                data = fh.read(n)
                fh.seek(4, 1)  # CRC
                if kind == b"tEXt" and data.startswith(b"Description\x00"):
                    out = json.loads(data.split(b"\x00", 1)[1].decode("latin-1"))
                    return out if isinstance(out, dict) else None
    except (OSError, ValueError, struct.error):
        return None


def find_provenance(record) -> dict | None:
    """The outermost mapqual provenance record (a dict with ``producer`` and ``command``) inside
    ``record``."""
    queue = [record]
    while queue:
        item = queue.pop(0)
        if isinstance(item, dict):
            if isinstance(item.get("command"), str) and str(item.get("producer", "")).startswith("mapqual"):
                return item
            queue.extend(v for v in item.values() if isinstance(v, (dict, list)))
        elif isinstance(item, list):
            queue.extend(v for v in item[:50] if isinstance(v, (dict, list)))
    return None


def csv_meta(path: Path) -> dict:
    """The record of a mapqual CSV table: its sidecar ``NAME.csv.json``'s ``meta`` (plus
    ``table_rows``) or, in an older table, the ``# mapqual: {json}`` first line ({} if none)."""
    side = read_json(Path(str(path) + ".json"))
    if side is not None and side.get("format") == "mapqual-table" and isinstance(side.get("meta"), dict):
        return {**side["meta"], "table_rows": side.get("table_rows")}
    try:
        with open(path, newline="", errors="replace") as fh:
            first = fh.readline(1 << 20)
    except OSError:
        return {}
    if first.startswith("# mapqual: "):
        try:
            data = json.loads(first[len("# mapqual: ") :])
            return data if isinstance(data, dict) else {}
        except ValueError:
            return {}
    return {}


def read_csv_columns(
    path: Path, max_rows: int | None = None
) -> tuple[list[str], list[list[str]], int] | None:
    """Header, up to ``max_rows`` rows (all when None) and the total row count; comment lines skipped."""
    try:
        with open(path, newline="", errors="replace") as fh:
            reader = csv.reader(line for line in fh if not line.startswith("#"))
            header = next(reader, None)
            if not header:
                return None
            rows: list[list[str]] = []
            total = 0
            for row in reader:
                if not row:
                    continue
                total += 1
                if max_rows is None or len(rows) < max_rows:
                    rows.append(row)
    except (OSError, csv.Error):
        return None
    return header, rows, total


def numeric_columns(header: list[str], rows: list[list[str]]) -> dict[str, np.ndarray]:
    """Columns whose every non-empty field parses as a number (empty = NaN), as float arrays."""
    out = {}
    for j, name in enumerate(header):
        vals = [r[j] if j < len(r) else "" for r in rows]
        try:
            out[name] = np.array([float(v) if v.strip() else np.nan for v in vals], dtype=np.float64)
        except ValueError:
            continue
    return out


def text_column(header: list[str], rows: list[list[str]], name: str) -> np.ndarray | None:
    if name not in header:
        return None
    j = header.index(name)
    return np.array([(r[j] if j < len(r) else "").strip().lower() for r in rows])


def bool_column(header: list[str], rows: list[list[str]], name: str) -> np.ndarray | None:
    col = text_column(header, rows, name)
    return None if col is None else np.isin(col, ("true", "1", "1.0", "yes"))


def npz_meta(path: Path) -> dict | None:
    """The JSON ``meta`` member of a mapqual ``.npz`` (grid, stats, cuboids, ...), or None."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "meta" not in z.files:
                return None
            meta = json.loads(str(z["meta"]))
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError):
        return None
    return meta if isinstance(meta, dict) else None


def npz_array(path: Path, name: str) -> np.ndarray | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return z[name] if name in z.files else None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError):
        return None


def mcap_summary(path: Path) -> dict | None:
    """Topics with message counts, duration and ``mapqual`` metadata (JSON fields decoded) of an MCAP file."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            meta = [dict(m.metadata) for m in reader.iter_metadata() if m.name == "mapqual"]
    except Exception:
        return None
    out: dict = {"topics": {}, "metadata": {}}
    if summary is not None:
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, ch in summary.channels.items():
            out["topics"][ch.topic] = int(counts.get(cid, 0))
        if summary.statistics and summary.statistics.message_count:
            out["seconds"] = (
                summary.statistics.message_end_time - summary.statistics.message_start_time
            ) / 1e9
    if meta:
        rec = meta[-1]
        for k, v in rec.items():
            try:
                rec[k] = json.loads(v) if isinstance(v, str) and v[:1] in "{[" else v
            except ValueError:
                pass
        out["metadata"] = rec
    return out


def image_ok(path: Path) -> bool:
    """True when the file starts like the image its suffix says (so no broken <img> is embedded)."""
    kind = IMAGE_SUFFIXES.get(path.suffix.lower())
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
            size = path.stat().st_size
    except OSError:
        return False
    if kind == "image/png":
        if not head.startswith(PNG_MAGIC) or size < 60:
            return False
        with open(path, "rb") as fh:
            fh.seek(max(size - 12, 0))
            return b"IEND" in fh.read()
    if kind == "image/jpeg":
        return head.startswith(JPEG_MAGIC)
    if kind == "image/svg+xml":
        return b"<svg" in head or b"<?xml" in head
    return False


def human_size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return f"{n:.1f} GB"


def path_size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
