"""Viewpoint statistics (thesis ch. 5): the grid G and its builder, the Mann-Whitney
indicator tests, the joined datasets and the quality predictors; `tiled`: G per tile (``stats --tile``).

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "FEATURES": "predictor",
    "MAX_ESTIMATORS": "predictor",
    "QualityPredictor": "predictor",
    "RECORD": "grid",
    "SET_TITLES": "indicators",
    "STATISTICS": "indicators",
    "STAT_NAMES": "grid",
    "SYMBOLS": "indicators",
    "StatsGrid": "grid",
    "THESIS_HYPERPARAMETERS": "predictor",
    "ViewpointStats": "viewpoint_stats",
    "add_observation": "grid",
    "cell_index": "grid",
    "check_hyperparameters": "predictor",
    "concat": "dataset",
    "experiment_tests": "indicators",
    "grouped_split_indices": "predictor",
    "index_stats_scans": "tiled",
    "indicator_test": "indicators",
    "join_experiment": "dataset",
    "merge_tile_stats": "tiled",
    "metrics_table_path": "dataset",
    "predicted_statistics": "grid",
    "quality_classes": "predictor",
    "ratio_table": "indicators",
    "ratio_table_markdown": "indicators",
    "sector_index": "grid",
    "split_groups": "predictor",
    "split_indices": "predictor",
    "swept_sector_mask": "grid",
    "tile_stats": "tiled",
    "train_quality_models": "predictor",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
