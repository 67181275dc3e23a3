"""COV, ACC, AHD and F-score against brute-force nearest neighbours from scipy's cKDTree."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mapqual.core.quality import metrics as M

RES = 0.1


def random_cuboids(rng, k, n, fill_gt=(0.01, 0.3), fill_rec=(0.0, 0.4)):
    """Mixed densities: sparse branches and denser blobs, rec a noisy copy plus clutter."""
    gt = np.zeros((k, n, n, n), np.float32)
    rec = np.full((k, n, n, n), 0.5, np.float32)
    for c in range(k):
        fg = rng.uniform(*fill_gt)
        gt[c] = rng.random((n, n, n)) < fg
        r = np.where(rng.random((n, n, n)) < 0.6, rng.uniform(0.0, 0.3, (n, n, n)), 0.5)
        keep = (gt[c] > 0) & (rng.random((n, n, n)) < 0.7)
        r[keep] = rng.uniform(0.75, 1.0, keep.sum())
        clutter = rng.random((n, n, n)) < rng.uniform(*fill_rec) * 0.2
        r[clutter] = rng.uniform(0.5, 1.0, clutter.sum())
        rec[c] = np.roll(r, rng.integers(-1, 2), axis=rng.integers(0, 3))
    # a few special cases: empty U_rec, one voxel each
    gt[0] = 0
    gt[0, 2, 3, 1] = 1
    rec[0] = 0.2
    rec[1] = np.where(rec[1] > 0.8, 0.3, rec[1])
    return gt, rec


def centres(mask, res=RES):
    return (np.argwhere(mask) + 0.5) * res


def reference_surface(gt, rec, p, d_r):
    """COV, ACC, AHD per cuboid from cKDTree queries on voxel centres (metres)."""
    out = []
    n = gt.shape[1]
    diag = n * RES * math.sqrt(3)
    for g, r in zip(gt, rec):
        G, R = centres(g > 0.5), centres(r.astype(np.float64) > p)
        if len(G) and len(R):
            d_sp = cKDTree(R).query(G)[0]
            d_ps = cKDTree(G).query(R)[0]
            cov = np.mean(d_sp <= d_r + 1e-9)
            acc = np.mean(d_ps <= d_r + 1e-9)
            ahd = max(d_ps.mean(), d_sp.mean())
        else:
            cov, acc, ahd = 0.0, 0.0, diag
        out.append((cov, acc, ahd))
    return np.array(out)


@pytest.mark.parametrize("n", [10, 6])
def test_cov_acc_ahd_match_ckdtree(rng, n):
    gt, rec = random_cuboids(rng, 40, n)
    for p in (0.7, 0.8):
        for d_r in (0.05, 0.1, 0.15, 0.25):
            cov, acc = M.cov_acc(gt, rec, RES, p, d_r, observed=True)
            ref = reference_surface(gt, rec, p, d_r)
            np.testing.assert_allclose(cov, ref[:, 0], atol=1e-12)
            np.testing.assert_allclose(acc, ref[:, 1], atol=1e-12)
        a = M.ahd(gt, rec, RES, p, observed=True)
        np.testing.assert_allclose(a, ref[:, 2], rtol=1e-12, atol=1e-12)


def test_dense_and_sparse_targets_both_exact(rng):
    """Large target sets use the offset scan, small ones the list scan: both exact."""
    n = 10
    gt = np.zeros((3, n, n, n), np.float32)
    rec = np.full((3, n, n, n), 0.1, np.float32)
    gt[0] = rng.random((n, n, n)) < 0.5  # dense target for rec -> gt
    rec[0][rng.random((n, n, n)) < 0.02] = 0.9  # sparse target for gt -> rec
    gt[1, 0, 0, 0] = 1  # one gt voxel in a corner, rec at the far side
    rec[1, 9, 9, 9] = 0.95
    rec[1, 9, 8, 9] = 0.95
    gt[2] = 1
    rec[2] = 0.9
    ref = reference_surface(gt, rec, 0.8, 0.15)
    np.testing.assert_allclose(M.ahd(gt, rec, RES, 0.8, observed=True), ref[:, 2], rtol=1e-12)
    cov, acc = M.cov_acc(gt, rec, RES, 0.8, 0.15, observed=True)
    np.testing.assert_allclose(cov, ref[:, 0])
    np.testing.assert_allclose(acc, ref[:, 1])
    assert ref[1, 2] == pytest.approx((math.sqrt(243) + math.sqrt(226)) / 2 * RES)


def test_shifted_by_one_voxel_hand_computed():
    n = 10
    gt = np.zeros((1, n, n, n), np.float32)
    rec = np.full((1, n, n, n), 0.1, np.float32)
    gt[0, 4, 4, 4] = 1
    rec[0, 5, 4, 4] = 0.9
    assert M.ahd(gt, rec, RES)[0] == pytest.approx(0.1)
    assert M.cov_acc(gt, rec, RES, 0.8, 0.05) == (pytest.approx([0.0]), pytest.approx([0.0]))
    cov, acc = M.cov_acc(gt, rec, RES, 0.8, 0.1)  # d_r = res: the face neighbour registers
    assert cov[0] == 1.0 and acc[0] == 1.0
    out = M.compute_metrics(gt, rec, RES, (0.8,), (0.05, 0.15), metrics=("cov", "acc", "fscore"))
    assert out["fscore@0.8@0.05"][0] == 0.0 and out["fscore@0.8@0.15"][0] == 1.0


def test_empty_reconstruction_gets_worst_case():
    n = 10
    gt = np.zeros((1, n, n, n), np.float32)
    gt[0, 1:4, 2, 2] = 1
    rec = np.zeros_like(gt)  # observed (all free), U_rec empty
    cov, acc = M.cov_acc(gt, rec, RES)
    assert cov[0] == 0.0 and acc[0] == 0.0
    assert M.ahd(gt, rec, RES)[0] == pytest.approx(n * RES * math.sqrt(3))


def test_fscore_is_harmonic_mean(rng):
    gt, rec = random_cuboids(rng, 20, 8)
    out = M.compute_metrics(gt, rec, RES, (0.8,), (0.15,), metrics=("cov", "acc", "fscore"), observed=True)
    c, a = out["cov@0.8@0.15"], out["acc@0.8@0.15"]
    expected = np.where(c + a > 0, 2 * c * a / np.where(c + a > 0, c + a, 1), 0.0)
    np.testing.assert_allclose(out["fscore@0.8@0.15"], expected)
