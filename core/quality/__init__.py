"""Local map quality on cuboids (thesis ch. 4): cuboid extraction (Algorithm 1), the
per-cuboid metrics, their compiled kernels and the batched Sinkhorn solver.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "ALL_METRICS": "registry",
    "CONVERGED_TOL": "sinkhorn_converged",
    "CuboidSet": "cuboids",
    "DEFAULT_METRICS": "registry",
    "EXTRA_METRICS": "registry",
    "METRICS": "registry",
    "MetricInputs": "metric_inputs",
    "MetricSpec": "registry",
    "OBSERVED_BOUNDS": "cuboids",
    "POT_MAX_ITER": "sinkhorn",
    "SAFETY_MAX_ITER": "sinkhorn_converged",
    "SATURATION": "registry",
    "Screen": "metric_kernels",
    "SinkhornState": "sinkhorn",
    "WD_SOLVERS": "registry",
    "ahd": "metrics",
    "ahd_from": "metric_inputs",
    "as_gt": "metric_kernels",
    "attach_map": "cuboids",
    "check_metrics": "registry",
    "column_name": "registry",
    "compute_metrics": "metrics",
    "cost_matrix": "sinkhorn",
    "cuboid_cell_index": "cuboids",
    "cuboid_diagonal": "registry",
    "cuboid_flat_id": "cuboids",
    "cuboid_index_from_id": "cuboids",
    "dkl_observed": "metric_inputs",
    "dkl_sums": "metric_kernels",
    "dkl_unknown": "metric_inputs",
    "error_metric_names": "registry",
    "evaluate_cuboids": "metrics",
    "extract_common_cuboids": "cuboids",
    "extract_cuboids": "cuboids",
    "extract_reference_cuboids": "cuboids",
    "fmt": "registry",
    "kappa_from_counts": "metric_kernels",
    "metric_columns": "registry",
    "metric_of_column": "registry",
    "nearest_counts": "metric_kernels",
    "observed_mask": "cuboids",
    "ordered_specs": "registry",
    "redo_unconverged_as_pot": "sinkhorn",
    "refuse_invalid": "metric_kernels",
    "screen": "metric_kernels",
    "sinkhorn_converged_cuboids": "sinkhorn_converged",
    "sinkhorn_cuboids": "sinkhorn",
    "sinkhorn_unbalanced_cuboids": "sinkhorn",
    "surface_counts": "metric_inputs",
    "transport_histograms": "sinkhorn",
    "worst_case": "registry",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
