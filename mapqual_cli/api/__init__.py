"""mapqual: the Python API, one function per stage, as the CLI's commands call them.

``build_map``, ``build_tiled_map`` (a tiled map on Dask), ``evaluate`` (-> `QualityResult`;
``evaluate_tiled`` per tile of a tiled map), ``viewpoint_stats`` (``viewpoint_stats_tiled``
per tile), ``plan_nbv`` and ``degrade_study`` compute and return; they never print nor
write the command's files (but ``build_tiled_map``, which writes its tiles folder a tile at
a time).
Names load on first use (PEP 562), so ``import mapqual.core...`` stays light.
"""

from __future__ import annotations

import importlib

if __name__ != "mapqual":  # installed from mapqual_cli/api/ as `mapqual` only
    raise ImportError(f"the mapqual API is imported as `mapqual`, not as `{__name__}`")

_EXPORTS = {
    "build_map": "mapqual.maps",
    "BuiltMap": "mapqual.maps",
    "build_tiled_map": "mapqual.tiled_maps",
    "TiledMap": "mapqual.tiled_maps",
    "evaluate_tiled": "mapqual.tiled_maps",
    "viewpoint_stats_tiled": "mapqual.tiled_maps",
    "evaluate": "mapqual.quality",
    "QualityResult": "mapqual.quality",
    "MapComparison": "mapqual.quality",
    "viewpoint_stats": "mapqual.stats",
    "StatsResult": "mapqual.stats",
    "plan_nbv": "mapqual.nbv",
    "PlanResult": "mapqual.nbv",
    "degrade_study": "mapqual.degradation",
    "DegradeStudy": "mapqual.degradation",
    "IngestOptions": "mapqual.formats.sources.base",
    "__version__": "mapqual.core._version",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'mapqual' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
