"""`mapqual report`: what run folders produced (gather, sections, results), summarised
(headline: "What this shows") and drawn as one self-contained HTML page (html, from the
jinja2 template of templates; Markdown files through markdown).

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "BAG_SUFFIXES": "model",
    "COMMAND_KINDS": "model",
    "FOLDER_COMMANDS": "model",
    "Figure": "model",
    "Finding": "headline",
    "LOW_R2": "headline",
    "INDEX_COLUMNS": "model",
    "KIND_ORDER": "model",
    "KIND_TITLES": "model",
    "MAP_FILE_SUFFIXES": "model",
    "MAX_FILES": "model",
    "Record": "model",
    "RunReport": "model",
    "SIGNATURES": "model",
    "SINKHORN_CAP": "results",
    "SKIP_DIRS": "model",
    "Section": "model",
    "Step": "model",
    "Table": "model",
    "collect_report": "gather",
    "csv_meta": "files",
    "file_record": "model",
    "fmt_value": "model",
    "findings": "headline",
    "metric_histograms": "figures",
    "parse_number": "model",
    "q_curve": "figures",
    "read_json": "files",
    "record_of": "model",
    "render_markdown": "markdown",
    "render_report_html": "html",
    "write_report_html": "html",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
