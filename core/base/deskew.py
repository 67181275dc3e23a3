"""Motion compensation (deskewing) of one lidar sweep from per-point times and sensor poses.

A spinning lidar measures its points one column after the other while it moves: a sweep of
0.1 s taken at 1.5 m/s smears every surface by up to 15 cm. Given the sensor pose at a few
*knot* times spanning the sweep (``T_fixed_sensor``, from TF, odometry or a trajectory), each
point is moved by the pose interpolated at its own time — linear in translation, slerp in
rotation (shortest arc), between the two knots around it — and expressed in the sensor
frame at the sweep's reference time (its header stamp):

    p_ref = T_ref^-1 · T(t_i) · p_i

The points of a sweep then agree with one pose, as the occupancy mapper (one sensor origin
per scan, thesis §3.1.1) and every later step expect. Knots closer than the pose source's
own samples make the result the exact per-point interpolation of that source wherever the
source is linear between its samples (constant velocity and turn rate); the ingest step uses
`KNOT_SPACING_NS`.
"""

from __future__ import annotations

import numpy as np

KNOT_SPACING_NS = 2_000_000  # pose look-ups every 2 ms of a sweep (51 for a 10 Hz sweep)
MIN_TRANSLATION = 0.01  # m: below this (and MIN_ROTATION) the sensor "did not move" in a sweep
MIN_ROTATION = float(np.radians(0.1))  # rad


def knot_times(t_min_ns: int, t_max_ns: int, spacing_ns: int = KNOT_SPACING_NS) -> np.ndarray:
    """Evenly spaced int64 times from ``t_min_ns`` to ``t_max_ns`` (both included), at most
    ``spacing_ns`` apart; two knots at least (one when the span is zero)."""
    lo, hi = int(t_min_ns), int(t_max_ns)
    if hi <= lo:
        return np.array([lo], dtype=np.int64)
    n = max(2, -(-(hi - lo) // int(spacing_ns)) + 1)
    out = np.rint(np.linspace(lo, hi, n)).astype(np.int64)
    out[0], out[-1] = lo, hi
    return out


def _quats(R: np.ndarray) -> np.ndarray:
    """(M, 4) unit quaternions (x, y, z, w) of (M, 3, 3) rotations, signs made continuous."""
    from mapqual.core.base.transforms import matrix_to_quat

    q = np.array([matrix_to_quat(r) for r in R]).reshape(-1, 4)
    for k in range(1, len(q)):  # the shortest arc between neighbours
        if float(q[k] @ q[k - 1]) < 0.0:
            q[k] = -q[k]
    return q


def sweep_motion(knot_poses: np.ndarray) -> tuple[float, float]:
    """``(translation m, rotation rad)``: how far the sensor got from its first knot pose,
    the largest over the knots (4x4 poses, shape (M, 4, 4))."""
    T = np.asarray(knot_poses, dtype=np.float64)
    if len(T) < 2:
        return 0.0, 0.0
    moved = float(np.max(np.linalg.norm(T[1:, :3, 3] - T[0, :3, 3], axis=1)))
    c = (np.einsum("ij,kij->k", T[0, :3, :3], T[1:, :3, :3]) - 1.0) / 2.0  # trace(R0^T Rk)
    turned = float(np.max(np.arccos(np.clip(c, -1.0, 1.0))))
    return moved, turned


def moves(knot_poses: np.ndarray) -> bool:
    """True when the sensor moved more than `MIN_TRANSLATION` or turned more than `MIN_ROTATION`."""
    moved, turned = sweep_motion(knot_poses)
    return moved > MIN_TRANSLATION or turned > MIN_ROTATION


def interpolate_poses(knot_ns: np.ndarray, knot_poses: np.ndarray, times_ns: np.ndarray):
    """Poses at ``times_ns`` from poses at sorted ``knot_ns``: ``(translations (N, 3), quats (N, 4))``.

    Linear in translation and slerp (shortest arc) in rotation between the two knots around
    each time; times outside the knots take the nearest knot (no extrapolation).
    """
    kt = np.asarray(knot_ns, dtype=np.int64)
    T = np.asarray(knot_poses, dtype=np.float64).reshape(-1, 4, 4)
    t = np.asarray(times_ns, dtype=np.int64).reshape(-1)
    p, q = T[:, :3, 3], _quats(T[:, :3, :3])
    if len(kt) == 1:
        return np.broadcast_to(p[0], (len(t), 3)).copy(), np.broadcast_to(q[0], (len(t), 4)).copy()
    i = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    t0, t1 = kt[i], kt[i + 1]
    a = np.clip((t - t0) / np.maximum(t1 - t0, 1).astype(np.float64), 0.0, 1.0)[:, None]
    trans = (1.0 - a) * p[i] + a * p[i + 1]
    q0, q1 = q[i], q[i + 1]
    d = np.clip(np.sum(q0 * q1, axis=1), -1.0, 1.0)[:, None]  # >= 0 after _quats
    theta = np.arccos(d)
    s = np.sin(theta)
    near = s[:, 0] < 1e-9
    k0 = np.where(near[:, None], 1.0 - a, np.sin((1.0 - a) * theta) / np.where(near[:, None], 1.0, s))
    k1 = np.where(near[:, None], a, np.sin(a * theta) / np.where(near[:, None], 1.0, s))
    quats = k0 * q0 + k1 * q1
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    return trans, quats


def rotate(quats: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (N, 3) by unit quaternions (N, 4) (x, y, z, w), row by row."""
    u, w = quats[:, :3], quats[:, 3:4]
    c = 2.0 * np.cross(u, v)
    return v + w * c + np.cross(u, c)


def deskew_points(
    points: np.ndarray,
    times_ns: np.ndarray,
    knot_ns: np.ndarray,
    knot_poses: np.ndarray,
    ref_pose: np.ndarray,
) -> tuple[np.ndarray, float]:
    """``(points in the sensor frame at the reference pose (N, 3) float32, largest correction m)``.

    points: (N, 3) in the sensor frame at each point's own time ``times_ns`` (int64 ns);
    knot_ns / knot_poses: sorted times and 4x4 ``T_fixed_sensor`` poses spanning the sweep;
    ref_pose: 4x4 pose the result is expressed in (the pose at the header stamp). The
    correction is how far a point moved compared with placing it by ``ref_pose`` alone.
    """
    from mapqual.core.base.transforms import invert_pose

    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] == 0:
        return np.empty((0, 3), np.float32), 0.0
    inv = invert_pose(np.asarray(ref_pose, dtype=np.float64))
    rel = np.einsum("ij,kjl->kil", inv, np.asarray(knot_poses, dtype=np.float64).reshape(-1, 4, 4))
    trans, quats = interpolate_poses(knot_ns, rel, times_ns)
    out = rotate(quats, P) + trans
    correction = float(np.sqrt(np.max(np.sum((out - P) ** 2, axis=1))))
    return out.astype(np.float32), correction
