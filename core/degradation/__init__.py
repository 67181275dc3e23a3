"""The controlled-degradation study of the metrics (thesis §4.2.2-4.3.3): edit models,
the task list, and the analysis (curves, precision-recall, sensitivity).

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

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


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
