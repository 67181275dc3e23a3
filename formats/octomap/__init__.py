"""OctoMap's files and library: ``.ot``/``.bt`` trees (codec byte-compatible with
OctoMap), scan graphs, octomath poses, and the mapping engines by name.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "GraphSource": "graph",
    "OctoMapLibraryMapper": "library_mapper",
    "OctreeLeaves": "tree_files",
    "PROVENANCE_TAG": "tree_files",
    "Pose6D": "pose",
    "describe_graph": "graph",
    "graph2tree_scan": "pose",
    "make_mapper": "engines",
    "metric_box_keys": "tree_files",
    "parse_octree_bytes": "tree_files",
    "read_graph": "graph",
    "read_octree": "tree_files",
    "write_bt": "tree_files",
    "write_graph": "graph",
    "write_ot": "tree_files",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
