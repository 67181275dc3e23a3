"""Occupancy mapping with OctoMap's exact semantics (thesis §3.1.1): the sparse,
parallel `OccupancyMapper`, its block store, and the exact tiled mapping of
`mapqual.core.mapping.tiles` (a map cut into tiles, each mapped on its own).

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "BlockStore": "block_store",
    "CLAMP_MAX": "config",
    "CLAMP_MIN": "config",
    "MAX_RANGE": "config",
    "MapperStats": "mapper",
    "OccupancyMapper": "mapper",
    "PROB_HIT": "config",
    "PROB_MISS": "config",
    "RES": "config",
    "TileGrid": "tiles",
    "check_max_range": "mapper",
    "check_res": "mapper",
    "check_sensor_model": "mapper",
    "check_z_range": "mapper",
    "hits_to_exceed": "mapper",
    "index_scans": "tiles",
    "map_tile": "tiles",
    "octomap_logodds": "mapper",
    "prepare_points": "mapper",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
