"""The figures of the commands (matplotlib, Agg backend, imported inside functions),
saved atomically with provenance.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "metric_label": "degradation",
    "plot_alpha_sweep": "nbv",
    "plot_curves": "degradation",
    "plot_decision": "nbv",
    "plot_layers": "stats",
    "plot_policy_bands": "nbv",
    "plot_precision_recall": "degradation",
    "plot_q_vs_discovered": "nbv",
    "plot_quality_by_height": "stats",
    "plot_quality_vs_statistic": "stats",
    "render_preview": "previews",
    "save_preview": "previews",
    "write_preview": "map_preview",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
