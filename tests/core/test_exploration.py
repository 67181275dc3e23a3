"""Exploration loop and its map quality Q: closed-loop runs on a tiny world, Q against
brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.exploration import ExploreConfig, MapView, run_exploration
from mapqual.core.nbv.map_quality import MapQuality


@pytest.fixture(scope="module")
def tiny_world():
    from mapqual.core.sim.world import generate_world

    return generate_world("rect", 3, 16.0, "uniform", 5)


# ------------------------------------------------------------------------------ Q
def _brute_force_q(rec_lo, gt, n, res, p_hat, d_r, metric):
    """Per-cuboid metrics by loops and k-d trees (thesis §4.2.1), then eq. 6.5 with fixed bounds
    (COV in [0, 1], L1/N in [OctoMap's clamp 0.1192, 0.5], each term clipped to [0, 1])."""
    NX, NY, NZ = (s // n for s in gt.shape)
    p = np.where(np.isnan(rec_lo), 0.5, 1.0 / (1.0 + np.exp(-rec_lo.astype(np.float64))))
    terms = []
    for i in range(NX):
        for j in range(NY):
            for k in range(NZ):
                sl = np.s_[i * n : (i + 1) * n, j * n : (j + 1) * n, k * n : (k + 1) * n]
                c_gt, c_p = gt[sl], p[sl]
                observed = bool(np.any((c_p <= 0.4) | (c_p >= 0.6)))
                if c_gt.any():
                    if not observed:
                        terms.append(0.0)
                        continue
                    g = np.argwhere(c_gt) * res
                    r = np.argwhere(c_p > p_hat) * res
                    if metric == "cov":
                        if not len(r):
                            terms.append(0.0)
                            continue
                        d, _ = cKDTree(r).query(g)
                        terms.append(float(np.mean(d <= d_r + 1e-12)))
                    else:
                        if not len(r):
                            terms.append(0.0)
                            continue
                        d_rg, _ = cKDTree(g).query(r)
                        d_gr, _ = cKDTree(r).query(g)
                        ahd = max(d_rg.mean(), d_gr.mean())
                        terms.append(max(0.0, 1.0 - ahd / (n * res * math.sqrt(3))))
                else:
                    l1 = c_p.sum() if observed else 0.5 * n**3
                    terms.append(min(1.0, max(0.0, 1.0 - (l1 / n**3 - 0.1192) / (0.5 - 0.1192))))
    return float(np.mean(terms))


@pytest.mark.parametrize("d_r,metric", [(0.05, "cov"), (0.15, "cov"), (0.05, "ahd")])
def test_map_quality_matches_brute_force(rng, d_r, metric):
    n, res = 4, 0.1
    shape = (3 * n, 2 * n, 2 * n)
    gt = rng.random(shape) < 0.06
    gt[:, :, 2 * n - 1] = False
    gt[n : 2 * n, 0:n, n : 2 * n] = False  # one empty cuboid that stays ...
    rec = rng.normal(0.0, 1.5, shape).astype(np.float32)
    rec[rng.random(shape) < 0.3] = np.nan
    rec[n : 2 * n, 0:n, n : 2 * n] = np.nan  # ... unobserved: L1 = 0.5 N
    rec[0:n, n : 2 * n, 0:n] = np.float32(0.1)  # an occupied cuboid inside 0.5 +- 0.1: unobserved, COV 0
    gt[0:n, n : 2 * n, 0:n][0, 0, 0] = True
    ref = VoxelGrid(gt.astype(np.float32), res, np.array([KEY_OFFSET] * 3), kind="binary")
    q = MapQuality(ref, (0, 0, 0, 3, 2, 2), cuboid=n * res, p_hat=0.8, d_r=d_r, metric=metric)
    got = q.evaluate(rec)
    assert got.n_occ + got.n_empty == 12
    # rel 1e-8: the kernel's per-voxel sigmoid runs in float32, scaled by 1/(0.5 - clamp) here
    assert got.Q == pytest.approx(_brute_force_q(rec, gt, n, res, 0.8, d_r, metric), rel=1e-8)
    t = q.last_cuboids
    assert not t["observed"][1, 0, 1] and t["l1"][1, 0, 1] == 0.5 * n**3
    assert not t["observed"][0, 1, 0] and t["cov"][0, 1, 0] == 0.0


def test_map_quality_rejects_bad_geometry():
    ref = VoxelGrid(np.zeros((4, 4, 4), np.float32), 0.1, np.array([KEY_OFFSET] * 3), kind="binary")
    with pytest.raises(ConfigError, match="integer multiple"):
        MapQuality(ref, (0, 0, 0, 1, 1, 1), cuboid=0.25)
    with pytest.raises(ConfigError, match="--q-metric"):
        MapQuality(ref, (0, 0, 0, 1, 1, 1), cuboid=0.4, metric="wd")


# ------------------------------------------------------------------------- closed loop
def test_closed_loop_deterministic_and_ends_by_its_rule(tiny_world):
    cfg = dict(policy="nobs", max_goals=4, discovered=0.99, seed=2, pose_noise_level=1)
    a = run_exploration(tiny_world, ExploreConfig(**cfg))
    b = run_exploration(tiny_world, ExploreConfig(**cfg))
    assert a.stop_reason == "max goals 4 reached"
    ta, tb = a.table, b.table
    assert len(ta["stop"]) == 5  # the start and 4 goals
    for k in ("x", "y", "discovered", "Q", "gain", "cost", "utility", "path_length", "travelled"):
        np.testing.assert_array_equal(ta[k], tb[k])
    np.testing.assert_array_equal(a.map_grid.values, b.map_grid.values)
    # each stop is scanned at the goal chosen at the previous stop; the path adds up
    np.testing.assert_allclose(ta["x"][1:], ta["goal_x"][:-1])
    np.testing.assert_allclose(ta["travelled"][1:], np.cumsum(ta["path_length"][:-1]))
    assert np.all(np.diff(ta["discovered"]) >= 0) and np.all(np.isfinite(ta["Q"]))
    c = run_exploration(tiny_world, ExploreConfig(**{**cfg, "seed": 3}))
    assert (c.table["x"][0], c.table["y"][0]) != (ta["x"][0], ta["y"][0])


def test_closed_loop_stops_at_the_discovered_ratio(tiny_world):
    res = run_exploration(
        tiny_world, ExploreConfig(policy="closest-frontier", discovered=0.85, max_goals=30, seed=1)
    )
    d = res.table["discovered"]
    assert res.stop_reason.startswith("discovered") and d[-1] >= 0.85 and np.all(d[:-1] < 0.85)
    assert len(d) - 1 < 30


def test_closed_loop_q_columns_norms_and_z_offset(tiny_world):
    from mapqual.core.nbv.map_quality import TERM_COLUMNS, normalise_table

    cfg = dict(policy="closest-frontier", max_goals=3, discovered=0.99, seed=1)
    th = run_exploration(tiny_world, ExploreConfig(**cfg)).table  # defaults: thesis, z from res
    fx = run_exploration(tiny_world, ExploreConfig(**cfg, q_norm="fixed")).table
    z0 = run_exploration(tiny_world, ExploreConfig(**cfg, q_norm="fixed", z_offset=0.0)).table
    for t in (fx, z0):  # Q's options do not change the run
        np.testing.assert_array_equal(t["x"], th["x"])
    for k in TERM_COLUMNS:
        np.testing.assert_array_equal(th[k], fx[k])
    np.testing.assert_allclose(th["Q"], normalise_table(fx, "thesis")["Q"])  # min-max over the run
    assert np.all((th["Q"] >= 0) & (th["Q"] <= 1)) and not np.allclose(th["Q"], fx["Q"])
    # 16 x 16 x 6 cuboids; fixed bounds: an unobserved cuboid's term is 0, so Q = fraction * Q_observed
    assert np.all(fx["n_occ"] + fx["n_empty"] == 16 * 16 * 6)
    np.testing.assert_allclose(fx["Q"], fx["observed_fraction"] * fx["Q_observed"])
    assert np.all(np.diff(fx["observed_fraction"]) >= 0)
    # from z = 0 the ground puts the whole bottom layer (256 cuboids) in U_occ
    assert z0["n_occ"][0] >= 256 > fx["n_occ"][0]


def test_exploration_noise_streams_match_the_simulator(tiny_world, tmp_path):
    """Replaying the visited poses with the simulator's stops experiment gives the same sweeps and poses."""
    from mapqual.core.sim.experiments import Experiment, ExperimentConfig
    from mapqual.core.sim.lidar import LidarSimulator

    res = run_exploration(
        tiny_world,
        ExploreConfig(
            policy="random-free",
            max_goals=2,
            discovered=0.99,
            seed=4,
            pose_noise_level=2,
            scans_per_stop=2,
            keep_frames=True,
        ),
    )
    stops = tmp_path / "stops.txt"
    stops.write_text(
        "".join(f"{x} {y} {yaw}\n" for x, y, yaw in zip(res.table["x"], res.table["y"], res.table["yaw"]))
    )
    exp = Experiment(
        tiny_world,
        LidarSimulator(tiny_world.mesh, "os1-16", 0.6),
        ExperimentConfig(kind="stops", file=stops, scans_per_stop=2, pose_noise_level=2, seed=4),
    )
    frames = list(exp)
    assert len(frames) == len(res.frames) == 6
    for f, g in zip(frames, res.frames):
        np.testing.assert_array_equal(f.sweep.ranges, g.sweep.ranges)
        np.testing.assert_allclose(f.mapping_pose, g.mapping_pose, atol=1e-12)
        assert f.stamp_ns == g.stamp_ns


def test_map_view_equals_the_mapper_grid(tiny_world):
    res = run_exploration(
        tiny_world, ExploreConfig(policy="random-free", max_goals=1, discovered=0.99, seed=0)
    )
    full = res.mapper.to_grid()
    view = MapView(res.mapper, full.origin_key + [3, 5, 2], (40, 30, 20)).refresh()
    np.testing.assert_array_equal(view.values, full.values[3:43, 5:35, 2:22])


def test_explore_config_errors(tiny_world):
    with pytest.raises(ConfigError, match=r"^discovered must be a ratio") as exc:  # the CLI: --discovered
        run_exploration(tiny_world, ExploreConfig(discovered=1.5))
    assert exc.value.parameter == "discovered"
    with pytest.raises(ConfigError, match="not free"):
        run_exploration(tiny_world, ExploreConfig(start=(4.6, -0.6, 0.0)))  # on an asset


def test_skip_missed_remembers_cuboids_a_scan_did_not_observe(tiny_world):
    res = run_exploration(
        tiny_world, ExploreConfig(policy="nobs", max_goals=3, discovered=0.99, seed=2, skip_missed=True)
    )
    m = res.table["missed_cuboids"]
    assert m[0] == 0 and np.all(np.diff(m) >= 0) and m[-1] > 0  # sky above the 6 m walls never echoes
    off = run_exploration(
        tiny_world, ExploreConfig(policy="nobs", max_goals=3, discovered=0.99, seed=2, skip_missed=False)
    )
    assert np.all(off.table["missed_cuboids"] == 0)
    # the same seed and start: the runs agree until the first decision that sees a missed cuboid
    assert res.table["x"][0] == off.table["x"][0] and res.table["goal_x"][0] == off.table["goal_x"][0]


def test_default_scans_per_stop_reconstructs_voxels_at_the_first_stop():
    """A voxel hit by one sweep has p = 0.7 < p̂ = 0.8 (OctoMap's hit log-odds 0.85), so one sweep
    per stop leaves Q_occ = 0 after the first stop; the default (3 sweeps) passes p̂ and Q_occ > 0."""
    from mapqual.core.sim.world import generate_world

    world = generate_world("trees", 2, 16.0, "uniform", 3)
    cfg = dict(policy="closest-frontier", max_goals=1, discovered=0.99, seed=1, q_norm="fixed")
    assert ExploreConfig().scans_per_stop == 3
    one = run_exploration(world, ExploreConfig(**cfg, scans_per_stop=1))
    default = run_exploration(world, ExploreConfig(**cfg))
    assert one.table["Q_occ"][0] == 0.0 and default.table["Q_occ"][0] > 0.0
    # the second stop's map: with one sweep per stop only voxels both stops hit pass p̂
    hit_twice = math.log(0.7 / 0.3) * 2
    assert np.nanmax(one.map_grid.values) <= hit_twice + 1e-6
