"""OctoMap's ``octomath`` pose arithmetic, reproduced bit for bit in float32 numpy.

OctoMap stores a pose as a float32 translation and a float32 quaternion ``(u, x, y, z)``
(u = w) and evaluates everything in float32, operation by operation, in the order the C++
source writes it (``Quaternion::operator*``, ``Quaternion::rotate`` = ``q * v * q.inv()``,
``Pose6D::transform`` = rotate + translate, ``normalized`` summing float32 squares in
double). Reproducing that order is what makes the points of a scan graph come out exactly
as OctoMap's ``graph2tree`` inserts them (checked against pyoctomap's
``Pointcloud.transform``). Vectors may be arrays: every operation broadcasts.
"""

from __future__ import annotations

import math

import numpy as np

f32 = np.float32
_ZERO = f32(0.0)


def quat_mul(a, b):
    """``Quaternion::operator*`` (Hamilton product, OctoMap's operand order)."""
    au, ax, ay, az = a
    bu, bx, by, bz = b
    return (
        au * bu - ax * bx - ay * by - az * bz,
        ay * bz - by * az + au * bx + bu * ax,
        az * bx - bz * ax + au * by + bu * ay,
        ax * by - bx * ay + au * bz + bu * az,
    )


def quat_inv(q):
    """``Quaternion::inv`` (the conjugate, not normalised)."""
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalized(q):
    """``Quaternion::normalized``: float32 squares summed in double, float32 division."""
    n = 0.0
    for c in q:
        n += float(f32(c) * f32(c))
    length = f32(math.sqrt(n))
    if length > 0:
        return tuple(f32(c) / length for c in q)
    return tuple(f32(c) for c in q)


def quat_rotate(q, v):
    """``Quaternion::rotate``: ``(q * (0, v)) * q.inv()``, vector part."""
    t = quat_mul(q, (_ZERO, v[0], v[1], v[2]))
    r = quat_mul(t, quat_inv(q))
    return (r[1], r[2], r[3])


def quat_from_euler(roll: float, pitch: float, yaw: float):
    """``Quaternion(double roll, double pitch, double yaw)``: in double, stored as float32."""
    sr, sp, sy = math.sin(roll), math.sin(pitch), math.sin(yaw)
    cr, cp, cy = math.cos(roll), math.cos(pitch), math.cos(yaw)
    m = (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )
    u = f32(math.sqrt(max(0.0, 1 + m[0][0] + m[1][1] + m[2][2])) / 2.0)
    x = f32(math.sqrt(max(0.0, 1 + m[0][0] - m[1][1] - m[2][2])) / 2.0)
    y = f32(math.sqrt(max(0.0, 1 - m[0][0] + m[1][1] - m[2][2])) / 2.0)
    z = f32(math.sqrt(max(0.0, 1 - m[0][0] - m[1][1] + m[2][2])) / 2.0)
    x = abs(x) if (m[2][1] - m[1][2]) >= 0 else -abs(x)
    y = abs(y) if (m[0][2] - m[2][0]) >= 0 else -abs(y)
    z = abs(z) if (m[1][0] - m[0][1]) >= 0 else -abs(z)
    return (u, x, y, z)


class Pose6D:
    """``octomath::Pose6D``: float32 translation ``t`` and quaternion ``q = (u, x, y, z)``."""

    def __init__(self, t, q=(1.0, 0.0, 0.0, 0.0)):
        self.t = tuple(f32(c) for c in t)
        self.q = tuple(f32(c) for c in q)

    @classmethod
    def from_euler(cls, x, y, z, roll, pitch, yaw) -> Pose6D:
        """``Pose6D(float x, float y, float z, double roll, double pitch, double yaw)``."""
        return cls((x, y, z), quat_from_euler(float(roll), float(pitch), float(yaw)))

    def transform(self, v):
        """``Pose6D::transform``: rotate then translate (``v`` may hold arrays)."""
        r = quat_rotate(self.q, v)
        return (r[0] + self.t[0], r[1] + self.t[1], r[2] + self.t[2])

    def transform_points(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) float32 points through `transform`, as ``Pointcloud::transform``."""
        p = np.ascontiguousarray(points, dtype=np.float32)
        out = self.transform((p[:, 0], p[:, 1], p[:, 2]))
        return np.stack(out, axis=1).astype(np.float32, copy=False)

    def inv(self) -> Pose6D:
        """``Pose6D::inv``: normalised conjugate, translation rotated back."""
        q = quat_normalized(quat_inv(self.q))
        t = quat_rotate(q, (-self.t[0], -self.t[1], -self.t[2]))
        return Pose6D(t, q)

    def __mul__(self, other: Pose6D) -> Pose6D:
        """``Pose6D::operator*``: compose, normalising the rotation."""
        q = quat_mul(self.q, other.q)
        r = quat_rotate(self.q, other.t)
        t = (r[0] + self.t[0], r[1] + self.t[1], r[2] + self.t[2])
        return Pose6D(t, quat_normalized(q))

    def matrix(self) -> np.ndarray:
        """4x4 float64 matrix of the (normalised) pose, for everything that is not OctoMap."""
        from mapqual.core.base.transforms import make_pose

        u, x, y, z = (float(c) for c in self.q)
        return make_pose([float(c) for c in self.t], [x, y, z, u])

    def __repr__(self) -> str:
        return f"Pose6D(t={tuple(float(c) for c in self.t)}, q={tuple(float(c) for c in self.q)})"


def graph2tree_scan(pose: Pose6D, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map-frame points and sensor origin of one scan-graph node, exactly as ``graph2tree``.

    graph2tree computes ``o = pose.inv().transform(pose.trans())``, transforms every point
    with ``pose.transform`` and inserts the cloud from ``pose.transform(o)`` — the node's
    translation up to float32 round-off.
    """
    sensor = pose.inv().transform(pose.t)
    origin = np.array(pose.transform(sensor), dtype=np.float32)
    return pose.transform_points(points), origin
