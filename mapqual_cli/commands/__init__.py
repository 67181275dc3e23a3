"""The subcommands, one thin module per group: parse options, load inputs, call the
library, save and plot. `mapqual_cli.main.COMMANDS` lists them.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "POLICY_HELP": "nbv",
    "available_commands": "demo",
    "check_output_folder": "demo",
    "eval_metrics": "metrics",
    "experiment_options": "stats",
    "ingest_options": "ingest",
    "options_from_kwargs": "ingest",
    "summary_rows": "ingest",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
