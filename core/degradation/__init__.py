"""The controlled-degradation study of the metrics (thesis §4.2.2-4.3.3): edit models,
the task list, and the analysis (curves, precision-recall, sensitivity).

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "DegradeAnalysis": "analysis",
    "HIGHLIGHT_MARKERS": "analysis",
    "MODELS": "degrade",
    "MODEL_LABELS": "degrade",
    "NEIGHBOUR_OFFSETS": "degrade",
    "ReferenceCuboids": "study",
    "STUDY_METRICS": "degrade",
    "analyse_degradation": "analysis",
    "check_degradation_tasks": "study",
    "check_metric_options": "study",
    "confusion_counts": "analysis",
    "degradation_states": "degrade",
    "degradation_task": "degrade",
    "evaluate_states": "degrade",
    "highlight_indices": "analysis",
    "iterations_for": "degrade",
    "make_degradation_tasks": "degrade",
    "metric_columns": "analysis",
    "metric_kind": "analysis",
    "metric_order": "analysis",
    "model_rng": "degrade",
    "parse_models": "degrade",
    "precision_recall": "analysis",
    "reference_cuboids_of": "study",
    "sample_cuboids": "study",
    "sensitivity_markdown": "analysis",
    "sensitivity_symbol": "analysis",
    "split_metrics": "degrade",
    "split_quotas": "study",
    "study_table": "study",
    "thesis_agreement": "analysis",
    "voxel_permutation": "degrade",
    "world_type_of": "study",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
