"""Reading small text and JSON files (lists of pairs, waypoints, summaries) and the metadata
fields of mapqual's .npz files, with one clear error line naming the file when it is
missing, a folder, binary, not valid JSON or a field is malformed.

``error`` lets a caller raise its own `MapqualError` subclass (``SimulationError`` for a
waypoint file, ``ConfigError`` for a ``--pairs`` list); the default is `FormatError`.
`read_text_file` and `read_yaml_file` live in `mapqual.core.base.textio` (core reads
sensor and waypoint files itself) and are re-exported here.
"""

from __future__ import annotations

import json
from pathlib import Path

from mapqual.core.base.errors import FormatError, MapqualError
from mapqual.core.base.textio import read_text_file, read_yaml_file

__all__ = [
    "read_text_file",
    "read_yaml_file",
    "read_json_file",
    "parse_json_object",
    "parse_npz_meta",
    "npz_positive_length",
    "npz_format",
]


def read_json_file(
    path: str | Path, what: str = "JSON file", error: type[MapqualError] = FormatError
) -> dict:
    """A JSON object from a file; anything else (bad JSON, a list, binary) is ``error``."""
    path = Path(path)
    text = read_text_file(path, what, error)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        hint = " (empty or truncated file?)" if not text.strip() or err.pos >= len(text.rstrip()) else ""
        raise error(
            f"{path}: not valid JSON at line {err.lineno}, column {err.colno}: {err.msg}{hint}"
        ) from err
    if not isinstance(data, dict):
        raise error(f"{path}: expected a JSON object in this {what}; got a {type(data).__name__}")
    return data


def parse_json_object(path: str | Path, text, what: str) -> dict:
    """``text`` (str or bytes) as a JSON object; FormatError naming ``path`` and ``what``
    (e.g. "the '# mapqual:' metadata on line 1") otherwise."""
    try:
        data = json.loads(text)
    except ValueError as err:
        raise FormatError(f"{path}: {what} is not valid JSON ({err})") from err
    if not isinstance(data, dict):
        raise FormatError(f"{path}: {what} must be a JSON object; got a {type(data).__name__}")
    return data


def parse_npz_meta(path: str | Path, meta_text, what: str) -> dict:
    """An .npz's ``meta`` entry (a JSON object in a string scalar) as a dict; FormatError
    naming ``path`` and ``what`` (e.g. "grid metadata") otherwise."""
    if meta_text.dtype.kind not in "US" or meta_text.size != 1:
        raise FormatError(
            f"{path}: {what} 'meta' must be a JSON string; got an array of dtype "
            f"{meta_text.dtype} and shape {meta_text.shape}"
        )
    return parse_json_object(path, str(meta_text.reshape(())), f"{what} 'meta'")


def npz_positive_length(path: str | Path, value, field: str, quantity: str | None = None) -> float:
    """An .npz field holding one positive finite length in metres (a grid's ``res``, a stats
    grid's ``cuboid``); ``field`` names the entry, ``quantity`` (default ``field``) its value."""
    if value.size != 1 or value.dtype.kind not in "iuf":
        raise FormatError(
            f"{path}: {field} must be one number (metres); got an array of dtype {value.dtype} "
            f"and shape {value.shape}"
        )
    v = float(value.reshape(()))
    if not v > 0 or v == float("inf"):
        raise FormatError(
            f"{path}: {quantity or field} must be a positive finite length in metres; got {v!r}"
        )
    return v


def npz_format(path: str | Path) -> str | None:
    """The ``format`` an .npz's ``meta`` names ("mapqual-grid", "mapqual-stats",
    "mapqual-cuboids"); None when the file is unreadable or names none (cheap: reads
    ``meta`` only; the loader that follows reports any damage)."""
    import zipfile

    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"])) if "meta" in z.files else None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None
    return meta.get("format") if isinstance(meta, dict) else None
