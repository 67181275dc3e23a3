"""WD_occ / WD_free against POT (ot.sinkhorn2, ot.emd2, ot.unbalanced), warm starts, chains."""

import warnings

import numpy as np
import ot
import pytest
from scipy.stats import spearmanr

from mapqual.core.base.errors import MetricsError
from mapqual.core.quality import metrics as M
from mapqual.core.quality.sinkhorn import (
    cost_matrix,
    sinkhorn_cuboids,
    sinkhorn_unbalanced_cuboids,
    transport_histograms,
)


def pot_histogram(c, kind):
    v = c.astype(np.float64).ravel()  # index i·n² + j·n + k
    h = np.maximum(2 * v - 1, 0) if kind == "occ" else np.maximum(1 - 2 * v, 0)
    h = h + 1e-6
    return h / h.sum()


def pot_cost(n):
    idx = np.array([(i, j, k) for i in range(n) for j in range(n) for k in range(n)], float)
    return ((idx[:, None] - idx[None]) ** 2).sum(-1)


def branches(rng, k, n, steps=(3, 25)):
    gt = np.zeros((k, n, n, n), np.float32)
    for c in range(k):
        p = rng.integers(0, n, 3)
        for _ in range(rng.integers(*steps)):
            p = np.clip(p + rng.integers(-1, 2, 3), 0, n - 1)
            gt[c][tuple(p)] = 1
    rec = np.where(rng.random(gt.shape) < 0.5, 0.5, rng.uniform(0, 0.35, gt.shape)).astype(np.float32)
    hit = (gt > 0) & (rng.random(gt.shape) < 0.8)
    rec[hit] = rng.uniform(0.6, 1.0, hit.sum())
    rec = np.roll(rec, 1, axis=1)
    return gt, rec


def test_histograms_and_cost_matrix_follow_the_thesis(rng):
    c = rng.random((2, 4, 4, 4)).astype(np.float32)
    for kind in ("occ", "free"):
        np.testing.assert_allclose(transport_histograms(c, kind)[1], pot_histogram(c[1], kind), rtol=1e-15)
    np.testing.assert_array_equal(cost_matrix(5), pot_cost(5))
    assert cost_matrix(10).max() == 243


@pytest.mark.parametrize("kind", ["occ", "free"])
def test_wd_equals_pot_sinkhorn2(rng, kind):
    gt, rec = branches(rng, 10, 5)
    M5 = pot_cost(5)
    got, state = M.wasserstein(gt, rec, kind=kind, observed=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # POT warns when it hits 1000 iterations; so do we, silently
        ref = np.array(
            [ot.sinkhorn2(pot_histogram(r, kind), pot_histogram(g, kind), M5, 1.0) for g, r in zip(gt, rec)]
        )
    np.testing.assert_allclose(got, ref, rtol=1e-6)
    assert np.max(np.abs(got - ref) / ref) < 1e-9  # in practice, same iterates
    assert (state.iterations >= 1).all() and (state.iterations <= 1000).all()


def test_wd_n10_equals_pot_and_column_names(rng):
    gt, rec = branches(rng, 1, 10)
    out = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=True)
    assert sorted(out) == ["n_gt", "n_rec@0.8", "wd_free", "wd_free_iter", "wd_occ", "wd_occ_iter"]
    ref = ot.sinkhorn2(pot_histogram(rec[0], "occ"), pot_histogram(gt[0], "occ"), cost_matrix(10), 1.0)
    assert out["wd_occ"][0] == pytest.approx(ref, rel=1e-6)


