"""Viewpoint statistics on hand-built scans with known answers, and against a brute-force reference."""

import math
from collections import defaultdict

import numpy as np
import pytest

from mapqual.core.base.errors import StatsError
from mapqual.core.base.raytrace import traverse_cells_batch
from mapqual.core.base.scan import Scan
from mapqual.core.stats.viewpoint_stats import (
    ViewpointStats,
    add_observation,
    predicted_statistics,
    sector_index,
    swept_sector_mask,
)


def _stat(grid, name, cell):
    flat, inside = grid.local(np.array([cell]))
    assert inside[0], f"cell {cell} outside the grid"
    return grid.statistic(name).reshape(-1)[flat[0]]


def test_one_ray_through_a_column_of_cells():
    vs = ViewpointStats(cuboid=1.0, max_range=20.0)
    vs.update(Scan(0, [0.5, 0.5, 0.2], [0, 0, 0, 1], np.array([[0.5, 0.5, 5.5]])))
    g = vs.result()
    t = g.to_table()
    assert sorted(zip(t["ix"], t["iy"], t["iz"])) == [(0, 0, k) for k in range(6)]
    for k in range(6):
        assert _stat(g, "n_obs", (0, 0, k)) == 1
        assert _stat(g, "r_min", (0, 0, k)) == pytest.approx(abs(k + 0.5 - 0.2))
        assert _stat(g, "r_max", (0, 0, k)) == pytest.approx(abs(k + 0.5 - 0.2))
        assert _stat(g, "sigma_theta", (0, 0, k)) == 0.0
        assert _stat(g, "n_omega", (0, 0, k)) == 1
        assert _stat(g, "n_hits", (0, 0, k)) == (1 if k == 5 else 0)
    # straight above/below the centre: atan2(0, 0) = 0 -> sector floor(pi * 32 / 2pi) = 16
    assert int(g.sector_mask[0, 0, 0]) == 1 << 16


def test_max_range_cuts_the_ray_and_drops_the_hit():
    vs = ViewpointStats(cuboid=1.0, max_range=3.0)
    vs.update_points([0.5, 0.5, 0.2], np.array([[0.5, 0.5, 5.5]]))
    t = vs.result().to_table()
    assert sorted(t["iz"].tolist()) == [0, 1, 2, 3]  # cut end at z = 3.2
    assert t["n_hits"].sum() == 0


def test_two_viewpoints_at_right_angles():
    vs = ViewpointStats(cuboid=1.0, sectors=32)
    target = np.array([[0.5, 0.5, 0.5]])
    vs.update_points([10.5, 0.5, 0.5], target)  # from +x: theta = 0 -> sector 16
    vs.update_points([0.5, 10.5, 0.5], target)  # from +y: theta = pi/2 -> sector 24
    g = vs.result()
    c = (0, 0, 0)
    assert _stat(g, "n_obs", c) == 2
    assert _stat(g, "n_omega", c) == 2
    assert int(g.sector_mask[tuple(np.array(c) - g.origin_cell)]) == (1 << 16) | (1 << 24)
    assert _stat(g, "sigma_theta", c) == pytest.approx(1 - math.sqrt(2) / 2)
    assert _stat(g, "r_min", c) == pytest.approx(10.0)
    assert _stat(g, "r_mean", c) == pytest.approx(10.0)
    assert _stat(g, "n_hits", c) == 2
    # opposite viewpoints: sigma = 1 - |u1 + u2| / 2 = 1
    vs2 = ViewpointStats()
    vs2.update_points([10.5, 0.5, 0.5], target)
    vs2.update_points([-9.5, 0.5, 0.5], target)
    assert _stat(vs2.result(), "sigma_theta", c) == pytest.approx(1.0)


