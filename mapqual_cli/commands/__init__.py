"""The subcommands, one thin module per group: parse options, load inputs, call the
library, save and plot. `mapqual_cli.main.COMMANDS` lists them.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "POLICY_HELP": "nbv",
    "available_commands": "demo",
    "check_output_folder": "demo",
    "eval_metrics": "metrics",
    "experiment_options": "stats",
    "ingest_options": "ingest",
    "options_from_kwargs": "ingest",
    "run_cli": "demo",
    "summary_rows": "ingest",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
