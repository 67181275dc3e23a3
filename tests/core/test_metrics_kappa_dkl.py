"""KAP against scikit-learn's cohen_kappa_score, DKL against scipy.special, L1 by hand."""

import math
import warnings

import numpy as np
import pytest
from scipy.special import kl_div, rel_entr
from sklearn.metrics import cohen_kappa_score

from mapqual.core.quality import metrics as M

M_SAT = 1e-12


def cuboids(rng, k=25, n=8):
    gt = (rng.random((k, n, n, n)) < rng.uniform(0.02, 0.4, (k, 1, 1, 1))).astype(np.float32)
    rec = rng.random((k, n, n, n)).astype(np.float32)
    rec[rng.random(rec.shape) < 0.3] = 0.5
    rec[rng.random(rec.shape) < 0.1] = 0.0
    rec[rng.random(rec.shape) < 0.1] = 1.0
    rec[1] = np.where(gt[1] > 0, 0.9, 0.1)  # perfect at 0.8
    return gt, rec


def test_kappa_matches_sklearn(rng):
    gt, rec = cuboids(rng)
    for p in (0.7, 0.8):
        got = M.kappa(gt, rec, p, observed=True)
        ref = [
            cohen_kappa_score((g > 0.5).ravel(), (r.astype(np.float64) > p).ravel()) for g, r in zip(gt, rec)
        ]
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert got[1] == pytest.approx(1.0)


def test_kappa_chance_equals_n_is_one():
    n = 6
    gt = np.zeros((3, n, n, n), np.float32)
    rec = np.full((3, n, n, n), 0.1, np.float32)
    gt[1] = 1
    rec[1] = 0.95
    gt[2, 0, 0, 0] = 1  # not constant: ordinary kappa
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.isnan(cohen_kappa_score(gt[0].ravel() > 0.5, rec[0].ravel() > 0.8))  # sklearn: 0/0
    k = M.kappa(gt, rec, 0.8)
    assert k[0] == 1.0 and k[1] == 1.0
    assert k[2] == pytest.approx(cohen_kappa_score(gt[2].ravel() > 0.5, rec[2].ravel() > 0.8))


def test_kappa_shift_hand_computed():
    n = 10
    gt = np.zeros((1, n, n, n), np.float32)
    rec = np.full((1, n, n, n), 0.1, np.float32)
    gt[0, 4, 4, 4] = 1
    rec[0, 5, 4, 4] = 0.9
    f_c = (999 * 999 + 1) / 1000
    assert M.kappa(gt, rec)[0] == pytest.approx((998 - f_c) / (1000 - f_c))


def test_dkl_matches_scipy(rng):
    gt, rec = cuboids(rng)
    got = M.dkl(gt, rec, observed=True)
    p = np.clip(rec.astype(np.float64), M_SAT, 1 - M_SAT).reshape(len(rec), -1)
    g = np.clip(gt.astype(np.float64), M_SAT, 1 - M_SAT).reshape(len(gt), -1)
    ref_rel = (rel_entr(p, g) + rel_entr(1 - p, 1 - g)).sum(axis=1)
    ref_kl = (kl_div(p, g) + kl_div(1 - p, 1 - g)).sum(axis=1)  # same: the extra terms cancel
    np.testing.assert_allclose(got, ref_rel, rtol=1e-9)
    np.testing.assert_allclose(got, ref_kl, rtol=1e-9)
    assert abs(got[1] - ref_rel[1]) < 1e-9


def test_dkl_identical_is_zero_and_unknown_is_worst():
    n = 10
    gt = np.zeros((2, n, n, n), np.float32)
    gt[:, 2:5, 3, 3] = 1
    rec = gt.copy()
    rec[1] = 0.5  # all unknown -> unobserved -> worst case
    d = M.dkl(gt, rec)
    assert abs(d[0]) < 1e-9
    g = np.clip(gt[1].astype(np.float64), M_SAT, 1 - M_SAT)  # saturated as the reference code
    expected = np.sum(0.5 * np.log(0.5 / g) + 0.5 * np.log(0.5 / (1 - g)))
    assert d[1] == pytest.approx(expected, rel=1e-12)
    free_only = 0.5 * math.log(0.5 / M_SAT) + 0.5 * math.log(0.5 / (1 - M_SAT))
    assert d[1] == pytest.approx(n**3 * free_only, rel=1e-6)
    np.testing.assert_allclose(M.dkl_worst(gt), expected, rtol=1e-12)


def test_non_binary_gt_uses_the_general_formula(rng):
    gt = rng.random((4, 5, 5, 5)).astype(np.float32)
    rec = rng.random((4, 5, 5, 5)).astype(np.float32)
    p = np.clip(rec.astype(np.float64), M_SAT, 1 - M_SAT)
    g = np.clip(gt.astype(np.float64), M_SAT, 1 - M_SAT)
    ref = (rel_entr(p, g) + rel_entr(1 - p, 1 - g)).reshape(4, -1).sum(1)
    np.testing.assert_allclose(M.dkl(gt, rec, observed=True), ref, rtol=1e-9)


def test_l1_sum_and_worst_case():
    n = 10
    rec = np.zeros((3, n, n, n), np.float32)
    rec[0, 0, 0, :] = 0.25
    rec[1] = 0.5  # unobserved
    rec[2] = 0.55
    rec[2, 0, 0, 0] = 0.61  # observed again by one voxel
    got = M.l1(rec)
    assert got[0] == pytest.approx(2.5)
    assert got[1] == 500.0
    assert got[2] == pytest.approx(999 * 0.55 + 0.61, rel=1e-6)
