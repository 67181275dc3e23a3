"""Writing and recognising files safely: atomic outputs, ownership of existing files,
pictures with provenance, small text/JSON readers.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "FolderLock": "folder_lock",
    "LOCK_NAME": "folder_lock",
    "PICTURE_SUFFIXES": "pictures",
    "RESULT_MANIFEST": "atomic",
    "TEMP_MARKER": "atomic",
    "atomic_dir": "atomic",
    "atomic_path": "atomic",
    "atomic_set": "atomic",
    "check_replaceable": "ownership",
    "check_replaceable_map": "ownership",
    "check_result_dir": "atomic",
    "describe_holder": "folder_lock",
    "file_kind": "ownership",
    "full_disk_named": "atomic",
    "lock_beside": "folder_lock",
    "make_temp_dir": "atomic",
    "make_temp_file": "atomic",
    "naming_full_disk": "atomic",
    "npz_format": "text_file",
    "npz_positive_length": "text_file",
    "parse_json_object": "text_file",
    "parse_npz_meta": "text_file",
    "read_json_file": "text_file",
    "save_figure": "pictures",
    "write_json": "atomic",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
