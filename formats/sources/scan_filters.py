"""Scan selection and corruption shared by every scan source (thesis §3.1.1, §3.2.2, Table 3.2).

`ScanPipeline` applies, in this order, to each scan a source reads:

1. ``--every k``: keep one scan in k (counted over the scans read in the time window);
2. turning filter ``--max-yaw-rate``: drop a scan whose yaw rate since the previous scan
   (with a pose) exceeds the threshold (rad/s);
3. motion filter: keep a scan only if the sensor moved more than ``--min-translation`` (m)
   or turned more than ``--min-rotation`` (rad, rotation angle) since the last kept scan;
4. localisation noise ``--pose-noise-level 0|1|2`` (thesis Table 3.2): white Gaussian noise
   on the kept scan's mapping pose — position on each axis, orientation as a rotation about
   the fixed frame's z axis (yaw only, the reference code) or x, y and z (``--noise-axes
   rpy``) through the sensor origin — seeded, reproducible: the i-th kept scan always gets
   the i-th draw;
5. ``--transform FILE``: a rigid transform applied to the (noisy) pose and the points;
6. ``--recentre``: the source's `Recentring` (`mapqual.formats.clouds.georef`, attached by
   `open_scan_source`) subtracts its shift from the pose and the points; ``auto`` decides it
   on the first scan (float64 points: the shift is applied before the float32 cast).

Points are then moved into the fixed frame (float64 arithmetic, float32 result). Every drop
is recorded in the source's `IngestSummary` with its reason.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.scan import Scan
from mapqual.core.base.transforms import euler_to_quat, quat_to_matrix
from mapqual.formats.sources.base import DESKEW, STAMPS

NOISE_LEVELS = {0: (0.0, 0.0), 1: (0.005, 0.005), 2: (0.05, 0.01)}  # level -> (sigma m, sigma rad)

DROP_EVERY = "--every"
DROP_TURNING = "turning filter"
DROP_MOTION = "motion filter"
DROP_EMPTY = "empty"
DROP_NO_TRANSFORM = "no transform"
DROP_BAD_POSE = "pose not finite"
DROP_UNREADABLE = "unreadable"  # listed in the file's summary, never returned by the reader
POINTS_NO_RETURN = "no return"
NOTE_WINDOW = "outside --start/--end"


def outside_window_note(total: int, in_window: int, options) -> str | None:
    """The summary note for the scans a ``--start/--end`` window skipped (None without one)."""
    n = int(total) - int(in_window)
    if (options.start is None and options.end is None) or n <= 0:
        return None
    return f"{n} of {int(total)} scans lie outside --start/--end and were not read"


def validate_options(options) -> None:
    """ConfigError for impossible ingest parameters (names the option and the value)."""
    if int(options.every) < 1:
        raise ConfigError(f"--every must be >= 1; got {options.every!r}")
    if options.pose_noise_level not in NOISE_LEVELS:
        raise ConfigError(f"--pose-noise-level must be 0, 1 or 2; got {options.pose_noise_level!r}")
    for name in ("min_translation", "min_rotation", "max_pose_gap"):
        v = getattr(options, name)
        if not np.isfinite(v) or v < 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be a non-negative number; got {v!r}")
    if options.max_yaw_rate is not None and (
        not np.isfinite(options.max_yaw_rate) or options.max_yaw_rate <= 0
    ):
        raise ConfigError(f"--max-yaw-rate must be a positive number (rad/s); got {options.max_yaw_rate!r}")
    if getattr(options, "stamp", "header") not in STAMPS:
        raise ConfigError(
            "{parameter} must be one of " + ", ".join(STAMPS) + f"; got {options.stamp!r}", parameter="stamp"
        )
    if getattr(options, "deskew", "auto") not in DESKEW:
        raise ConfigError(
            "{parameter} must be one of " + ", ".join(DESKEW) + f"; got {options.deskew!r}",
            parameter="deskew",
        )
    if getattr(options, "point_time", None):
        from mapqual.formats.recordings.point_time import parse_point_time

        parse_point_time(options.point_time)
    if options.start is not None and options.end is not None and options.end < options.start:
        raise ConfigError(f"--end {options.end} is before --start {options.start}")


def _yaw(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


class ScanPipeline:
    """Selection, noise and alignment of one source's scans; fills ``summary``."""

    def __init__(self, options, summary, fixed_frame: str | None = None, recentring=None) -> None:
        validate_options(options)
        self.recentring = recentring  # a georef.Recentring, or None (coordinates as read)
        self.options = options
        self.summary = summary
        self.fixed_frame = fixed_frame or options.fixed_frame
        self.sigma_pos, self.sigma_rot = NOISE_LEVELS[options.pose_noise_level]
        self.rng = np.random.default_rng(options.seed)
        self.align = None
        if options.transform:
            from mapqual.formats.products.transform_file import read_transform

            self.align = read_transform(options.transform)
        self._count = 0
        self._prev: tuple[int, float] | None = None  # (stamp, yaw) of the previous scan with a pose
        self._last_kept: np.ndarray | None = None

    def read(self, n_points: int) -> None:
        """Count one scan read (``n_points`` including no-returns)."""
        self.summary.scans_read += 1
        self.summary.points_read += int(n_points)

    def drop(self, reason: str, n_points: int) -> None:
        self.summary.drop_scan(reason)
        self.summary.drop_points(reason, n_points)

    def take_every(self, n_points: int) -> bool:
        """Step 1; returns False (and records the drop) for the scans ``--every`` skips."""
        i = self._count
        self._count += 1
        if i % int(self.options.every):
            self.drop(DROP_EVERY, n_points)
            return False
        return True

    def accept_pose(self, stamp_ns: int, T: np.ndarray, n_points: int) -> bool:
        """Steps 2-3 on the true sensor pose ``T`` (fixed <- sensor)."""
        o = self.options
        yaw = _yaw(T)
        prev, self._prev = self._prev, (int(stamp_ns), yaw)
        if o.max_yaw_rate is not None and prev is not None and stamp_ns > prev[0]:
            dyaw = (yaw - prev[1] + np.pi) % (2 * np.pi) - np.pi
            if abs(dyaw) / ((stamp_ns - prev[0]) * 1e-9) > o.max_yaw_rate:
                self.drop(DROP_TURNING, n_points)
                return False
        if o.motion_filter and self._last_kept is not None:
            L = self._last_kept
            moved = float(np.linalg.norm(T[:3, 3] - L[:3, 3]))
            turned = _rotation_angle(L[:3, :3], T[:3, :3])
            if not (moved > o.min_translation or turned > o.min_rotation):
                self.drop(DROP_MOTION, n_points)
                return False
        self._last_kept = T
        return True

    def perturb(self, T: np.ndarray) -> np.ndarray:
        """Step 4: the noisy mapping pose (identity noise at level 0, no draw)."""
        if self.sigma_pos == 0 and self.sigma_rot == 0:
            return T
        dp = self.rng.normal(0.0, self.sigma_pos, 3)
        if self.options.noise_all_axes:
            r, p, y = self.rng.normal(0.0, self.sigma_rot, 3)
        else:
            r, p, y = 0.0, 0.0, float(self.rng.normal(0.0, self.sigma_rot))
        out = T.copy()
        out[:3, :3] = quat_to_matrix(euler_to_quat(r, p, y)) @ T[:3, :3]
        out[:3, 3] = T[:3, 3] + dp
        return out

    def finish(
        self,
        stamp_ns: int,
        T: np.ndarray,
        points: np.ndarray,
        points_in_fixed: bool = False,
        extra=None,
        inplace: bool = False,
    ) -> Scan:
        """Steps 4-5 and the move to the fixed frame. ``points`` are in the sensor frame
        (or already in the fixed frame through the true pose ``T`` when ``points_in_fixed``);
        ``inplace`` lets the caller's float32 array be overwritten (saves a copy)."""
        Tm = self.perturb(T)
        if self.align is not None:
            Tm = self.align @ Tm
        rc = self.recentring
        if rc is not None and rc.pending:  # --recentre auto: decided on the first scan's coordinates
            rc.decide_points(points, Tm if not points_in_fixed else Tm @ _inv(T), Tm[:3, 3])
        shifting = rc is not None and rc.shifting
        if shifting:
            Tm = rc.matrix() @ Tm
        M = Tm if not points_in_fixed else (Tm @ _inv(T) if Tm is not T else None)
        if M is None or points.shape[0] == 0:
            pts = np.asarray(points, dtype=np.float32)
        elif shifting and np.asarray(points).dtype == np.float64:  # survey coordinates: shift before float32
            p64 = np.asarray(points)
            pts = (p64 @ M[:3, :3].T + M[:3, 3]).astype(np.float32)
        else:
            pts = transform_points_f32(points, M, inplace=inplace)
        self.summary.scans_kept += 1
        self.summary.points_kept += int(pts.shape[0])
        return Scan(
            int(stamp_ns), Tm[:3, 3].copy(), rotation_to_quat(Tm), pts, self.fixed_frame, dict(extra or {})
        )


