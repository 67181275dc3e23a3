"""Scan sources: everything that yields `Scan`s (scan logs, bags, OctoMap graphs,
folders of clouds), chosen by kind, with the shared scan filters.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "CLOUD_FILE_SUFFIXES": "folder_source",
    "DROP_BAD_POSE": "scan_filters",
    "DROP_EMPTY": "scan_filters",
    "DROP_NO_TRANSFORM": "scan_filters",
    "DROP_UNREADABLE": "scan_filters",
    "FolderSource": "folder_source",
    "IngestOptions": "base",
    "IngestSummary": "base",
    "NOMINAL_PERIOD_NS": "folder_source",
    "NOTE_WINDOW": "scan_filters",
    "OPENERS": "registry",
    "POINTS_NO_RETURN": "scan_filters",
    "STAMPS": "base",
    "ScanPipeline": "scan_filters",
    "ScanSource": "base",
    "check_scanlog_output": "ingest",
    "describe_folder": "folder_source",
    "detect_kind": "registry",
    "ingest_to_scanlog": "ingest",
    "natural_key": "folder_source",
    "open_scan_source": "registry",
    "outside_window_note": "scan_filters",
    "validate_options": "scan_filters",
    "write_source_to_scanlog": "ingest",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
