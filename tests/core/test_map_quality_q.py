"""Q of the exploration loop (thesis eq. 6.5, Algorithm 1) on hand-built grids: its bounds, the
reference's U_occ / U_empty, the z tiling above the ground layer and the thesis' min–max
normalisation, against values computed by hand."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.config import ExploreConfig
from mapqual.core.nbv.map_quality import (
    OCTOMAP_CLAMP_MIN,
    TERM_COLUMNS,
    MapQuality,
    normalise_table,
    quality_cells,
    term_columns,
)
from mapqual.core.nbv.study import study_tables

RES = 0.1
L_MIN = math.log(0.1192 / (1 - 0.1192))  # OctoMap's clamps as log-odds (the mapper's defaults)
L_MAX = math.log(0.971 / (1 - 0.971))


def _grid(values: np.ndarray, lo=(0, 0, 0), kind="binary") -> VoxelGrid:
    return VoxelGrid(values.astype(np.float32), RES, np.array(lo) + KEY_OFFSET, kind=kind)


def _sparse_reference(rng, n=4, cells=(3, 2, 2)):
    """Random sparse occupancy; cuboid (1, 0, 1) left empty so that both sets are present."""
    gt = rng.random(tuple(c * n for c in cells)) < 0.05
    gt[n : 2 * n, 0:n, n : 2 * n] = False
    gt[0, 0, 0] = True
    return gt


def _clamped(gt: np.ndarray) -> np.ndarray:
    return np.where(gt, np.float32(L_MAX), np.float32(L_MIN)).astype(np.float32)


# ---------------------------------------------------------------------------- fixed bounds
def test_reference_clamped_to_octomap_limits_gives_q_one(rng):
    n = 4
    gt = _sparse_reference(rng, n)
    q = MapQuality(_grid(gt), (0, 0, 0, 3, 2, 2), cuboid=n * RES)
    got = q.evaluate(_clamped(gt))
    # every U_occ cuboid: COV 1 (all reference voxels at p 0.971 > p̂); every U_empty cuboid:
    # L1 = 0.1192 N, the lower fixed bound, so 1 - (L1/N - 0.1192)/(0.5 - 0.1192) = 1
    assert got.n_occ + got.n_empty == 12 and 0 < got.n_occ < 12
    for v in (got.Q, got.Q_occ, got.Q_empty, got.Q_observed):
        assert v == pytest.approx(1.0, abs=1e-6)
    assert got.observed_fraction == 1.0
    # the thesis' normalisation of this single map: no term varies, the fixed bounds apply
    table = {k: np.array([v]) for k, v in term_columns(got).items()} | {"Q": np.array([got.Q])}
    assert normalise_table(table, "thesis")["Q"][0] == pytest.approx(1.0, abs=1e-6)


def test_all_unknown_map_gives_q_occ_zero(rng):
    n = 4
    gt = _sparse_reference(rng, n)
    q = MapQuality(_grid(gt), (0, 0, 0, 3, 2, 2), cuboid=n * RES)
    got = q.evaluate(np.full(gt.shape, np.nan, np.float32))
    # Algorithm 1's maxMetrics for every cuboid: COV 0, L1 0.5 N (the upper fixed bound: term 0)
    assert got.Q_occ == 0.0 and got.Q_empty == 0.0 and got.Q == 0.0
    assert got.observed == 0 and got.observed_fraction == 0.0 and math.isnan(got.Q_observed)
    assert got.terms["l1_mean"] == 0.5 and got.terms["occ_max"] == 0.0


def test_fixed_terms_by_hand():
    """Two cuboids (n = 2, N = 8): one U_occ with 2 reference voxels, one found; one U_empty."""
    gt = np.zeros((4, 2, 2), bool)
    gt[0, 0, 0] = gt[1, 1, 1] = True  # cuboid 0: U_occ; cuboid 1 (x 2..3): U_empty
    rec = np.full(gt.shape, np.nan, np.float32)
    rec[0, 0, 0] = L_MAX  # found; gt[1, 1, 1] stays unknown
    rec[2:, :, :] = 0.0  # p = 0.5 ...
    rec[2, 0, 0] = L_MIN  # ... but one voxel cleared: observed, L1 = 7 * 0.5 + 0.1192
    q = MapQuality(_grid(gt), (0, 0, 0, 2, 1, 1), cuboid=2 * RES)
    got = q.evaluate(rec)
    l1 = (7 * 0.5 + 0.1192) / 8
    t_emp = 1 - (l1 - 0.1192) / (0.5 - 0.1192)  # = 1/8
    assert got.Q_occ == pytest.approx(0.5) and got.Q_empty == pytest.approx(t_emp, rel=1e-5)
    assert got.Q == pytest.approx((0.5 + t_emp) / 2, rel=1e-5) and got.observed_fraction == 1.0


# ------------------------------------------------------------------- the box and U_occ
def _ground_and_walls():
    """A 4 × 4 × 2 m world at 0.1 m: ground in the voxel layer z 0..0.1, a wall along x = 0 and
    one along y = 0 (one voxel thick, 2 m high)."""
    gt = np.zeros((40, 40, 20), bool)
    gt[:, :, 0] = True
    gt[0, :, :] = True
    gt[:, 0, :] = True
    return _grid(gt)


def test_ground_and_walls_u_occ_is_the_wall_cuboids_with_the_default_offset():
    ref = _ground_and_walls()
    box = (0.0, 0.0, 0.0, 4.0, 4.0, 2.0)
    zo = ExploreConfig(res=RES).q_z_offset
    assert zo == pytest.approx(RES)  # the default: one map voxel above the ground
    cells = quality_cells(box, 1.0, zo)
    # z layers [0.1, 1.1) and [1.1, 2.1): whole cuboids above the floor, up to the top
    np.testing.assert_array_equal(cells, [0, 0, 0, 4, 4, 2])
    q = MapQuality(ref, cells, 1.0, zo)
    occ = q.cuboid_table(np.full(q.voxel_shape, np.nan, np.float32))["occ"]
    walls = np.zeros((4, 4, 2), bool)
    walls[0, :, :] = walls[:, 0, :] = True  # 7 cuboids per layer touch a wall
    np.testing.assert_array_equal(occ, walls)
    assert occ.sum() == 14
    # tiled from z = 0, the ground makes the whole bottom layer U_occ: 16 + 7
    q0 = MapQuality(ref, quality_cells(box, 1.0, 0.0), 1.0, 0.0)
    occ0 = q0.cuboid_table(np.full(q0.voxel_shape, np.nan, np.float32))["occ"]
    assert occ0[:, :, 0].all() and occ0.sum() == 23


def test_voxels_outside_the_cuboids_do_not_change_q(rng):
    ref = _ground_and_walls()
    box = (0.0, 0.0, 0.0, 4.0, 4.0, 2.0)
    q = MapQuality(ref, quality_cells(box, 1.0, RES), 1.0, RES)
    # a map grid larger than Q's box: x -0.5..4.5, y 0..4, z -0.2..2.4 (keys lo (-5, 0, -2))
    values = rng.normal(0.0, 2.0, (50, 40, 26)).astype(np.float32)
    values[rng.random(values.shape) < 0.3] = np.nan
    grid = VoxelGrid(values, RES, np.array([-5, 0, -2]) + KEY_OFFSET, kind="logodds")
    base = q.evaluate_grid(grid)
    changed = values.copy()
    changed[:, :, :3] = rng.normal(0.0, 2.0, changed[:, :, :3].shape)  # z < 0.1: the ground layer
    changed[:5] = np.float32(L_MAX)  # x < 0
    changed[45:] = np.float32(L_MIN)  # x >= 4
    changed[:, :, 23:] = np.nan  # z >= 2.1, above the top layer
    other = q.evaluate_grid(VoxelGrid(changed, RES, grid.origin_key, kind="logodds"))
    assert other.as_dict() == base.as_dict()
    # the same edits move Q when the tiling starts at z = 0 (the ground layer is in U_occ)
    q0 = MapQuality(ref, quality_cells(box, 1.0, 0.0), 1.0, 0.0)
    assert (
        q0.evaluate_grid(VoxelGrid(changed, RES, grid.origin_key, kind="logodds")).Q
        != q0.evaluate_grid(grid).Q
    )
    # and clearing U_empty cuboid (1, 1, 0) (x 1..2, y 1..2, z 0.1..1.1) does move it
    inside = values.copy()
    inside[5 + 10 : 5 + 20, 10:20, 2 + 1 : 2 + 11] = np.float32(L_MIN)
    cleared = q.evaluate_grid(VoxelGrid(inside, RES, grid.origin_key, kind="logodds"))
    assert q.last_cuboids["l1"][1, 1, 0] == pytest.approx(0.1192 * 1000, rel=1e-5)  # its term: 1
    assert cleared.Q > base.Q


def test_quality_cells_and_bad_options():
    # a box floor at 0.5 m with offset 0.1: the first whole cuboid starts at 1.1 m
    np.testing.assert_array_equal(quality_cells((0, 0, 0.5, 2, 3, 3.0), 1.0, 0.1), [0, 0, 1, 2, 3, 3])
    np.testing.assert_array_equal(quality_cells((-1.5, 0, 0, 2, 3, 3.0), 1.0, 0.0), [-2, 0, 0, 2, 3, 3])
    ref = _grid(np.zeros((4, 4, 4), bool))
    with pytest.raises(ConfigError, match="z-offset"):
        MapQuality(ref, (0, 0, 0, 1, 1, 1), cuboid=0.4, z_offset=0.05)
    with pytest.raises(ConfigError, match="q_norm"):
        normalise_table({}, "minmax")
    with pytest.raises(ConfigError, match="q_norm"):
        ExploreConfig(q_norm="minmax").check()


# ------------------------------------------------------------------ thesis normalisation
def _table(rows):
    return {k: np.array([r[k] for r in rows], dtype=float) for k in TERM_COLUMNS} | {
        "Q": np.full(len(rows), np.nan)
    }


def _row(occ, l1, occ_obs=None, l1_obs=None, n_obs=(2, 2)):
    """A step's raw terms from its per-cuboid values (2 U_occ, 2 U_empty cuboids)."""
    occ_obs = occ if occ_obs is None else occ_obs
    l1_obs = l1 if l1_obs is None else l1_obs
    return {
        "n_occ": 2,
        "n_empty": 2,
        "n_occ_observed": n_obs[0],
        "n_empty_observed": n_obs[1],
        "occ_mean": np.mean(occ),
        "occ_min": min(occ),
        "occ_max": max(occ),
        "occ_observed_mean": np.mean(occ_obs) if len(occ_obs) else np.nan,
        "l1_mean": np.mean(l1),
        "l1_min": min(l1),
        "l1_max": max(l1),
        "l1_observed_mean": np.mean(l1_obs) if len(l1_obs) else np.nan,
        "l1_floor": OCTOMAP_CLAMP_MIN,
    }


