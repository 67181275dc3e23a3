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

from mapqual.core.base.errors import ReferenceError_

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
        raise ReferenceError_(
            f"{what} control points: rows {np.flatnonzero(bad).tolist()} are not finite (NaN or inf)"
        )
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
        raise ReferenceError_(
            f"source and destination control points differ in number: {len(src)} vs {len(dst)}"
        )
    if src.shape[0] < MIN_PAIRS:
        raise ReferenceError_(
            f"need at least {MIN_PAIRS} control-point pairs for a rigid transform; got {src.shape[0]}"
        )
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


_UNIT_HINTS = (
    (1000.0, "mm vs m"),
    (100.0, "cm vs m"),
    (3.28084, "ft vs m"),
    (0.3048, "m vs ft"),
    (0.01, "m vs cm"),
    (0.001, "m vs mm"),
)


def _check_units(src: np.ndarray, dst: np.ndarray) -> None:
    """A rigid transform keeps distances: refuse point sets whose spreads (RMS distance to
    the centroid) differ by more than 25 % — different units, not a rigid motion."""
    s = float(np.sqrt(np.mean(np.sum((src - src.mean(0)) ** 2, axis=1))))
    d = float(np.sqrt(np.mean(np.sum((dst - dst.mean(0)) ** 2, axis=1))))
    if s <= 0 or d <= 0:
        return  # degenerate sets are refused by the spread check
    ratio = d / s
    if 0.8 <= ratio <= 1.25:
        return
    hint = min(_UNIT_HINTS, key=lambda h: abs(np.log(ratio / h[0])))
    guess = f"; {hint[1]}?" if abs(np.log(ratio / hint[0])) < np.log(1.05) else ""
    raise ReferenceError_(
        f"the destination points spread {ratio:.4g}x as far as the source points; a rigid transform "
        f"keeps distances: different units{guess} (convert one side first)"
    )


def align_control_points(names, src, dst) -> Alignment:
    """`estimate_rigid_transform` with the pairs' names kept for reporting; point sets in
    different units (spreads differing by > 25 %) are refused."""
    T, res, rms = estimate_rigid_transform(src, dst)  # checks shapes, finiteness, spread first
    _check_units(np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64))
    return Alignment(T, res, rms, [str(n) for n in names])