def test_once_per_scan_with_many_rays(rng):
    o = np.array([0.3, -0.2, 1.1])
    pts = o + rng.uniform(-1, 1, (2000, 3)) * [11, 11, 2]  # all within max_range
    vs = ViewpointStats(cuboid=1.0, max_range=20.0)
    for _ in range(3):  # the same scan three times
        vs.update_points(o, pts)
    g = vs.result()
    t = g.to_table()
    assert np.all(t["n_obs"] == 3)  # many rays per cell, counted once per scan
    # every cell sampled densely along the rays is among the observed cells
    s = np.linspace(0, 1, 400)[None, :, None]
    samples = (o + s * (pts - o)[:, None, :]).reshape(-1, 3)
    sampled = {tuple(c) for c in np.floor(samples).astype(int)}
    observed = set(zip(t["ix"].tolist(), t["iy"].tolist(), t["iz"].tolist()))
    assert sampled <= observed
    # hits: cells holding an endpoint, once per scan
    end_cells = {tuple(c) for c in np.floor(pts).astype(int)}
    hit = {c for c, h in zip(zip(t["ix"].tolist(), t["iy"].tolist(), t["iz"].tolist()), t["n_hits"]) if h > 0}
    assert hit == end_cells
    assert set(t["n_hits"][t["n_hits"] > 0].tolist()) == {3}


def _brute_force(scans, cuboid, max_range, sectors):
    """Per-cell statistics from the definition, with plain Python sets and loops."""
    acc = defaultdict(lambda: {"n": 0, "r": [], "u": np.zeros(3), "sec": set(), "hits": 0})
    for o, pts in scans:
        cr = traverse_cells_batch(o, pts, cuboid, True, max_range)
        crossed = {tuple(c) for c in cr.cells.tolist()}
        for c in crossed:
            centre = (np.array(c) + 0.5) * cuboid
            d = o - centre
            r = np.linalg.norm(d)
            a = acc[c]
            a["n"] += 1
            a["r"].append(r)
            a["u"] += d / r
            a["sec"].add(
                int(math.floor((math.atan2(d[1], d[0]) + math.pi) * sectors / (2 * math.pi))) % sectors
            )
        near = np.linalg.norm(pts - o, axis=1) <= max_range
        for c in {tuple(c) for c in np.floor(pts[near] / cuboid).astype(int).tolist()}:
            acc[c]["hits"] += 1
    return acc


def test_against_brute_force_definition(rng):
    scans = []
    for _ in range(6):
        o = rng.uniform([-3, -3, 0.5], [3, 3, 1.5])
        pts = o + rng.normal(0, 1, (300, 3)) * [8, 8, 1.5]
        scans.append((o, pts))
    cuboid, R, m = 0.5, 7.0, 16
    vs = ViewpointStats(cuboid=cuboid, sectors=m, max_range=R)
    for o, p in scans:
        vs.update_points(o, p)
    g = vs.result()
    ref = _brute_force([(o, p.astype(np.float32).astype(np.float64)) for o, p in scans], cuboid, R, m)
    t = g.to_table()
    cells = list(zip(t["ix"].tolist(), t["iy"].tolist(), t["iz"].tolist()))
    assert set(cells) == {c for c, a in ref.items() if a["n"] > 0}
    for i, c in enumerate(cells):
        a = ref[c]
        assert t["n_obs"][i] == a["n"]
        assert t["r_min"][i] == pytest.approx(min(a["r"]), abs=1e-9)
        assert t["r_max"][i] == pytest.approx(max(a["r"]), abs=1e-9)
        assert t["r_mean"][i] == pytest.approx(np.mean(a["r"]), abs=1e-9)
        assert t["n_omega"][i] == len(a["sec"])
        sig = 0.0 if a["n"] == 1 else 1 - np.linalg.norm(a["u"]) / a["n"]
        assert t["sigma_theta"][i] == pytest.approx(sig, abs=1e-9)
        assert t["n_hits"][i] == a["hits"]


def test_growth_matches_a_fixed_extent(rng):
    scans = [
        (np.array([x, 0.0, 1.0]), np.array([x, 0.0, 1.0]) + rng.normal(0, 3, (200, 3))) for x in (-20, 0, 25)
    ]
    grown = ViewpointStats(max_range=8.0)
    fixed = ViewpointStats(max_range=8.0, extent=(-40, -20, -20, 40, 20, 20))
    for o, p in scans:
        grown.update_points(o, p)
        fixed.update_points(o, p)
    a, b = grown.result().to_table(), fixed.result().to_table()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # a small fixed extent keeps only its cells
    small = ViewpointStats(max_range=8.0, extent=(-1, -1, 0, 1, 1, 2))
    for o, p in scans:
        small.update_points(o, p)
    t = small.result().to_table()
    assert set(t["ix"].tolist()) <= {-1, 0} and set(t["iz"].tolist()) <= {0, 1}


