"""The converged Wasserstein solver (`--wd-solver converged`) against POT, and the cap count."""

import json
import warnings

import numpy as np
import ot
import pytest
from click.testing import CliRunner

from mapqual.core.base.errors import ConfigError, MetricsError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.quality import metrics as M
from mapqual.core.quality.sinkhorn import POT_MAX_ITER, cost_matrix, sinkhorn_cuboids, transport_histograms
from mapqual.core.quality.sinkhorn_converged import CONVERGED_TOL, sinkhorn_converged_cuboids

# The entropic optimum <γ*, M> (reg 1) of a 1 m cuboid of 0.1 m voxels whose only occupied
# voxels are two opposite corners, transported onto itself: POT's ot.sinkhorn2 run to
# stopThr 1e-13 (numItermax 10^6: 3280 iterations) gives 0.0007944666651333711, POT's
# log-domain ot.bregman.sinkhorn_log (stopThr 1e-12: 2870 iterations, 3 min) 0.0007944666642830803,
# the same to 1.1e-9 relative. POT's
# default stops at its 1000-iteration cap at 0.00079442943 (4.7e-5 relative below).
CORNERS_OPTIMUM = 0.0007944666651333711


def corners(n=10):
    g = np.zeros((1, n, n, n), np.float32)
    g[0, 0, 0, 0] = g[0, -1, -1, -1] = 1
    return g


def branches(rng, k, n):
    gt = np.zeros((k, n, n, n), np.float32)
    for c in range(k):
        p = rng.integers(0, n, 3)
        for _ in range(rng.integers(3, 25)):
            p = np.clip(p + rng.integers(-1, 2, 3), 0, n - 1)
            gt[c][tuple(p)] = 1
    rec = np.where(rng.random(gt.shape) < 0.5, 0.5, rng.uniform(0, 0.35, gt.shape)).astype(np.float32)
    hit = (gt > 0) & (rng.random(gt.shape) < 0.8)
    rec[hit] = rng.uniform(0.6, 1.0, hit.sum())
    return gt, np.roll(rec, 1, axis=1)


def test_where_pot_converges_both_solvers_equal_pot(rng):
    """Same fixed point, same start, same stop test: where POT stops before its cap the
    converged solver stops at the same iteration with POT's value."""
    gt, rec = branches(rng, 8, 6)
    a, b = transport_histograms(rec, "occ"), transport_histograms(gt, "occ")
    Mc = cost_matrix(6)
    vals, iters, ok = sinkhorn_converged_cuboids(a, b)
    pot_vals, state = sinkhorn_cuboids(a, b)
    for i in range(len(a)):
        ref, log = ot.sinkhorn2(a[i], b[i], Mc, 1.0, log=True)
        assert log["niter"] + 1 < POT_MAX_ITER  # POT converged here
        assert vals[i] == pytest.approx(ref, rel=1e-9, abs=1e-12)
        assert pot_vals[i] == pytest.approx(ref, rel=1e-9, abs=1e-12)
        assert iters[i] == log["niter"] + 1 == state.iterations[i]
    assert ok.all()


def test_tight_tolerance_reaches_pots_fully_converged_value(rng):
    """An independent converged reference: ot.sinkhorn2 with no practical cap, stopThr 1e-13."""
    gt, rec = branches(rng, 6, 5)
    a, b = transport_histograms(rec, "free"), transport_histograms(gt, "free")
    vals, _, ok = sinkhorn_converged_cuboids(a, b, tol=1e-13)
    assert ok.all()
    scaled, _, ok3 = sinkhorn_converged_cuboids(a, b, tol=1e-13, stages=3)  # ε = 8, 4, 2, then 1
    assert ok3.all()
    for i in range(len(a)):
        ref = ot.sinkhorn2(a[i], b[i], cost_matrix(5), 1.0, numItermax=10**6, stopThr=1e-13)
        assert vals[i] == pytest.approx(ref, rel=1e-9, abs=1e-12)
        assert scaled[i] == pytest.approx(ref, rel=1e-9, abs=1e-12)


def test_the_safety_cap_is_reported_not_hidden():
    h = transport_histograms(corners(), "occ")
    _, iters, ok = sinkhorn_converged_cuboids(h, h, max_iter=50)
    assert iters[0] == 50 and not ok[0]


def test_a_map_equal_to_its_reference_gets_the_entropic_optimum_past_pots_cap():
    h = transport_histograms(corners(), "occ")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        capped, log = ot.sinkhorn2(h[0], h[0], cost_matrix(10), 1.0, log=True)
    assert log["niter"] + 1 == POT_MAX_ITER  # POT stops at its cap, unconverged
    vals, iters, ok = sinkhorn_converged_cuboids(h, h)
    assert ok[0] and POT_MAX_ITER < iters[0] < 10 * POT_MAX_ITER  # ran on, and stopped on the tolerance
    # at POT's tolerance 1e-9 the value is the optimum to ~1e-9 of its own size ...
    assert vals[0] == pytest.approx(CORNERS_OPTIMUM, rel=2e-6)
    assert abs(capped - CORNERS_OPTIMUM) > 10 * abs(vals[0] - CORNERS_OPTIMUM)
    # ... and, run to 1e-13, equal to it (never stopping early, e.g. on a stalled error)
    tight, it2, ok2 = sinkhorn_converged_cuboids(h, h, tol=1e-13)
    assert ok2[0] and it2[0] > iters[0]
    assert tight[0] == pytest.approx(CORNERS_OPTIMUM, rel=1e-9)
    assert CONVERGED_TOL == 1e-9


