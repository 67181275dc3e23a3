"""Global map quality Q during exploration (thesis eq. 6.5), cheap enough to log every goal.

Cuboids are the ``RES`` cells of a fixed box (x, y aligned with the statistics grid G; the
z tiling starts at ``z_offset``, by default one map voxel above the ground so that
bare-ground cuboids are left out, as eval-metrics' reproduction does: `quality_cells`);
``C_gt`` comes from a binary reference grid, ``C_rec`` from the current log-odds map over
the same voxels. Per cuboid (thesis §4.2.1, Algorithm 1):

* ``U_occ`` — the **reference** has at least one occupied voxel in it; else ``U_empty``
  (fixed by the reference: the map never moves a cuboid between the sets);
* observed — some map voxel has ``p ≤ 0.4`` or ``p ≥ 0.6``; unobserved cuboids get
  Algorithm 1's ``maxMetrics``, the worst case of each metric (COV 0, L1 ``0.5·N``, AHD
  the cuboid diagonal): they stay in Q, at the bottom of its scale;
* ``COV`` = fraction of reference voxels within ``d_r`` of a map voxel with ``p > p̂``
  (searched inside the cuboid; with the default ``d_r = 0.05 < res`` that is the same
  voxel); ``L1 = Σ p`` with unknown voxels counting 0.5; optional ``AHD`` (the max of the
  two mean nearest distances, searched inside the cuboid, diagonal when either set is empty).

The occupied-set score is ``s = COV`` (or ``1 − AHD/(RES·√3)`` with ``metric="ahd"``, the
thesis' own recommendation), the empty-set value ``l = L1/N`` (the cuboid's mean voxel
probability). Q (eq. 6.5) is the mean over ``U_occ ∪ U_empty`` of the normalised terms
``(s − min s)/(max s − min s)`` and ``1 − (l − min l)/(max l − min l)``, with two choices
of the bounds (``q_norm``):

* ``fixed`` — ``s`` in [0, 1], ``l`` in [``clamp_min``, 0.5] (OctoMap's lower clamp: the
  best an observed empty cuboid can reach; 0.5: unknown), each cuboid's term clipped to
  [0, 1]: a map equal to the reference clamped to OctoMap's limits has Q = 1, an unknown
  map Q = 0, and runs of different studies compare. `MapQuality.evaluate` computes it.
* ``thesis`` — min and max of each term over all cuboids of all the runs and steps that are
  compared (one study; one run for ``explore``): `q_bounds` pools the per-step minima and
  maxima that `term_columns` logs, `normalise_table` applies them (eq. 6.5 is linear in
  each cuboid's value, so the logged means suffice). A term whose values never vary
  (max = min) falls back to its fixed bounds.

``Q_observed`` is the same mean over the observed cuboids only (NaN before any), beside
the observed fraction. The reduction is one numba pass over the box (about 25 M voxels
for a 60 × 60 × 6 m box at 0.1 m), so it can run after every goal; the optional AHD goes
through `mapqual.core.quality.metrics.ahd`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import EllipsisType

import numpy as np
from numba import njit, prange

from mapqual.core.base.errors import ConfigError, MetricsError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.quality.registry import worst_case

Q_METRICS = ("cov", "ahd")
Q_NORMS = ("thesis", "fixed")
OCTOMAP_CLAMP_MIN = 0.1192  # OctoMap's default lower clamp (the mapper's clamp_min)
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
    """Q of one map (``fixed`` bounds) and the raw terms that `normalise_table` needs."""

    Q: float
    Q_occ: float  # mean normalised occupied-set term
    Q_empty: float
    n_occ: int
    n_empty: int
    observed: int  # observed cuboids
    metric: str
    Q_observed: float = math.nan  # Q over the observed cuboids only
    observed_fraction: float = 0.0
    terms: dict = field(default_factory=dict)  # `term_columns`: raw means, minima, maxima

    def as_dict(self) -> dict:
        return dict(self.__dict__)


TERM_COLUMNS = (
    "n_occ",
    "n_empty",
    "n_occ_observed",
    "n_empty_observed",
    "occ_mean",
    "occ_min",
    "occ_max",
    "occ_observed_mean",
    "l1_mean",
    "l1_min",
    "l1_max",
    "l1_observed_mean",
    "l1_floor",
)


def quality_cells(box, cuboid: float, z_offset: float) -> np.ndarray:
    """Global cuboid indices ``(ix0, iy0, iz0, ix1, iy1, iz1)`` (half-open) of Q's box over the
    exploration ``box`` (xmin ymin zmin xmax ymax zmax): x, y cover the box on multiples of
    ``cuboid``; z tiles from ``z_offset`` — whole cuboids above the box floor, up to the first
    layer covering its top (with ``z_offset = 0`` and a floor at 0: the statistics grid's layers)."""
    b = np.asarray(box, dtype=np.float64).reshape(6)
    C, zo = float(cuboid), float(z_offset)
    lo = np.floor(b[:2] / C + 1e-9)
    hi = np.ceil(b[3:5] / C - 1e-9)
    z0 = math.ceil((b[2] - zo) / C - 1e-9)
    z1 = max(math.ceil((b[5] - zo) / C - 1e-9), z0 + 1)
    return np.array([lo[0], lo[1], z0, hi[0], hi[1], z1], dtype=np.int64)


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
        clamp_min: float = OCTOMAP_CLAMP_MIN,
    ) -> None:
        if metric not in Q_METRICS:
            raise ConfigError(f"--q-metric {metric!r}; expected one of {Q_METRICS}")
        if not (math.isfinite(clamp_min) and 0.0 < clamp_min < 0.5):
            raise ConfigError(f"{{parameter}} must be in (0, 0.5); got {clamp_min!r}", parameter="clamp_min")
        self.clamp_min = float(clamp_min)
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
        worst = worst_case(self.n, self.res)  # what unobserved cuboids get (the registry)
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
        """Q of the map view ``rec`` (log-odds over `voxel_lo` + `voxel_shape`), fixed bounds
        (module docstring), with the raw terms for ``thesis`` normalisation."""
        t = self.cuboid_table(rec)
        self.last_cuboids = t
        N = self.n**3
        occ, obs = t["occ"], t["observed"]
        if self.metric == "ahd":
            s_occ = 1.0 - t["ahd"] / (self.cuboid * math.sqrt(3.0))
        else:
            s_occ = t["cov"]
        l_emp = t["l1"] / N
        term_occ = np.clip(s_occ, 0.0, 1.0)
        term_emp = np.clip(1.0 - (l_emp - self.clamp_min) / (0.5 - self.clamp_min), 0.0, 1.0)
        q_occ, q_emp = term_occ[occ], term_emp[~occ]
        o_occ, o_emp = term_occ[occ & obs], term_emp[~occ & obs]
        n_all, n_obs = q_occ.size + q_emp.size, o_occ.size + o_emp.size
        so, le = s_occ[occ], l_emp[~occ]
        so_obs, le_obs = s_occ[occ & obs], l_emp[~occ & obs]
        terms = {
            "n_occ": int(so.size),
            "n_empty": int(le.size),
            "n_occ_observed": int(so_obs.size),
            "n_empty_observed": int(le_obs.size),
            "occ_mean": _mean(so),
            "occ_min": float(so.min()) if so.size else math.nan,
            "occ_max": float(so.max()) if so.size else math.nan,
            "occ_observed_mean": _mean(so_obs),
            "l1_mean": _mean(le),
            "l1_min": float(le.min()) if le.size else math.nan,
            "l1_max": float(le.max()) if le.size else math.nan,
            "l1_observed_mean": _mean(le_obs),
            "l1_floor": self.clamp_min,
        }
        return QualityResult(
            float((q_occ.sum() + q_emp.sum()) / n_all),
            _mean(q_occ),
            _mean(q_emp),
            int(q_occ.size),
            int(q_emp.size),
            int(obs.sum()),
            self.metric,
            float((o_occ.sum() + o_emp.sum()) / n_obs) if n_obs else math.nan,
            n_obs / n_all,
            terms,
        )

    def evaluate_grid(self, grid: VoxelGrid) -> QualityResult:
        """`evaluate` on a map grid of any extent: its voxels inside Q's box (unknown where it
        has none); voxels outside ``U_occ ∪ U_empty`` play no part."""
        if not math.isclose(grid.res, self.res, rel_tol=1e-6):
            raise MetricsError(f"map res {grid.res} differs from the quality box's res {self.res}")
        if grid.kind == "logodds":
            values = grid.values
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                p = np.clip(grid.probability(), 1e-6, 1 - 1e-6)
                values = np.log(p / (1.0 - p)).astype(np.float32)
        return self.evaluate(_dense_window(values, grid.origin_key, self.voxel_lo, self.voxel_shape))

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


