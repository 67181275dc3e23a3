"""mapqual's own result files: dense grids, cuboid sets, statistics, study tables,
predictor models, trajectories, transforms and control points.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "CUBOIDS_FORMAT": "cuboid_file",
    "FORMAT_NAME": "stats_file",
    "StudyFolder": "study_folder",
    "Trajectory": "trajectory",
    "WORLD_FILES": "world_folder",
    "check_policy_tasks": "study_inputs",
    "check_same_settings": "experiments",
    "check_stat_columns": "stats_file",
    "exploration_task": "study_inputs",
    "export_occupied_cloud": "maps",
    "filter_layer": "experiments",
    "is_cloud_export": "maps",
    "is_cuboids_file": "cuboid_file",
    "is_table_csv": "study_table",
    "load_cuboids": "cuboid_file",
    "load_experiments": "experiments",
    "load_grid_npz": "grid_npz",
    "load_predictor": "predictor_file",
    "load_reference_cuboids": "study_inputs",
    "load_stats_npz": "stats_file",
    "load_task": "study_folder",
    "load_world": "world_folder",
    "map_suffix": "maps",
    "parquet_available": "study_table",
    "parse_rigid_transform": "transform_file",
    "parse_seconds_ns": "trajectory",
    "read_control_points": "control_points",
    "read_kitti": "trajectory",
    "read_map": "maps",
    "read_table": "stats_file",
    "read_table_csv": "study_table",
    "read_table_parquet": "study_table",
    "read_table_sidecar": "study_table",
    "read_trajectory": "trajectory",
    "read_transform": "transform_file",
    "read_transform_file": "transform_file",
    "read_tum": "trajectory",
    "save_cuboids": "cuboid_file",
    "save_grid_npz": "grid_npz",
    "save_predictor": "predictor_file",
    "save_stats_npz": "stats_file",
    "save_world": "world_folder",
    "stats_table_settings": "experiments",
    "table_sidecar": "study_table",
    "task_key": "study_folder",
    "task_path": "study_folder",
    "write_control_points": "control_points",
    "write_kitti": "trajectory",
    "write_stats_table": "stats_file",
    "write_table_csv": "study_table",
    "write_table_parquet": "study_table",
    "write_transform": "transform_file",
    "write_tum": "trajectory",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
