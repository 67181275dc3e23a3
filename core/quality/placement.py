"""Where the cuboids of a set are: shared properties of cuboid sets with and without voxels.

No numpy at import: the tiled runs' voxel-less sets (mapqual.TiledCuboids) subclass it, and the
API's modules load without numpy (tests/cli/test_options.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np


class CuboidPlacement:
    """Positions from a set's ``index`` (K, 3) int64, ``cuboid`` edge (m), ``z_offset`` (m) and
    ``occ`` (K,): `mapqual.core.quality.cuboids.CuboidSet` and the tiled ``eval-metrics`` sets (each
    defines ``ids`` itself: `cuboid_flat_id` lives with the sets)."""

    index: np.ndarray
    occ: np.ndarray
    cuboid: float
    z_offset: float

    @property
    def min_corner(self) -> np.ndarray:
        import numpy as np

        return self.index.astype(np.float64) * self.cuboid + np.array([0.0, 0.0, self.z_offset])

    @property
    def centers(self) -> np.ndarray:
        return self.min_corner + 0.5 * self.cuboid

    @property
    def set_labels(self) -> np.ndarray:
        import numpy as np

        return np.where(self.occ, "occ", "empty")