def test_compute_metrics_solver_option(rng):
    gt, rec = branches(rng, 4, 10)
    gt = np.concatenate([gt, corners()])
    rec = np.concatenate([rec, np.where(corners() > 0, 1.0, 0.0).astype(np.float32)])  # = its reference
    pot = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=True)
    explicit = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=True, wd_solver="pot")
    for c in pot:
        np.testing.assert_array_equal(pot[c], explicit[c])
    conv = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=True, wd_solver="converged")
    assert sorted(conv) == sorted(pot)
    assert pot["wd_occ_iter"][-1] == POT_MAX_ITER and conv["wd_occ_iter"][-1] > POT_MAX_ITER
    assert conv["wd_occ"][-1] == pytest.approx(CORNERS_OPTIMUM, rel=2e-6)
    done = pot["wd_occ_iter"] < POT_MAX_ITER
    np.testing.assert_allclose(conv["wd_occ"][done], pot["wd_occ"][done], rtol=1e-9)
    with pytest.raises(ConfigError, match="wd_solver must be one of pot, converged"):
        M.compute_metrics(gt, rec, 0.1, metrics=("wd",), wd_solver="exact")


def test_cuboids_too_large_for_the_shifted_sums_are_refused():
    h = transport_histograms(corners(16), "occ")
    with pytest.raises(MetricsError, match="smaller cuboid or a larger regularisation"):
        sinkhorn_converged_cuboids(h, h)


def _corner_grids():
    ref = corners()[0]
    mp = np.where(ref > 0, 1.0, 0.0).astype(np.float32)  # the map equals its reference
    key = np.array([KEY_OFFSET] * 3)
    return VoxelGrid(mp, 0.1, key, kind="probability"), VoxelGrid(ref, 0.1, key, kind="binary")


def test_evaluate_counts_and_warns_about_capped_solves():
    import mapqual

    mp, ref = _corner_grids()
    told = []
    res = mapqual.evaluate(mp, ref, metrics="wd", on_warning=told.append)
    assert res.counts["observed_u_occ"] == 1 and res.counts["observed_u_occ_wd_occ_at_iteration_cap"] == 1
    assert any("wd_occ: 1 of 1" in t and "--wd-solver converged" in t for t in told)
    conv = mapqual.evaluate(mp, ref, metrics="wd", wd_solver="converged", on_warning=told.append)
    assert conv.counts["observed_u_occ_wd_occ_at_iteration_cap"] == 0
    assert conv.parameters["wd_solver"] == "converged"
    assert conv.table["wd_occ"][0] == pytest.approx(CORNERS_OPTIMUM, rel=2e-6)
    assert conv.table["wd_occ_iter"][0] > POT_MAX_ITER
    with pytest.raises(ConfigError, match="wd_solver must be one of"):
        mapqual.evaluate(mp, ref, metrics="wd", wd_solver="exact")


def test_eval_metrics_cli_wd_solver(tmp_path):
    from mapqual.formats.products.grid_npz import save_grid_npz
    from mapqual_cli.main import cli

    mp, ref = _corner_grids()
    save_grid_npz(mp, tmp_path / "map.npz")
    save_grid_npz(ref, tmp_path / "ref.npz")
    base = ["eval-metrics", "--map", str(tmp_path / "map.npz"), "--reference", str(tmp_path / "ref.npz")]
    base += ["--metrics", "wd", "--no-plots"]
    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "pot")])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "pot" / "summary.json").read_text())
    assert summary["counts"]["observed_u_occ_wd_occ_at_iteration_cap"] == 1
    assert any("--wd-solver converged" in w for w in summary["warnings"])
    assert "--wd-solver converged" in r.output
    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "conv"), "--wd-solver", "converged"])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "conv" / "summary.json").read_text())
    assert summary["parameters"]["wd_solver"] == "converged"
    assert summary["counts"]["observed_u_occ_wd_occ_at_iteration_cap"] == 0
    assert not any("iteration" in w for w in summary["warnings"])
    r = CliRunner().invoke(cli, base + ["-o", str(tmp_path / "bad"), "--wd-solver", "exact"])
    assert r.exit_code == 2 and "'exact' is not one of 'pot', 'converged'" in r.output


def test_degradation_states_with_the_converged_solver(rng):
    """degrade-study's per-state WD with wd_solver="converged": each state as POT run without
    its cap (ot.sinkhorn2, numItermax 10^5), float32 as the study stores it."""
    from mapqual.core.degradation.degrade import evaluate_states

    gt, _ = branches(rng, 1, 5)
    states = np.repeat(gt.astype(np.float32), 4, axis=0)
    for s in range(1, 4):  # cumulative edits: free some occupied voxels, occupy some free ones
        states[s:, rng.integers(0, 5), rng.integers(0, 5), rng.integers(0, 5)] = s % 2
    out = evaluate_states(gt[0], states, {"res": 0.2, "metrics": ("wd_occ",), "wd_solver": "converged"})
    b = transport_histograms(gt, "occ")[0]
    ref = [
        ot.sinkhorn2(transport_histograms(st[None], "occ")[0], b, cost_matrix(5), 1.0, numItermax=10**5)
        for st in states
    ]
    np.testing.assert_allclose(out["wd_occ"], np.asarray(ref, np.float32), rtol=1e-6)