def test_n10_vector_passes_equal_numpy(rng):
    """The hand-vectorised n = 10 pass (and the one with the division fused in) against
    numpy's tensordot: one axis product with the layout rotated, for symmetric kernels."""
    from numba import njit
    from numba.core.errors import TypingError

    from mapqual.core.quality.sinkhorn import _axis_kernels, _pass10, _scale_apply, _scale_pass10

    @njit
    def run(x, out, p):
        _pass10(x, out, p)

    @njit
    def run_scaled(num, den, x, out, p):
        _scale_pass10(num, den, x, out, p)

    @njit
    def half_step(num, den, x, out, p, alpha):  # x = num / den (or over-relaxed), out = K x; the check
        t1, t2, acc = np.empty(1000), np.empty(1000), np.empty(1)
        return _scale_apply(num, den, x.copy(), x, out, p, t1, t2, acc, 10, alpha)

    k1, d1 = _axis_kernels(10, 1.0)
    for p in (k1, d1, (lambda s: s + s.T)(rng.random((10, 10)))):
        x = rng.random(1000) * 10.0 ** rng.integers(-8, 3, 1000)
        out = np.empty(1000)
        run(x, out, p)
        ref = np.tensordot(p, x.reshape(10, 10, 10), axes=(1, 0)).transpose(1, 2, 0).ravel()  # out[j, k, i]
        np.testing.assert_allclose(out, ref, rtol=1e-13)
        num, den = rng.random(1000), rng.random(1000) + 0.5
        xs, out2 = np.empty(1000), np.empty(1000)
        run_scaled(num, den, xs, out2, p)
        np.testing.assert_array_equal(xs, num / den)  # IEEE division, as _scale
        run(num / den, out, p)
        np.testing.assert_array_equal(out2, out)
    # the finiteness check of a half-step (out[0] of K x): one infinite or NaN entry anywhere is seen
    num, den = rng.random(1000), rng.random(1000) + 0.5
    for alpha in (0.0, 0.6):
        x, out = np.full(1000, 1e-3), np.empty(1000)
        assert half_step(num, den, x, out, k1, alpha) == 0.0 and np.isfinite(out).all()
        for q in (0, 999, 123, 501, 90, 909):
            for bad_den, bad_num in ((0.0, num[q]), (den[q], np.nan), (np.inf, np.inf)):
                d2, n2 = den.copy(), num.copy()
                d2[q], n2[q] = bad_den, bad_num
                x = np.full(1000, 1e-3)
                assert np.isnan(half_step(n2, d2, x, out, k1, alpha)), (alpha, q, bad_den, bad_num)
                assert not np.isfinite(x[q]) and not np.isfinite(out).any()
    with pytest.raises(TypingError, match="C-contiguous float64"):
        run(np.zeros(2000)[::2], np.empty(1000), k1)