def test_thesis_normalisation_by_hand():
    # step 0: COV 0, 0.5; L1/N 0.5, 0.5 (nothing seen of the empty cuboids)
    # step 1: COV 0.5, 1; L1/N 0.2, 0.4; only cuboid 2 of each set observed at step 0
    t = _table(
        [
            _row([0.0, 0.5], [0.5, 0.5], occ_obs=[0.5], l1_obs=[], n_obs=(1, 0)),
            _row([0.5, 1.0], [0.2, 0.4]),
        ]
    )
    out = normalise_table(t, "thesis")
    # bounds over both steps: COV [0, 1], L1/N [0.2, 0.5]
    q0 = (0.0 + 0.5 + (1 - 0.3 / 0.3) + (1 - 0.3 / 0.3)) / 4
    q1 = (0.5 + 1.0 + (1 - 0.0 / 0.3) + (1 - 0.2 / 0.3)) / 4
    np.testing.assert_allclose(out["Q"], [q0, q1])
    np.testing.assert_allclose(out["Q_occ"], [0.25, 0.75])
    np.testing.assert_allclose(out["Q_empty"], [0.0, (1 + 1 / 3) / 2])
    np.testing.assert_allclose(out["Q_observed"], [0.5, q1])
    assert normalise_table(t, "fixed") is t  # fixed: as MapQuality computed it
    # a study: the bounds pool both runs, so the same step scores lower beside a better run
    better = _table([_row([0.0, 0.5], [0.05, 0.05])])  # L1/N down to 0.05
    tables, bounds = study_tables(SimpleNamespace(tables={"a": t, "b": better}), "thesis")
    assert bounds == {"occ": (0.0, 1.0), "l1": (0.05, 0.5)}
    q1_study = (0.5 + 1.0 + (1 - 0.15 / 0.45) + (1 - 0.35 / 0.45)) / 4
    assert tables["a"]["Q"][1] == pytest.approx(q1_study)
    assert tables["b"]["Q"][0] == pytest.approx((0.0 + 0.5 + 1 + 1) / 4)


