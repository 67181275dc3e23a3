"""Point clouds and meshes on disk: PCD, PLY, LAS/LAZ, E57, PTS/PTX/XYZ, KITTI .bin,
STL/OBJ/OFF, behind one reader.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CLOUD_FORMATS": "cloud_formats",
    "CLOUD_SUFFIXES": "cloud_formats",
    "CLOUD_SUFFIX_FORMATS": "cloud_formats",
    "CloudFormat": "cloud_formats",
    "MESH_SUFFIXES": "cloud_formats",
    "Mesh": "meshes",
    "Station": "station",
    "describe_cloud": "reader",
    "describe_mesh": "meshes",
    "e57_provenance": "survey",
    "lossless_float_dtype": "station",
    "lzf_compress": "lzf",
    "lzf_decompress": "lzf",
    "make_station": "station",
    "merge_stations": "station",
    "provenance_line": "station",
    "read_cloud": "reader",
    "read_kitti_bin": "station",
    "read_mesh": "meshes",
    "read_ply": "ply",
    "read_points": "reader",
    "reference_from_path": "reference_sources",
    "resolve_world_mesh": "meshes",
    "source_kind": "reference_sources",
    "write_cloud": "reader",
    "write_kitti_bin": "station",
    "write_mesh": "meshes",
    "write_ply": "ply",
    "write_sidecar": "station",
    "write_stations": "reader",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
