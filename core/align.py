"""Rigid alignment from control-point pairs (thesis §3.2.2): Kabsch / Umeyama without scale.

The thesis measured the robot at 6 places with the total station and estimated the
transform from the robot's (RTK-GPS) frame to the total-station frame from those pairs.
`estimate_rigid_transform(src, dst)` returns ``T`` with ``dst ≈ R·src + t`` minimising the
sum of squared distances, ``det R = +1`` (a reflection is never returned), the residual
distance of each pair and their RMS.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapqual.core.errors import ReferenceError_

MIN_PAIRS = 3
_COLLINEAR_RTOL = 1e-9  # second singular value / first below this: points on a line


@dataclass
class Alignment:
    """Result of `align_control_points`: transform, residuals per pair, RMS, names."""

    transform: np.ndarray  # 4x4, src -> dst
    residuals: np.ndarray  # (N,) metres, |T·src - dst|
    rms: float
    names: list[str]

    def as_dict(self) -> dict:
        return {
            "transform": self.transform.tolist(),
            "rms": self.rms,
            "residuals": {n: float(r) for n, r in zip(self.names, self.residuals)},
        }


def _check_points(a: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ReferenceError_(f"{what} control points must have shape (N, 3); got {a.shape!r}")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise ReferenceError_(f"{what} control points: rows {np.flatnonzero(bad).tolist()} are not finite (NaN or inf)")
    return a


def _check_spread(a: np.ndarray, what: str) -> None:
    centred = a - a.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    scale = max(s[0], np.abs(a).max(), 1.0)
    if s[0] <= 1e-12 * scale:
        raise ReferenceError_(f"{what} control points all coincide; need >= {MIN_PAIRS} non-collinear points")
    if s[1] <= _COLLINEAR_RTOL * s[0]:
        raise ReferenceError_(
            f"{what} control points are collinear (singular values {s.tolist()}); the rotation about "
            f"their line is undetermined: need >= {MIN_PAIRS} non-collinear points"
        )


def estimate_rigid_transform(src, dst) -> tuple[np.ndarray, np.ndarray, float]:
    """``(T, residuals, rms)``: the rigid transform (no scale, no reflection) mapping src onto dst."""
    src = _check_points(src, "source")
    dst = _check_points(dst, "destination")
    if src.shape != dst.shape:
        raise ReferenceError_(f"source and destination control points differ in number: {len(src)} vs {len(dst)}")
    if src.shape[0] < MIN_PAIRS:
        raise ReferenceError_(f"need at least {MIN_PAIRS} control-point pairs for a rigid transform; got {src.shape[0]}")
    _check_spread(src, "source")
    _check_spread(dst, "destination")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    H = (src - mu_s).T @ (dst - mu_d)  # 3x3 cross-covariance
    U, _, Vt = np.linalg.svd(H)
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = mu_d - R @ mu_s
    residuals = np.linalg.norm(src @ R.T + T[:3, 3] - dst, axis=1)
    rms = float(np.sqrt(np.mean(residuals**2)))
    return T, residuals, rms


def align_control_points(names, src, dst) -> Alignment:
    """`estimate_rigid_transform` with the pairs' names kept for reporting."""
    T, res, rms = estimate_rigid_transform(src, dst)
    return Alignment(T, res, rms, [str(n) for n in names])
