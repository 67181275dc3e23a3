"""The simulator (thesis §3.2.1): assets, worlds, a spinning lidar by ray casting,
range and localisation noise, and the experiments that drive it.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "ASSETS": "world",
    "ASSET_KINDS": "assets",
    "DISTRIBUTIONS": "world",
    "EXPERIMENTS": "config",
    "Experiment": "experiments",
    "ExperimentConfig": "config",
    "LidarScan": "lidar",
    "LidarSimulator": "lidar",
    "MAX_ASSET_EXTENT": "assets",
    "MAX_WORLD_SIZE": "world",
    "N_TREE_MODELS": "assets",
    "PLACEMENT_COLUMNS": "world",
    "POSE_NOISE_LEVELS": "noise",
    "PRESETS": "lidar",
    "Placement": "world",
    "RangeNoise": "noise",
    "RaycastScene": "lidar",
    "SimFrame": "experiments",
    "TREE_LIBRARY_SEED": "assets",
    "TriMesh": "assets",
    "World": "world",
    "apply_range_noise": "noise",
    "asset_models": "assets",
    "base_radius": "assets",
    "cached_meshes": "cache",
    "generate_world": "world",
    "load_sensor": "lidar",
    "make_rect": "assets",
    "merge_meshes": "assets",
    "perturb_pose": "noise",
    "plan_trajectory": "experiments",
    "pose_noise_sigmas": "noise",
    "pose_xyyaw": "experiments",
    "read_stops": "experiments",
    "sensor_from_dict": "lidar",
    "thesis_suite": "world",
    "world_asset": "world",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
