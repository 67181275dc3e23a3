"""Scan sources: everything that yields `Scan`s (scan logs, bags, OctoMap graphs,
folders of clouds), chosen by kind, with the shared scan filters.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CLOUD_FILE_SUFFIXES": "folder_source",
    "DROP_BAD_POSE": "scan_filters",
    "DROP_EMPTY": "scan_filters",
    "DROP_NO_TRANSFORM": "scan_filters",
    "DROP_UNREADABLE": "scan_filters",
    "FolderSource": "folder_source",
    "IngestOptions": "base",
    "IngestSummary": "base",
    "NOTE_WINDOW": "scan_filters",
    "OPENERS": "registry",
    "POINTS_NO_RETURN": "scan_filters",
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


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
