"""`Scan`: one lidar sweep in the fixed frame — the unit every pipeline step consumes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Scan:
    """One scan: timestamp, sensor pose in the fixed frame, points in the fixed frame.

    Attributes
    ----------
    stamp_ns: acquisition time, integer nanoseconds (ROS time).
    origin: (3,) float64 sensor origin in the fixed frame.
    orientation: (4,) float64 sensor orientation quaternion (x, y, z, w) in the fixed frame.
    points: (N, 3) float32 finite points in the fixed frame (no-returns already dropped).
    frame_id: name of the fixed frame.
    """

    stamp_ns: int
    origin: np.ndarray
    orientation: np.ndarray
    points: np.ndarray
    frame_id: str = "map"
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.orientation = np.asarray(self.orientation, dtype=np.float64).reshape(4)
        pts = np.asarray(self.points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3); got {pts.shape!r}")
        self.points = np.ascontiguousarray(pts, dtype=np.float32)

    @property
    def stamp(self) -> float:
        """Timestamp in seconds."""
        return self.stamp_ns * 1e-9

    @property
    def pose_matrix(self) -> np.ndarray:
        """4x4 homogeneous sensor pose in the fixed frame."""
        from mapqual.core.base.transforms import quat_to_matrix

        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(self.orientation)
        T[:3, 3] = self.origin
        return T

    def __len__(self) -> int:
        return int(self.points.shape[0])
