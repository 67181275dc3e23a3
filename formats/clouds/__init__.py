"""Point clouds and meshes on disk: PCD, PLY, LAS/LAZ, E57, PTS/PTX/XYZ, KITTI .bin,
STL/OBJ/OFF, behind one reader.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "CLOUD_FORMATS": "cloud_formats",
    "CLOUD_SUFFIXES": "cloud_formats",
    "CLOUD_SUFFIX_FORMATS": "cloud_formats",
    "CloudFormat": "cloud_formats",
    "CoordinateSteps": "precision",
    "MESH_SUFFIXES": "cloud_formats",
    "Mesh": "meshes",
    "Station": "station",
    "check_las_header": "las_header",
    "cloud_format": "reader",
    "coordinate_dtype": "precision",
    "coordinate_step": "precision",
    "describe_cloud": "reader",
    "describe_las": "survey",
    "describe_mesh": "meshes",
    "e57_provenance": "survey",
    "lossless_float_dtype": "station",
    "lzf_compress": "lzf",
    "lzf_decompress": "lzf",
    "make_station": "station",
    "merge_stations": "station",
    "parse_classes": "survey",
    "provenance_line": "station",
    "quantisation_warning": "precision",
    "read_cloud": "reader",
    "read_kitti_bin": "station",
    "read_las": "survey",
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
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