def test_thesis_normalisation_matches_eq_6_5_per_cuboid(rng):
    """normalise_table from the logged means equals eq. 6.5 evaluated cuboid by cuboid."""
    n = 4
    gt = _sparse_reference(rng, n)
    q = MapQuality(_grid(gt), (0, 0, 0, 3, 2, 2), cuboid=n * RES)
    steps, per_cuboid = [], []
    for frac in (0.2, 0.6, 1.0):
        rec = _clamped(gt)
        rec[rng.random(gt.shape) > frac] = np.nan
        rec[rng.random(gt.shape) < 0.05] = np.float32(0.8)
        res = q.evaluate(rec)
        steps.append(term_columns(res))
        t = q.last_cuboids
        cov = np.where(t["occ"] & t["observed"], t["hits"] / np.maximum(t["n_gt"], 1), 0.0)
        per_cuboid.append((t["occ"], cov, t["l1"] / n**3))
    table = _table(steps)
    out = normalise_table(table, "thesis")
    c_all = np.concatenate([c[o] for o, c, _ in per_cuboid])
    l_all = np.concatenate([l1[~o] for o, _, l1 in per_cuboid])
    for i, (o, c, l1) in enumerate(per_cuboid):
        terms = np.r_[
            (c[o] - c_all.min()) / (c_all.max() - c_all.min()),
            1 - (l1[~o] - l_all.min()) / (l_all.max() - l_all.min()),
        ]
        assert out["Q"][i] == pytest.approx(terms.mean(), rel=1e-9)
