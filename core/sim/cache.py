"""An on-disk cache for simulation assets that are slow to regrow (the tree library).

Growing the 15 space-colonisation trees takes 2-6 s, which every process that builds a tree
world (``gen-world``, ``simulate`` of a bare mesh, studies, tests) would pay again. The meshes
are a pure function of their parameters and of the code that grows them, so they are cached
in one ``.npz`` per parameter set:

* location: ``$MAPQUAL_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/mapqual``, else
  ``~/.cache/mapqual``; ``MAPQUAL_CACHE_DIR`` set to an empty string, ``0``, ``off``,
  ``false`` or ``none`` disables the cache;
* key: SHA-256 of the parameters, the mapqual, NumPy and SciPy versions and the source of
  the module that grows the meshes — any change to any of them is a different file, so a
  stale entry is never read;
* written atomically (temporary sibling renamed into place), so concurrent processes at
  worst grow the same library twice; an unreadable or inconsistent entry is ignored and
  rewritten; a cache that cannot be written (read-only home) is silently skipped.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

log = logging.getLogger("mapqual.sim")

CACHE_ENV = "MAPQUAL_CACHE_DIR"
_OFF = ("", "0", "off", "false", "none", "no")


def cache_dir() -> Path | None:
    """The cache folder, or None when the cache is disabled."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "mapqual"


def cache_key(name: str, parameters: dict, source_files: Sequence[str | os.PathLike] = ()) -> str:
    """Content key of a cached result: parameters, library versions and producing code."""
    import scipy

    from mapqual.core._version import __version__

    h = hashlib.sha256()
    meta = {
        "name": name,
        "parameters": parameters,
        "mapqual": __version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }
    h.update(json.dumps(meta, sort_keys=True, default=str).encode())
    for f in source_files:
        h.update(Path(f).read_bytes())
    return h.hexdigest()[:24]


def _load(path: Path, key: str) -> list[tuple[np.ndarray, np.ndarray]] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            n = int(z["count"])
            out = [(z[f"v{i}"].astype(np.float64), z[f"t{i}"].astype(np.int32)) for i in range(n)]
    except FileNotFoundError:
        return None
    except Exception as err:  # truncated, corrupt, foreign: regrow and rewrite
        log.debug("ignoring unreadable cache entry %s (%s)", path, err)
        return None
    return out


def _store(path: Path, key: str, meshes: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Write one entry: a temporary sibling renamed into place, so a reader never sees half
    an entry. The cache's own few lines rather than the file layer's atomic writer (core
    imports no file formats); an entry that cannot be written is skipped."""
    arrays: dict = {"key": np.array(key), "count": np.array(len(meshes))}
    for i, (v, t) in enumerate(meshes):
        arrays[f"v{i}"], arrays[f"t{i}"] = v, t
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".part{path.suffix}", dir=path.parent)
    except OSError as err:  # read-only home: caching is an optimisation only
        log.debug("cannot write cache entry %s (%s)", path, err)
        return
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # as open() would have made it (mkstemp's is private)
        os.replace(tmp, path)
    except BaseException as err:  # nothing half-written stays behind
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if not isinstance(err, OSError):
            raise
        log.debug("cannot write cache entry %s (%s)", path, err)  # full disk: skipped


def cached_meshes(
    name: str,
    parameters: dict,
    build: Callable[[], list[tuple[np.ndarray, np.ndarray]]],
    source_files: Sequence = (),
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``build()`` (a list of (vertices, triangles)) through the disk cache."""
    folder = cache_dir()
    if folder is None:
        return build()
    key = cache_key(name, parameters, source_files)
    path = folder / f"{name}-{key}.npz"
    found = _load(path, key)
    if found is not None:
        return found
    meshes = build()
    _store(path, key, meshes)
    return meshes
