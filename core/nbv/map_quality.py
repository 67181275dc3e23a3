"""Global map quality Q during exploration (thesis eq. 6.5), cheap enough to log every goal.

Cuboids are the ``RES`` cells of a fixed box (aligned with the statistics grid G, z tiling
from ``z_offset``); ``C_gt`` comes from a binary reference grid, ``C_rec`` from the
current log-odds map over the same voxels. Per cuboid (thesis §4.2.1):

* ``U_occ`` — the reference has at least one occupied voxel in it; else ``U_empty``;
* observed — some map voxel has ``p ≤ 0.4`` or ``p ≥ 0.6``; unobserved cuboids get the
  worst-case values (COV 0, L1 ``0.5·N``, AHD the cuboid diagonal);
* ``COV`` = fraction of reference voxels within ``d_r`` of a map voxel with ``p > p̂``
  (searched inside the cuboid; with the default ``d_r = 0.05 < res`` that is the same
  voxel); ``L1 = Σ p`` with unknown voxels counting 0.5; optional ``AHD`` (the max of the
  two mean nearest distances, searched inside the cuboid, diagonal when either set is empty).

``Q`` = mean over all cuboids of ``COV`` (``U_occ``) and ``1 − L1/N`` (``U_empty``): the
normalisation of eq. 6.5 with the fixed bounds COV ∈ [0, 1], L1 ∈ [0, N], so that runs,
policies and worlds compare. ``metric="ahd"`` uses ``1 − AHD/(RES·√3)`` for ``U_occ``
instead (the thesis' own recommendation). The reduction is one numba pass over the box
(about 25 M voxels for a 60 × 60 × 6 m box at 0.1 m), so it can run after every goal.

COV and L1 are reduced here in one fused pass over the box (the general eval-metrics path
extracts every cuboid first); the optional AHD goes through `mapqual.core.quality.metrics.ahd`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import EllipsisType

import numpy as np
from numba import njit, prange

from mapqual.core.base.errors import ConfigError, MetricsError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.quality.registry import METRICS

Q_METRICS = ("cov", "ahd")
LOGIT_04 = np.float32(math.log(0.4 / 0.6))
LOGIT_06 = np.float32(math.log(0.6 / 0.4))


@njit(cache=True, parallel=True)
def _reduce(rec, gt, n, occ_thr, lo_thr, hi_thr, psum, hits, gtc, observed, nrec):
    NX, NY, NZ = psum.shape
    for c in prange(NX * NY * NZ):
        ci = c // (NY * NZ)
        cj = (c // NZ) % NY
        ck = c % NZ
        s = 0.0
        h = 0
        g = 0
        r = 0
        obs = False
        for a in range(ci * n, ci * n + n):
            for b in range(cj * n, cj * n + n):
                for d in range(ck * n, ck * n + n):
                    v = rec[a, b, d]
                    t = gt[a, b, d]
                    if t:
                        g += 1
                    if v != v:
                        s += 0.5
                        continue
                    s += 1.0 / (1.0 + math.exp(-v))
                    if v <= lo_thr or v >= hi_thr:
                        obs = True
                    if v > occ_thr:
                        r += 1
                        if t:
                            h += 1
        psum[ci, cj, ck] = s
        hits[ci, cj, ck] = h
        gtc[ci, cj, ck] = g
        nrec[ci, cj, ck] = r
        observed[ci, cj, ck] = obs


@dataclass
class QualityResult:
    Q: float
    Q_occ: float  # mean normalised occupied-set term
    Q_empty: float
    n_occ: int
    n_empty: int
    observed: int  # observed cuboids
    metric: str

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class MapQuality:
    """Q of a map against a reference over a fixed cuboid box (see the module docstring).

    ``box_cells`` = ``(ix0, iy0, iz0, ix1, iy1, iz1)`` global cuboid indices, half-open.
    `voxel_lo` (keys) and `voxel_shape` give the voxel box a map view must cover.
    """

    def __init__(
        self,
        reference: VoxelGrid,
        box_cells,
        cuboid: float = 1.0,
        z_offset: float = 0.0,
        p_hat: float = 0.8,
        d_r: float = 0.05,
        metric: str = "cov",
    ) -> None:
        if metric not in Q_METRICS:
            raise ConfigError(f"--q-metric {metric!r}; expected one of {Q_METRICS}")
        res = reference.res
        n = cuboid / res
        if abs(n - round(n)) > 1e-6 or round(n) < 2:
            raise ConfigError(f"--cuboid {cuboid} m must be an integer multiple (>= 2) of --res {res} m")
        zo = z_offset / res
        if abs(zo - round(zo)) > 1e-6:
            raise ConfigError(f"--z-offset {z_offset} m must be a multiple of --res {res} m")
        if not 0.0 < p_hat < 1.0 or not (math.isfinite(d_r) and d_r >= 0):
            raise ConfigError(f"need 0 < p_hat < 1 and d_r >= 0; got p_hat={p_hat!r}, d_r={d_r!r}")
        self.n = int(round(n))
        self.res, self.cuboid, self.z_offset = res, float(cuboid), float(z_offset)
        self.p_hat, self.d_r, self.metric = float(p_hat), float(d_r), metric
        b = np.asarray(box_cells, dtype=np.int64).reshape(6)
        if np.any(b[3:] <= b[:3]):
            raise ConfigError(f"empty cuboid box {b.tolist()}")
        self.box_cells = b
        self.shape_cells = tuple(int(s) for s in b[3:] - b[:3])
        vox_lo = b[:3] * self.n
        vox_lo[2] += int(round(zo))
        self.voxel_lo = vox_lo + KEY_OFFSET
        self.voxel_shape = tuple(s * self.n for s in self.shape_cells)
        if reference.res != res:
            raise MetricsError(f"reference res {reference.res} differs from the map res {res}")
        self.gt = _dense_binary(reference, self.voxel_lo, self.voxel_shape)
        self._offsets = _ball_offsets(self.d_r, res)
        self.last_cuboids: dict | None = None

    def cuboid_table(self, rec: np.ndarray) -> dict[str, np.ndarray]:
        """Per-cuboid arrays (NX, NY, NZ): psum, hits, gt count, rec count, observed, cov, l1, ahd."""
        rec = np.ascontiguousarray(rec, dtype=np.float32)
        if rec.shape != self.voxel_shape:
            raise MetricsError(f"map view has shape {rec.shape}; the quality box needs {self.voxel_shape}")
        shp = self.shape_cells
        psum, hits = np.zeros(shp), np.zeros(shp, np.int64)
        gtc, nrec = np.zeros(shp, np.int64), np.zeros(shp, np.int64)
        observed = np.zeros(shp, bool)
        occ_thr = np.float32(math.log(self.p_hat / (1 - self.p_hat)))
        _reduce(rec, self.gt, self.n, occ_thr, LOGIT_04, LOGIT_06, psum, hits, gtc, observed, nrec)
        if len(self._offsets) > 1:
            hits = self._hits_dilated(rec > occ_thr)
        occ = gtc > 0
        worst = {m: METRICS[m].worst(self.n, self.res) for m in ("cov", "l1")}  # unobserved (the registry)
        cov = np.where(occ & observed, hits / np.maximum(gtc, 1), worst["cov"])
        l1 = np.where(observed, psum, worst["l1"])
        out = {
            "psum": psum,
            "hits": hits,
            "n_gt": gtc,
            "n_rec": nrec,
            "observed": observed,
            "occ": occ,
            "cov": cov,
            "l1": l1,
        }
        if self.metric == "ahd":
            out["ahd"] = self._ahd(rec, occ & observed & (nrec > 0))
        return out

    def evaluate(self, rec: np.ndarray) -> QualityResult:
        t = self.cuboid_table(rec)
        self.last_cuboids = t
        N = self.n**3
        occ = t["occ"]
        if self.metric == "ahd":
            term_occ = np.clip(1.0 - t["ahd"] / (self.cuboid * math.sqrt(3.0)), 0.0, 1.0)
        else:
            term_occ = t["cov"]
        term_empty = 1.0 - t["l1"] / N
        q_occ = term_occ[occ]
        q_emp = term_empty[~occ]
        total = q_occ.sum() + q_emp.sum()
        count = q_occ.size + q_emp.size
        return QualityResult(
            float(total / count),
            float(q_occ.mean()) if q_occ.size else math.nan,
            float(q_emp.mean()) if q_emp.size else math.nan,
            int(q_occ.size),
            int(q_emp.size),
            int(t["observed"].sum()),
            self.metric,
        )

    # ------------------------------------------------------------------ d_r >= res, AHD
    def _blocks(self, a: np.ndarray) -> np.ndarray:
        NX, NY, NZ = self.shape_cells
        n = self.n
        return a.reshape(NX, n, NY, n, NZ, n).transpose(0, 2, 4, 1, 3, 5)

    def _hits_dilated(self, rec_occ: np.ndarray) -> np.ndarray:
        """Reference voxels with a map-occupied voxel within d_r, inside the cuboid."""
        R = self._blocks(rec_occ)
        near = np.zeros_like(R)
        n = self.n
        src: tuple[slice | EllipsisType, ...]
        dst: tuple[slice | EllipsisType, ...]
        for o in self._offsets:
            src = (Ellipsis, *[slice(max(0, -d), n - max(0, d)) for d in o])
            dst = (Ellipsis, *[slice(max(0, d), n - max(0, -d)) for d in o])
            near[dst] |= R[src]
        return (near & self._blocks(self.gt)).sum(axis=(3, 4, 5))

    def _ahd(self, rec: np.ndarray, where: np.ndarray) -> np.ndarray:
        """AHD of the cuboids in ``where`` through eval-metrics (`mapqual.core.quality.metrics.ahd`);
        diagonal elsewhere."""
        from mapqual.core.quality.metrics import ahd

        out = np.full(self.shape_cells, self.cuboid * math.sqrt(3.0))
        idx = np.argwhere(where)
        if len(idx):
            sel = tuple(idx.T)
            with np.errstate(over="ignore"):
                p = np.where(
                    np.isnan(rec), np.float32(0.5), 1.0 / (1.0 + np.exp(-rec.astype(np.float64)))
                ).astype(np.float32)
            out[sel] = ahd(
                self._blocks(self.gt)[sel].astype(np.float32),
                self._blocks(p)[sel],
                self.res,
                self.p_hat,
                observed=True,
            )
        return out


def _ball_offsets(d_r: float, res: float) -> np.ndarray:
    k = int(math.floor(d_r / res + 1e-9))
    r = np.arange(-k, k + 1)
    o = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    return o[np.linalg.norm(o * res, axis=1) <= d_r + 1e-12]


def _dense_binary(ref: VoxelGrid, lo_key: np.ndarray, shape) -> np.ndarray:
    """The reference's occupied voxels over keys [lo, lo + shape) (outside the reference: empty)."""
    out = np.zeros(shape, bool)
    a0 = np.maximum(lo_key, ref.origin_key)
    a1 = np.minimum(lo_key + np.array(shape), ref.origin_key + np.array(ref.shape))
    if np.all(a1 > a0):
        src = tuple(slice(int(a - o), int(b - o)) for a, b, o in zip(a0, a1, ref.origin_key))
        dst = tuple(slice(int(a - o), int(b - o)) for a, b, o in zip(a0, a1, lo_key))
        v = ref.values[src]
        with np.errstate(invalid="ignore"):
            out[dst] = v > 0.5
    return out
