"""The inputs every metric of one `mapqual.core.quality.metrics.compute_metrics` call
shares: the flattened cuboids, the `Screen` pass, the observed mask, the thresholds and the
keyword parameters (`MetricInputs`), and the passes several metrics read (the counts and
nearest distances within d_r: COV, ACC, F-score, AHD; DKL: DKL, AHD+DKL), each computed
once per call on first use.

Heavy kernels (numba) are imported inside the functions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mapqual.core.quality.registry import SATURATION, cuboid_diagonal

if TYPE_CHECKING:  # pragma: no cover
    from mapqual.core.quality.metric_kernels import Screen


def _within(d_vox2: float) -> bool:
    """True when ``d_r`` registers only a voxel on itself (``d_r < res``)."""
    return d_vox2 * (1.0 + 1e-9) < 1.0


def surface_counts(g2, r2, scr: Screen, i: int, p: float, n: int, vox2, want_dist: bool):
    """(cnt_sp, cnt_ps, d_sp, d_ps) at threshold ``p`` (column ``i`` of the screen): from the
    confusion counts when every ``d_r < res`` and no distances are needed, else searched."""
    from mapqual.core.quality.metric_kernels import nearest_counts

    if not want_dist and all(_within(v) for v in vox2):
        tp = np.repeat(scr.tp[:, i : i + 1], len(vox2), axis=1)
        z = np.zeros(len(g2))
        return tp, tp, z, z
    return nearest_counts(g2, r2, p, n, vox2, want_dist)


def ahd_from(d_ps, n_rec, d_sp, n_gt, obs, n, res):
    """AHD from the summed nearest distances; the diagonal where undefined or unobserved."""
    ok = (n_rec > 0) & (n_gt > 0) & obs
    val = np.maximum(d_ps / np.maximum(n_rec, 1), d_sp / np.maximum(n_gt, 1)) * float(res)
    return np.where(ok, val, cuboid_diagonal(n, res))


def dkl_unknown(g2: np.ndarray) -> np.ndarray:
    """DKL of an all-unknown (0.5) cuboid against each flattened reference."""
    from mapqual.core.quality.metric_kernels import dkl_sums

    return dkl_sums(g2, np.full(g2.shape, 0.5, np.float32), SATURATION)


def dkl_observed(g2, scr: Screen, obs) -> np.ndarray:
    """The screen's DKL, with the all-0.5 worst case where a cuboid is not observed."""
    val = scr.dkl
    if not obs.all():
        val[~obs] = dkl_unknown(g2[~obs])
    return val


@dataclass
class MetricInputs:
    """What the metrics of one `compute_metrics` call read: the flattened cuboids
    ``g2``/``r2`` (K, n³), the `Screen` (counts at each p̂, DKL when asked), the observed
    mask, the thresholds, the keyword parameters (``wd_reg``, ``uwd_reg_m``, ``wd_state``,
    ``wd_chain``, ``wd_accelerate``) and the shared passes, each computed once on first use."""

    g2: np.ndarray
    r2: np.ndarray
    n: int
    res: float
    scr: Screen
    obs: np.ndarray
    ps: tuple[float, ...]
    ds: tuple[float, ...]
    distances: bool = False  # the surface pass also sums the nearest distances (AHD)
    params: Mapping = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def N(self) -> int:
        return self.n**3

    def surface(self, i: int):
        """(cnt_sp, cnt_ps, d_sp, d_ps) at p̂ ``ps[i]``, over every d_r (`surface_counts`)."""
        key = ("surface", i)
        if key not in self._cache:
            vox2 = [(d / float(self.res)) ** 2 for d in self.ds]
            self._cache[key] = surface_counts(
                self.g2, self.r2, self.scr, i, self.ps[i], self.n, vox2, self.distances
            )
        return self._cache[key]

    def cov_acc(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """COV and ACC at ``ps[i]``, ``ds[j]`` (0 where undefined or unobserved)."""
        k_cov, k_acc, _, _ = self.surface(i)
        n_gt, n_rec = self.scr.n_gt, self.scr.n_rec[:, i]
        cov = np.where((n_gt > 0) & self.obs, k_cov[:, j] / np.maximum(n_gt, 1), 0.0)
        acc = np.where((n_rec > 0) & self.obs, k_acc[:, j] / np.maximum(n_rec, 1), 0.0)
        return cov, acc

    def ahd(self, i: int) -> np.ndarray:
        key = ("ahd", i)
        if key not in self._cache:
            _, _, d_sp, d_ps = self.surface(i)
            self._cache[key] = ahd_from(
                d_ps, self.scr.n_rec[:, i], d_sp, self.scr.n_gt, self.obs, self.n, self.res
            )
        return self._cache[key]

    def dkl(self) -> np.ndarray:
        if "dkl" not in self._cache:
            self._cache["dkl"] = dkl_observed(self.g2, self.scr, self.obs)
        return self._cache["dkl"]