def _mean(v: np.ndarray) -> float:
    return float(v.mean()) if v.size else math.nan


# ------------------------------------------------------------------------ normalisation
def check_q_norm(q_norm: str) -> str:
    if q_norm not in Q_NORMS:
        raise ConfigError(
            f"{{parameter}} {q_norm!r}; expected one of {', '.join(Q_NORMS)}", parameter="q_norm"
        )
    return q_norm


def term_columns(q: QualityResult | None) -> dict:
    """The raw terms of ``q`` as table columns (`TERM_COLUMNS`; NaN / -1 without a Q)."""
    if q is None:
        return {k: (-1 if k.startswith("n_") else math.nan) for k in TERM_COLUMNS}
    return {k: q.terms[k] for k in TERM_COLUMNS}


def q_bounds(tables) -> dict:
    """eq. 6.5's min and max of each term over all cuboids of all rows of ``tables`` (dicts of
    `TERM_COLUMNS` arrays): ``{"occ": (lo, hi), "l1": (lo, hi)}`` (NaN when no row has a Q)."""
    out = {}
    for term in ("occ", "l1"):
        lo = [np.asarray(t[f"{term}_min"], dtype=np.float64) for t in tables]
        hi = [np.asarray(t[f"{term}_max"], dtype=np.float64) for t in tables]
        lo_all = np.concatenate(lo) if lo else np.array([])
        hi_all = np.concatenate(hi) if hi else np.array([])
        lo_all, hi_all = lo_all[np.isfinite(lo_all)], hi_all[np.isfinite(hi_all)]
        out[term] = (
            float(lo_all.min()) if lo_all.size else math.nan,
            float(hi_all.max()) if hi_all.size else math.nan,
        )
    return out