def test_n10_cuboids_equal_pot_with_its_iteration_counts(rng):
    gt, rec = branches(rng, 3, 10, steps=(20, 80))
    out = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=True)
    M10 = cost_matrix(10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for kind in ("occ", "free"):
            for c in range(len(gt)):
                val, log = ot.sinkhorn2(
                    pot_histogram(rec[c], kind), pot_histogram(gt[c], kind), M10, 1.0, log=True
                )
                assert out[f"wd_{kind}"][c] == pytest.approx(val, rel=1e-9)
                assert out[f"wd_{kind}_iter"][c] == log["niter"] + 1


def test_warm_start_equals_pot_warmstart(rng):
    gt, rec = branches(rng, 6, 5)
    M5 = pot_cost(5)
    _, st = M.wasserstein(gt, rec, observed=True)
    rec2 = rec.copy()
    rec2[:, 1, 2, 3] = 1.0
    got, st2 = M.wasserstein(gt, rec2, warm=st, observed=True)
    for i in range(len(gt)):
        ref = ot.sinkhorn2(
            pot_histogram(rec2[i], "occ"),
            pot_histogram(gt[i], "occ"),
            M5,
            1.0,
            warmstart=(np.log(st.u[i]), np.log(st.v[i])),
        )
        assert got[i] == pytest.approx(ref, rel=1e-9)


def test_accelerated_chain_agrees_with_pot_and_needs_fewer_iterations(rng):
    """Consecutive one-voxel edits (degradation study): chained, over-relaxed solves."""
    n = 6
    gt, _ = branches(rng, 1, n, steps=(15, 16))
    perm = rng.permutation(n**3)
    states = [gt[0].copy()]
    for i in range(30):
        s = states[-1].copy()
        s.flat[perm[i]] = [1.0, 0.0, 0.5, 0.9][i % 4]
        states.append(s)
    states = np.array(states)
    gts = np.broadcast_to(gt, states.shape)
    plain = M.compute_metrics(gts, states, 0.1, metrics=("wd",), observed=True)
    fast = M.compute_metrics(gts, states, 0.1, metrics=("wd",), observed=True, wd_chain=True)
    Mn = pot_cost(n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in (0, 7, 19, 30):
            ref, log = ot.sinkhorn2(
                pot_histogram(states[i], "occ"), pot_histogram(gt[0], "occ"), Mn, 1.0, log=True
            )
            assert plain["wd_occ"][i] == pytest.approx(ref, rel=1e-9)
            if log["niter"] < 999:  # POT converged: both meet the same marginal tolerance
                assert fast["wd_occ"][i] == pytest.approx(ref, rel=1e-6)
    a = transport_histograms(states, "occ")
    b = transport_histograms(gts, "occ")
    _, s_plain = sinkhorn_cuboids(a, b)
    _, s_fast = sinkhorn_cuboids(a, b, chain=True, accelerate=True)
    assert s_fast.iterations.sum() < 0.7 * s_plain.iterations.sum()


def test_wd_trends_follow_exact_emd():
    """One occupied voxel moved away: the entropic cost grows with the exact EMD (emd2)."""
    n = 6
    gt = np.zeros((1, n, n, n), np.float32)
    gt[0, 1, 1, 1] = 1
    M6 = pot_cost(n)
    vals, emds = [], []
    for d in range(0, 5):
        rec = np.zeros_like(gt)
        rec[0, 1 + d, 1, 1] = 1
        vals.append(M.wasserstein(gt, rec, observed=True)[0][0])
        emds.append(ot.emd2(pot_histogram(rec[0], "occ"), pot_histogram(gt[0], "occ"), M6))
    assert np.all(np.diff(vals) > 0) and np.all(np.diff(emds) > 0)
    assert np.all(np.array(vals) >= np.array(emds) - 1e-9)  # ⟨γ_reg, M⟩ >= min over couplings


def test_wd_rank_agrees_with_emd_on_random_cuboids(rng):
    gt, rec = branches(rng, 25, 5)
    got, _ = M.wasserstein(gt, rec, observed=True)
    M5 = pot_cost(5)
    emd = [ot.emd2(pot_histogram(r, "occ"), pot_histogram(g, "occ"), M5) for g, r in zip(gt, rec)]
    assert spearmanr(got, emd)[0] > 0.9
    assert np.all(got >= np.array(emd) - 1e-9)


def test_unobserved_cuboid_gets_worst_and_keeps_state(rng):
    gt, rec = branches(rng, 3, 10)
    rec[1] = 0.5
    got, st = M.wasserstein(gt, rec)
    assert got[1] == 243.0
    assert st.iterations[1] == 0 and np.allclose(st.u[1], 1e-3)


def test_unbalanced_matches_pot(rng):
    gt, rec = branches(rng, 4, 5)
    M5 = pot_cost(5)
    for kind in ("occ", "free"):
        got, st = M.wasserstein_unbalanced(gt, rec, kind=kind, observed=True)
        for i in range(len(gt)):
            a = transport_histograms(rec[i : i + 1], kind, normalise=False)[0]
            b = transport_histograms(gt[i : i + 1], kind, normalise=False)[0]
            ref = ot.unbalanced.sinkhorn_unbalanced2(a, b, M5, 1.0, 1.0)
            assert got[i] == pytest.approx(float(ref), rel=1e-6)
    a = transport_histograms(rec, "occ", normalise=False)
    b = transport_histograms(gt, "occ", normalise=False)
    assert np.allclose(
        sinkhorn_unbalanced_cuboids(a, b, reg_m=5.0)[0],
        [ot.unbalanced.sinkhorn_unbalanced2(a[i], b[i], M5, 1.0, 5.0) for i in range(len(a))],
        rtol=1e-6,
    )


def test_bad_inputs_raise():
    with pytest.raises(MetricsError, match="strictly positive"):
        sinkhorn_cuboids(np.zeros((1, 8)), np.ones((1, 8)) / 8)
    with pytest.raises(MetricsError, match="n³"):
        sinkhorn_cuboids(np.ones((1, 7)) / 7, np.ones((1, 7)) / 7)
    with pytest.raises(MetricsError, match="regularisation"):
        sinkhorn_cuboids(np.ones((1, 8)) / 8, np.ones((1, 8)) / 8, reg=0.0)


def test_accelerated_cold_solves_agree_when_pot_converges(rng):
    gt, rec = branches(rng, 12, 5)
    a, b = transport_histograms(rec, "occ"), transport_histograms(gt, "occ")
    exact, st = sinkhorn_cuboids(a, b)
    fast = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=True, wd_accelerate=True)["wd_occ"]
    ok = st.iterations < 1000
    assert ok.sum() >= 6
    np.testing.assert_allclose(fast[ok], exact[ok], rtol=1e-6)


def test_iteration_columns_are_pots_and_flag_its_cap():
    """wd_*_iter = POT's log['niter'] + 1; a sparse corner cuboid where POT's iteration runs
    to its 1000 cap (the value is then its unconverged iterate's, still equal to POT's);
    unobserved cuboids get 0."""
    gt = np.zeros((3, 10, 10, 10), np.uint8)
    rec = np.full((3, 10, 10, 10), 0.12, np.float32)
    for p in [(8, 2, 9), (9, 1, 8), (9, 1, 9), (9, 2, 8), (9, 2, 9)]:  # found on a tree-world map
        gt[0][p] = 1
        rec[0][p] = 0.97
    rec[0][9, 3, 8] = 0.7
    gt[1, 2, 2, 2] = 1
    rec[1, 7, 7, 7] = 0.97
    obs = np.array([True, True, False])
    out = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=obs)
    for kind in ("occ", "free"):
        for c in range(2):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # POT warns when it stops unconverged
                val, log = ot.sinkhorn2(
                    pot_histogram(rec[c], kind), pot_histogram(gt[c], kind), cost_matrix(10), 1.0, log=True
                )
            assert out[f"wd_{kind}_iter"][c] == log["niter"] + 1
            assert out[f"wd_{kind}"][c] == pytest.approx(val, rel=1e-6)
        assert out[f"wd_{kind}_iter"][2] == 0
    assert out["wd_occ_iter"][0] == M.WD_MAX_ITER and out["wd_occ_iter"][1] < M.WD_MAX_ITER


