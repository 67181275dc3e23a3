"""What produced a file: command line, parameters, library versions, time.

Every output of mapqual embeds ``provenance(...)`` (JSON metadata, PLY comments, MCAP
metadata records, npz ``meta`` entries) so a file always says where it came from.
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import platform
import sys

from mapqual.core._version import __version__, distribution_version

_LIBS = ("numpy", "scipy", "numba", "open3d", "pot", "rosbags", "mcap", "scikit-learn", "pyoctomap")

# Set by the CLI entry point so library calls made by a command know the command line.
_CURRENT_COMMAND: list[str] | None = None


def set_command(argv: list[str]) -> None:
    global _CURRENT_COMMAND
    _CURRENT_COMMAND = list(argv)


def library_versions() -> dict[str, str]:
    """Versions of mapqual, Python and the libraries that shape results (a fresh copy)."""
    return dict(_library_versions())


@functools.cache
def _library_versions() -> dict[str, str]:
    # read once per process, and without importlib.metadata (core/_version.py: ~70 ms of a
    # command's start-up); every output (each figure of a command) records them
    out = {"mapqual": __version__, "python": platform.python_version()}
    for name in _LIBS:
        version = distribution_version(name)
        if version is not None:
            out[name] = version
    return out


def _jsonable(value):
    try:
        json.dumps(value)
        return value
    except TypeError:
        if isinstance(value, dict):
            return {str(k): _jsonable(v) for k, v in value.items()}
        if isinstance(value, (list, tuple, set)):
            return [_jsonable(v) for v in value]
        if hasattr(value, "tolist"):
            return value.tolist()
        return str(value)


def provenance(parameters: dict | None = None, command: list[str] | None = None, **extra) -> dict:
    """A JSON-serialisable record of what produced an output."""
    cmd = command if command is not None else (_CURRENT_COMMAND or [sys.argv[0], *sys.argv[1:]])
    rec = {
        "producer": "mapqual",
        "command": " ".join(cmd),
        "parameters": _jsonable(parameters or {}),
        "versions": library_versions(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    rec.update(_jsonable(extra))
    return rec
