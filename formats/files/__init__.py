"""Writing and recognising files safely: atomic outputs, ownership of existing files,
pictures with provenance, small text/JSON readers.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "FolderLock": "folder_lock",
    "PICTURE_SUFFIXES": "pictures",
    "RESULT_MANIFEST": "atomic",
    "atomic_dir": "atomic",
    "atomic_path": "atomic",
    "atomic_set": "atomic",
    "check_replaceable": "ownership",
    "check_replaceable_map": "ownership",
    "check_result_dir": "atomic",
    "file_kind": "ownership",
    "npz_format": "text_file",
    "npz_positive_length": "text_file",
    "parse_json_object": "text_file",
    "parse_npz_meta": "text_file",
    "read_json_file": "text_file",
    "save_figure": "pictures",
    "write_json": "atomic",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
