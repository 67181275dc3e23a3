"""The types and kernels every stage shares: errors, provenance, rigid transforms,
`Scan`, `VoxelGrid` on OctoMap's key lattice, and the one ray-traversal kernel.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "BagError": "errors",
    "ConfigError": "errors",
    "FormatError": "errors",
    "GridError": "errors",
    "IngestError": "errors",
    "KEY_OFFSET": "grid",
    "MappingError": "errors",
    "MapqualError": "errors",
    "MetricsError": "errors",
    "PlanningError": "errors",
    "PointCloudError": "errors",
    "PredictorError": "errors",
    "PredictorFileError": "errors",
    "ReferenceError_": "errors",
    "ReportError": "errors",
    "Scan": "scan",
    "SimulationError": "errors",
    "StatsError": "errors",
    "StudyError": "errors",
    "TransformError": "errors",
    "VoxelGrid": "grid",
    "cell_ray_count": "raytrace",
    "cell_ray_into": "raytrace",
    "check_resolution": "grid",
    "check_transform": "transforms",
    "coord_to_key": "grid",
    "count_end_outside_keys": "raytrace",
    "count_truncated": "raytrace",
    "euler_to_quat": "transforms",
    "invert_pose": "transforms",
    "json_safe": "jsonsafe",
    "key_to_coord": "grid",
    "library_versions": "provenance",
    "make_pose": "transforms",
    "matrix_to_quat": "transforms",
    "octomap_key": "raytrace",
    "octomap_point_end": "raytrace",
    "octomap_ray_next": "raytrace",
    "octomap_ray_start": "raytrace",
    "quat_normalize": "transforms",
    "quat_slerp": "transforms",
    "quat_to_euler": "transforms",
    "quat_to_matrix": "transforms",
    "read_text_file": "textio",
    "read_yaml_file": "textio",
    "set_command": "provenance",
    "transform_points": "transforms",
    "traverse_cells_batch": "raytrace",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
