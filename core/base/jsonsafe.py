"""JSON-ready values: what every JSON file of mapqual stores, computed without writing one.

`json_safe` turns numpy arrays and scalars into Python lists and numbers, paths into
strings and non-finite floats into ``None`` (JSON has no NaN or infinity), so that
``json.dumps(json_safe(x), allow_nan=False)`` is standard JSON every parser reads. The
file writers (`mapqual.formats.files.atomic.write_json`) use it; so does the study
runner, which compares a study's parameters with those its manifest stored and must
therefore see them as the file holds them.
"""

from __future__ import annotations

import math
from pathlib import Path


def json_safe(o):
    """``o`` with numpy arrays and scalars as Python lists and numbers, paths as strings and
    non-finite floats as None (JSON has no NaN)."""
    if isinstance(o, dict):
        return {(k if isinstance(k, str) else str(k)): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, (str, int, bool)) or o is None:
        return o
    if hasattr(o, "tolist"):  # numpy arrays and scalars
        return json_safe(o.tolist())
    return json_safe(_default(o))


def _default(o):
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