def test_z_offset_shifts_the_tiling():
    vs = ViewpointStats(cuboid=1.0, z_offset=0.5)
    vs.update_points([0.5, 0.5, 0.6], np.array([[0.5, 0.5, 2.9]]))
    t = vs.result().to_table()
    assert t["iz"].tolist() == [0, 1, 2] and t["z"].tolist() == [0.5, 1.5, 2.5]
    assert t["r_min"][0] == pytest.approx(abs(1.0 - 0.6))  # centre of cell 0 at z = 1.0


def test_prediction_equals_applying_the_observation(rng):
    vs = ViewpointStats(cuboid=1.0)
    for _ in range(4):
        o = rng.uniform(-2, 2, 3)
        vs.update_points(o, o + rng.normal(0, 4, (300, 3)))
    g = vs.grid
    cells = np.array([[0, 0, 0], [1, -1, 0], [2, 2, 1], [40, 40, 40]])
    cand = np.array([5.2, -3.1, 0.7])
    before = g.copy()
    pred = predicted_statistics(g, cells, cand)
    for k in ("n_obs", "r_min", "sum_u", "sector_mask"):
        np.testing.assert_array_equal(getattr(g, k), getattr(before, k))  # untouched
    after = g.copy()
    assert add_observation(after, cells, cand) == 3  # the far cell is outside the block
    flat, inside = after.local(cells)
    assert inside.tolist() == [True, True, True, False]
    for name in ("n_obs", "r_min", "n_omega", "sigma_theta"):
        np.testing.assert_allclose(pred[name][:3], after.statistic(name).reshape(-1)[flat[:3]], rtol=1e-12)
    # the outside cell is predicted as a first observation
    assert pred["n_obs"][3] == 1 and pred["n_omega"][3] == 1 and pred["sigma_theta"][3] == 0
    assert pred["r_min"][3] == pytest.approx(np.linalg.norm(cand - 40.5))


def test_sectors_and_swept_arcs():
    # sector of direction angle theta: floor((theta + pi) * m / 2pi) mod m
    assert sector_index(np.array([1.0, 0.0, -1.0, 0.0]), np.array([0.0, 1.0, 0.0, -1.0]), 4).tolist() == [
        2,
        3,
        0,
        1,
    ]
    c = np.array([[0.0, 0.0, 0.0]])
    # from east (sector 2) to north (sector 3): shorter arc 2 -> 3
    assert int(swept_sector_mask(c, (5.0, 0.1), (-0.1, 5.0), 4)[0]) == 0b1100
    # from north (3) to south (1) passing the shorter way through either side covers 3 sectors
    assert bin(int(swept_sector_mask(c, (0.1, 5.0), (-0.1, -5.0), 8)[0])).count("1") == 5
    # m = 8, east (4) to just south of east (3): arc of two sectors
    assert int(swept_sector_mask(c, (5.0, 0.1), (5.0, -0.1), 8)[0]) == (1 << 4) | (1 << 3)


def test_bad_inputs():
    with pytest.raises(StatsError, match="sectors"):
        ViewpointStats(sectors=65)
    with pytest.raises(StatsError, match="max-range"):
        ViewpointStats(max_range=-1)
    with pytest.raises(StatsError, match="extent"):
        ViewpointStats(extent=(0, 0, 0, -1, 1, 1))
    vs = ViewpointStats()
    with pytest.raises(StatsError, match="origin"):
        vs.update_points([np.nan, 0, 0], np.zeros((3, 3)))
    vs.update_points([0, 0, 0], np.array([[1.0, 1.0, 1.0], [np.nan, 0, 0], [np.inf, 1, 1]]))
    assert vs.points_dropped == 2 and vs.rays == 1


def test_z_range_drops_points_with_their_rays():
    vs = ViewpointStats(z_range=(0.0, 2.0))
    vs.update_points([0.5, 0.5, 1.0], np.array([[5.5, 0.5, 1.0], [0.5, 5.5, 3.5]]))
    t = vs.result().to_table()
    assert set(t["iy"].tolist()) == {0} and vs.points_outside_z == 1
    with pytest.raises(StatsError, match="z-range"):
        ViewpointStats(z_range=(2.0, 1.0))