@njit(cache=True)
def _transform_kernel(p, M, out):
    for i in range(p.shape[0]):
        x = np.float64(p[i, 0])
        y = np.float64(p[i, 1])
        z = np.float64(p[i, 2])
        out[i, 0] = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
        out[i, 1] = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
        out[i, 2] = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]


def transform_points_f32(points: np.ndarray, M: np.ndarray, inplace: bool = False) -> np.ndarray:
    """``M`` (4x4) applied to (N, 3) float32 points in float64 arithmetic; float32 result
    (in place when ``inplace`` and the input is a writable contiguous float32 array)."""
    p = np.asarray(points)
    M = np.ascontiguousarray(M, dtype=np.float64)
    if p.dtype != np.float32 or not p.flags.c_contiguous:
        p = np.ascontiguousarray(p, dtype=np.float32)
    out = p if (inplace and p.flags.writeable) else np.empty_like(p)
    _transform_kernel(p, M, out)
    return out


def rotation_to_quat(T: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of the rotation block of a 4x4 (or 3x3) matrix;
    scalar arithmetic (the per-scan hot path), same convention as `core.transforms.matrix_to_quat`."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (tuple(float(v) for v in T[i, :3]) for i in range(3))
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    n = math.sqrt(sum(v * v for v in q))
    sign = 1.0 if q[3] >= 0 else -1.0
    return np.array([sign * v / n for v in q])


def _inv(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti
