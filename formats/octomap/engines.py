"""The mapping engines by name: ``build-map --engine``.

``native`` is `mapqual.core.mapping.mapper.OccupancyMapper`; ``octomap`` the real OctoMap
(pyoctomap) behind the same interface (`mapqual.formats.octomap.library_mapper`). Adding an
engine is one entry here ("module:class", imported only when chosen).
"""

from __future__ import annotations

import importlib

from mapqual.core.base.errors import MappingError

ENGINES: dict[str, str] = {
    "native": "mapqual.core.mapping.mapper:OccupancyMapper",
    "octomap": "mapqual.formats.octomap.library_mapper:OctoMapLibraryMapper",
}


def make_mapper(engine: str = "native", **kwargs):
    """The mapper of ``engine`` (a key of `ENGINES`), built with the mapper's parameters."""
    if engine not in ENGINES:
        choices = " or ".join(repr(name) for name in ENGINES)
        raise MappingError(f"--engine {engine!r}; expected {choices}")
    module, name = ENGINES[engine].split(":")
    return getattr(importlib.import_module(module), name)(**kwargs)
