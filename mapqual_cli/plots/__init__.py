"""The figures of the commands (matplotlib, Agg backend, imported inside functions),
saved atomically with provenance.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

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


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
