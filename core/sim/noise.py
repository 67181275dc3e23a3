"""Simulated noise: the lidar range mixture (thesis Table 3.1) and localisation noise (Table 3.2).

Range noise, per point with perfect range ``r0`` and sensor minimum range ``r_min``:

* 96 %:   ``r = r0 + N(0, 0.008²)``
* 3.9 %:  ``r = r0 - |N(0, (0.01·r0)²)|``   (short returns, growing with range)
* 0.1 %:  ``r ~ U(r_min, r0 + 0.03)``       (spurious returns anywhere on the ray)
* afterwards points with ``r <= r_min`` are dropped (NaN).

Localisation noise (thesis §3.2.1, Table 3.2): white Gaussian per scan on the mapping pose, position σ on
each axis and orientation σ on yaw (default, as the reference code) or on roll, pitch, yaw.
All draws come from a caller-supplied ``numpy.random.Generator`` in a fixed order, so a
seed reproduces the noise exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapqual.core.base.errors import SimulationError
from mapqual.core.base.transforms import euler_to_quat, quat_to_matrix

# level -> (sigma position m, sigma orientation rad)
POSE_NOISE_LEVELS: dict[int, tuple[float, float]] = {0: (0.0, 0.0), 1: (0.005, 0.005), 2: (0.05, 0.01)}


@dataclass(frozen=True)
class RangeNoise:
    """Mixture weights and spreads of thesis Table 3.1 (override to experiment)."""

    p_gauss: float = 0.96
    sigma: float = 0.008
    p_short: float = 0.039
    short_rel_sigma: float = 0.01
    p_uniform: float = 0.001
    uniform_extra: float = 0.03

    def __post_init__(self) -> None:
        ps = (self.p_gauss, self.p_short, self.p_uniform)
        if any(p < 0 for p in ps) or not np.isclose(sum(ps), 1.0):
            raise SimulationError(f"range-noise mixture weights must be >= 0 and sum to 1; got {ps}")
        if self.sigma < 0 or self.short_rel_sigma < 0 or self.uniform_extra < 0:
            raise SimulationError("range-noise spreads must be non-negative")


def apply_range_noise(
    r0: np.ndarray, r_min: float, rng: np.random.Generator, model: RangeNoise = RangeNoise()
) -> np.ndarray:
    """Noisy ranges (float64) for perfect ranges ``r0``; NaN where ``r <= r_min`` (dropped).

    Non-finite inputs (no return) stay NaN and consume their random draws too, so the noise
    of one ray does not depend on which other rays returned.
    """
    r0 = np.asarray(r0, dtype=np.float64)
    shape = r0.shape
    r0 = r0.reshape(-1)
    n = r0.size
    u = rng.random(n)
    g = rng.standard_normal(n)
    v = rng.random(n)
    r = np.full(n, np.nan)
    ok = np.isfinite(r0)
    gauss = ok & (u < model.p_gauss)
    short = ok & (u >= model.p_gauss) & (u < model.p_gauss + model.p_short)
    unif = ok & ~gauss & ~short
    r[gauss] = r0[gauss] + model.sigma * g[gauss]
    r[short] = r0[short] - np.abs(model.short_rel_sigma * r0[short] * g[short])
    lo, hi = r_min, r0[unif] + model.uniform_extra
    r[unif] = lo + (hi - lo) * v[unif]
    with np.errstate(invalid="ignore"):
        r[r <= r_min] = np.nan
    return r.reshape(shape)


def pose_noise_sigmas(level: int) -> tuple[float, float]:
    """(σ position, σ orientation) of a localisation noise level (0, 1, 2)."""
    if isinstance(level, bool) or level not in POSE_NOISE_LEVELS:
        raise SimulationError(f"--pose-noise-level must be one of {sorted(POSE_NOISE_LEVELS)}; got {level!r}")
    return POSE_NOISE_LEVELS[level]


def perturb_pose(T: np.ndarray, level: int, rng: np.random.Generator, all_axes: bool = False) -> np.ndarray:
    """A copy of the 4x4 pose ``T`` with white Gaussian noise of ``level`` (always 6 draws).

    Position: ``N(0, σp²)`` on x, y and z. Orientation: ``R · R(δroll, δpitch, δyaw)`` with
    ``δyaw ~ N(0, σo²)`` and, only when ``all_axes``, ``δroll, δpitch ~ N(0, σo²)``.
    """
    sp, so = pose_noise_sigmas(level)
    d = rng.standard_normal(6)
    out = np.array(T, dtype=np.float64, copy=True)
    if sp == 0 and so == 0:
        return out
    out[:3, 3] += sp * d[:3]
    roll, pitch = (so * d[3], so * d[4]) if all_axes else (0.0, 0.0)
    out[:3, :3] = out[:3, :3] @ quat_to_matrix(euler_to_quat(roll, pitch, so * d[5]))
    return out