def has_terms(table) -> bool:
    return all(k in table for k in TERM_COLUMNS)


def normalise_table(table: dict, q_norm: str, bounds: dict | None = None) -> dict:
    """``table`` with Q, Q_occ, Q_empty and Q_observed in ``q_norm``: ``fixed`` leaves them as
    `MapQuality.evaluate` computed them; ``thesis`` recomputes them from the raw terms with
    ``bounds`` (`q_bounds`; default: this table's own, i.e. min–max over one run's steps).
    A table without the raw terms comes back unchanged."""
    check_q_norm(q_norm)
    if q_norm == "fixed" or not has_terms(table):
        return table
    b = q_bounds([table]) if bounds is None else bounds
    col = {k: np.asarray(table[k], dtype=np.float64) for k in TERM_COLUMNS}
    o_lo, o_hi = b["occ"]
    l_lo, l_hi = b["l1"]
    if not (math.isfinite(o_lo) and math.isfinite(o_hi) and o_hi - o_lo > 1e-12):
        o_lo, o_hi = 0.0, 1.0  # never varied: the fixed bounds
    fixed_l1 = not (math.isfinite(l_lo) and math.isfinite(l_hi) and l_hi - l_lo > 1e-12)

    def t_occ(mean):
        return (mean - o_lo) / (o_hi - o_lo)

    def t_emp(mean):
        if fixed_l1:
            return np.clip(1.0 - (mean - col["l1_floor"]) / (0.5 - col["l1_floor"]), 0.0, 1.0)
        return 1.0 - (mean - l_lo) / (l_hi - l_lo)

    def weighted(n_o, m_o, n_e, m_e):
        num = np.where(n_o > 0, n_o * t_occ(np.nan_to_num(m_o)), 0.0)
        num = num + np.where(n_e > 0, n_e * t_emp(np.nan_to_num(m_e)), 0.0)
        den = np.where(n_o > 0, n_o, 0) + np.where(n_e > 0, n_e, 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(den > 0, num / np.maximum(den, 1), np.nan)

    has_q = np.isfinite(col["occ_mean"]) | np.isfinite(col["l1_mean"])
    out = dict(table)
    with np.errstate(invalid="ignore"):
        q = weighted(col["n_occ"], col["occ_mean"], col["n_empty"], col["l1_mean"])
        q_occ = np.where(col["n_occ"] > 0, t_occ(col["occ_mean"]), np.nan)
        q_emp = np.where(col["n_empty"] > 0, t_emp(col["l1_mean"]), np.nan)
        q_obs = weighted(
            col["n_occ_observed"], col["occ_observed_mean"], col["n_empty_observed"], col["l1_observed_mean"]
        )
    out["Q"] = np.where(has_q, q, np.nan)
    out["Q_occ"] = np.where(has_q, q_occ, np.nan)
    out["Q_empty"] = np.where(has_q, q_emp, np.nan)
    out["Q_observed"] = np.where(has_q, q_obs, np.nan)
    return out


def _dense_window(values: np.ndarray, origin_key, lo_key, shape) -> np.ndarray:
    """``values`` (origin ``origin_key``) over keys [lo, lo + shape), NaN (unknown) outside."""
    out = np.full(tuple(int(s) for s in shape), np.nan, np.float32)
    lo_key, origin_key = np.asarray(lo_key), np.asarray(origin_key)
    a0 = np.maximum(lo_key, origin_key)
    a1 = np.minimum(lo_key + np.array(shape), origin_key + np.array(values.shape))
    if np.all(a1 > a0):
        src = tuple(slice(int(a - o), int(b - o)) for a, b, o in zip(a0, a1, origin_key))
        dst = tuple(slice(int(a - o), int(b - o)) for a, b, o in zip(a0, a1, lo_key))
        out[dst] = values[src]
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
