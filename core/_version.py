"""Package version, read from the installed distribution's metadata.

Every command starts by importing this module, and every output records the versions of the
libraries that shape results (`mapqual.core.base.provenance`). ``importlib.metadata`` costs
~40 ms to import and ~30 ms to look up those libraries, several per cent of a small command's
start-up; a wheel or editable install leaves a ``NAME-VERSION.dist-info`` folder on
``sys.path`` (the name normalised, PEP 427), so one listing of each ``sys.path`` folder gives
the same versions (an ``.egg-info`` folder, as a source tree's build leaves one: its
``PKG-INFO``). A name this cannot settle (not found, two copies in one folder) is asked of
``importlib.metadata``, as before.
"""

from __future__ import annotations

import functools
import os
import re
import sys


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


@functools.cache
def _listed_versions() -> dict[str, str | None]:
    """Normalised name -> version of each distribution on sys.path; None: ask importlib.metadata."""
    found: dict[str, str | None] = {}
    for entry in sys.path:
        try:
            names = os.listdir(entry or os.curdir)
        except OSError:  # a zip file, a missing folder
            continue
        here: dict[str, str | None] = {}
        for n in names:
            if n.endswith(".egg-info"):
                key = _normalise(n[: -len(".egg-info")].partition("-")[0])
                version = _pkg_info_version(os.path.join(entry or os.curdir, n, "PKG-INFO"))
            elif n.endswith(".dist-info"):
                name, _, version = n[: -len(".dist-info")].partition("-")
                key = _normalise(name)
            else:
                continue
            here[key] = None if (key in here or not version) else version
        for key, version in here.items():
            found.setdefault(key, version)  # the first sys.path entry wins, as in importlib.metadata
    return found


def _pkg_info_version(path: str) -> str | None:
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("Version:"):
                    return line.split(":", 1)[1].strip()
                if not line.strip():  # the end of the headers
                    break
    except OSError:
        pass
    return None


def distribution_version(name: str) -> str | None:
    """The installed version of distribution ``name`` (what ``importlib.metadata.version``
    gives), or None when it is not installed."""
    version = _listed_versions().get(_normalise(name))
    if version is not None:
        return version
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


__version__ = distribution_version("mapqual") or "0+unknown"  # 0+unknown: a source tree not installed
