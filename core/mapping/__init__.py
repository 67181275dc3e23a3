"""Occupancy mapping with OctoMap's exact semantics (thesis §3.1.1): the sparse,
parallel `OccupancyMapper` and its block store.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "BlockStore": "block_store",
    "MapperStats": "mapper",
    "OccupancyMapper": "mapper",
    "check_max_range": "mapper",
    "check_res": "mapper",
    "check_sensor_model": "mapper",
    "check_z_range": "mapper",
    "octomap_logodds": "mapper",
    "prepare_points": "mapper",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
