"""Reference (ground-truth) grids from meshes and TLS / total-station clouds
(thesis §3.1.2), and rigid alignment from control points (§3.2.2).

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "align_control_points": "align",
    "estimate_rigid_transform": "align",
    "reference_from_clouds": "reference_grid",
    "statistical_outlier_mask": "reference_grid",
    "tri_overlaps_unit_voxel": "mesh_voxels",
    "voxelize_mesh": "reference_grid",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