def test_accelerated_values_are_pots_unless_pot_is_unconverged(rng):
    """--wd-accelerate: every value equals POT's sinkhorn2 (1e-6) except where POT stops at
    its cap unconverged and the accelerated solve converged; a solve that does not converge
    accelerated is redone as POT (the corner cuboid: POT's unconverged value and count)."""
    gt, rec = branches(rng, 10, 10)
    corner_gt = np.zeros((1, 10, 10, 10), np.float32)
    corner_rec = np.full((1, 10, 10, 10), 0.12, np.float32)
    for p in [(8, 2, 9), (9, 1, 8), (9, 1, 9), (9, 2, 8), (9, 2, 9)]:
        corner_gt[0][p] = 1
        corner_rec[0][p] = 0.97
    corner_rec[0][9, 3, 8] = 0.7
    gt, rec = np.concatenate([gt, corner_gt]), np.concatenate([rec, corner_rec])
    fast = M.compute_metrics(gt, rec, 0.1, metrics=("wd",), observed=True, wd_accelerate=True)
    for c in range(len(gt)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            val, log = ot.sinkhorn2(
                pot_histogram(rec[c], "occ"), pot_histogram(gt[c], "occ"), cost_matrix(10), 1.0, log=True
            )
        pot_capped = log["niter"] + 1 >= M.WD_MAX_ITER
        if fast["wd_occ_iter"][c] >= M.WD_MAX_ITER:  # not converged accelerated: POT's own solve
            assert fast["wd_occ"][c] == pytest.approx(val, rel=1e-9) and pot_capped
        elif not pot_capped:
            assert fast["wd_occ"][c] == pytest.approx(val, rel=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        val, log = ot.sinkhorn2(
            pot_histogram(rec[-1], "occ"), pot_histogram(gt[-1], "occ"), cost_matrix(10), 1.0, log=True
        )
    assert fast["wd_occ_iter"][-1] == log["niter"] + 1 == M.WD_MAX_ITER  # stagnates accelerated too
    assert fast["wd_occ"][-1] == pytest.approx(val, rel=1e-9)
