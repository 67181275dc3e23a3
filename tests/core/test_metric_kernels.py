"""The compiled screen (input check, observed test, confusion counts), the DKL dictionary
path and the nearest-voxel kernel against plain numpy / SciPy computations."""

import numpy as np
import pytest
from scipy.special import rel_entr

from mapqual.core.base.errors import MetricsError
from mapqual.core.quality import metric_kernels as MK
from mapqual.core.quality import metrics as M
from mapqual.core.quality.cuboids import observed_mask


def _ref_dkl(gt, rec, m=M.SATURATION):
    p = np.clip(rec.reshape(len(rec), -1).astype(np.float64), m, 1 - m)
    g = np.clip(gt.reshape(len(gt), -1).astype(np.float64), m, 1 - m)
    return (rel_entr(p, g) + rel_entr(1 - p, 1 - g)).sum(axis=1)


GT_KINDS = [
    np.float32,
    np.uint8,
]  # uint8 gt with n even takes the 8-wide vector kernels (`_count8`, `_keys8`)


@pytest.mark.parametrize("gt_dtype", GT_KINDS)
@pytest.mark.parametrize("n", [6, 5])  # 216 voxels: vector kernels; 125: the scalar loop
@pytest.mark.parametrize("p", [0.8, 0.7, 0.5, 0.1])
def test_thresholds_on_float32_neighbours_match_float64_comparison(rng, p, n, gt_dtype):
    t = np.float32(p)
    near = np.array(
        [np.nextafter(t, np.float32(0)), t, np.nextafter(t, np.float32(1)), 0.0, 1.0, 0.5], np.float32
    )
    rec = rng.choice(near, (20, n, n, n)).astype(np.float32)
    rec[3] = 0.5  # unobserved
    gt = (rng.random((20, n, n, n)) < 0.3).astype(gt_dtype)
    g2, r2 = gt.reshape(20, -1), rec.reshape(20, -1)
    keys = np.unique(near).view(np.int32)
    for dkl in (
        None,
        M.SATURATION,
    ):  # with DKL and a dictionary of every value, the counts come from the keys
        scr = MK.screen(g2, r2, (p, 0.9), 0.4 + 1e-6, 0.6 - 1e-6, dkl_saturation=dkl, dkl_keys=keys)
        above = r2.astype(np.float64) > p
        np.testing.assert_array_equal(scr.n_rec[:, 0], above.sum(1))
        np.testing.assert_array_equal(scr.tp[:, 0], (above & (g2 > 0.5)).sum(1))
        np.testing.assert_array_equal(scr.n_rec[:, 1], (r2.astype(np.float64) > 0.9).sum(1))
        np.testing.assert_array_equal(scr.n_gt, (g2 > 0.5).sum(1))
        np.testing.assert_array_equal(scr.observed, observed_mask(rec))
        assert not scr.n_bad.any()
        if dkl:
            np.testing.assert_allclose(scr.dkl, _ref_dkl(gt, rec), rtol=1e-11)


@pytest.mark.parametrize("gt_dtype", GT_KINDS)
@pytest.mark.parametrize("n", [4, 3])
def test_screen_counts_invalid_entries_and_observed_edges(n, gt_dtype):
    rec = np.full((6, n, n, n), 0.5, np.float32)
    rec[0, 0, 0, 0] = np.nan
    rec[1, 1, 1, 1] = 1.0000001
    rec[2, 2, 2, 2] = -0.0  # valid
    rec[3, 0, 0, 1] = np.float32(0.4)  # exactly 0.4 in float32 counts as observed
    rec[4, 0, 0, 1] = np.float32(0.41)
    rec[5, 0, 1, 0] = -1e-30  # negative: invalid
    g2 = np.zeros((6, n**3), gt_dtype)
    g2[:, 5] = 1
    scr = MK.screen(g2, rec.reshape(6, -1), (0.8,), 0.4 + 1e-6, 0.6 - 1e-6)
    assert scr.n_bad.tolist() == [1, 1, 0, 0, 0, 1]
    assert scr.observed.tolist()[2:5] == [True, True, False]
    assert scr.n_gt.tolist()[2:5] == [1, 1, 1] and scr.n_rec[2:5, 0].tolist() == [0, 0, 0]
    with pytest.raises(MetricsError, match=r"\[0, 1\]"):
        M.kappa(np.zeros_like(rec, dtype=gt_dtype), rec)
    with pytest.raises(MetricsError, match=r"\[0, 1\]"):
        M.dkl(np.zeros_like(rec, dtype=gt_dtype), rec)
    with pytest.raises(MetricsError, match="at least one occupancy threshold"):
        MK.screen(g2, rec.reshape(6, -1), (), 0.4, 0.6)


@pytest.mark.parametrize("n_keys", range(1, MK._MAX_KEYS + 1))
def test_key_counting_kernel_against_numpy(rng, n_keys):
    """`_keys8` (through `screen` with DKL, uint8 gt): every dictionary size, cuboids fully
    covered (counts from the keys) and with strays (the voxel loop), equal to SciPy's DKL."""
    n, k = 8, 40
    levels = np.sort(rng.choice(np.arange(1, 100), 8, replace=False) / 100.0).astype(np.float32)
    keys = levels[:n_keys]
    rec = rng.choice(keys, (k, n, n, n)).astype(np.float32)
    rec[::3, 0, 0, 0] = levels[-1] if n_keys < 8 else 0.0  # strays outside the dictionary
    gt = (rng.random((k, n, n, n)) < 0.2).astype(np.uint8)
    g2, r2 = gt.reshape(k, -1), rec.reshape(k, -1)
    scr = MK.screen(
        g2, r2, (0.5, float(keys[0])), 0.3, 0.7, dkl_saturation=M.SATURATION, dkl_keys=keys.view(np.int32)
    )
    plain = MK.screen(g2, r2, (0.5, float(keys[0])), 0.3, 0.7)
    for a in ("tp", "n_rec", "n_gt", "n_bad", "observed"):
        np.testing.assert_array_equal(getattr(scr, a), getattr(plain, a), err_msg=a)
    np.testing.assert_array_equal(plain.n_rec[:, 1], (r2 > keys[0]).sum(1))
    np.testing.assert_allclose(scr.dkl, _ref_dkl(gt, rec), rtol=1e-11)


@pytest.mark.parametrize("gt_dtype", GT_KINDS)
def test_dkl_dictionary_path_matches_scipy_with_rare_and_distinct_values(rng, gt_dtype):
    n, k = 10, 60
    gt = (rng.random((k, n, n, n)) < 0.05).astype(gt_dtype)
    levels = np.array([0.12, 0.5, 0.97, 0.7], np.float32)
    rec = rng.choice(levels, (k, n, n, n), p=[0.6, 0.3, 0.07, 0.03]).astype(np.float32)
    rec[rng.random(rec.shape) < 0.001] = 0.85  # rare value: in the dictionary or not, same result
    rec[5] = rng.random((n, n, n))  # one cuboid of all-distinct values (outside any dictionary)
    rec[6, :2] = 0.0
    rec[6, 2:4] = 1.0  # saturation at both ends
    g2, r2 = gt.reshape(k, -1), rec.reshape(k, -1)
    ref = _ref_dkl(gt, rec)
    keys = MK.common_values(r2)
    assert 3 <= len(keys) <= MK._MAX_KEYS
    for kk in (None, keys[:2], np.zeros(0, np.int32)):
        got = MK.dkl_sums(g2, r2, M.SATURATION, keys=kk)
        np.testing.assert_allclose(got, ref, rtol=1e-11)
    fused = MK.screen(g2, r2, (0.8,), 0.4 + 1e-6, 0.6 - 1e-6, dkl_saturation=M.SATURATION).dkl
    np.testing.assert_allclose(fused, ref, rtol=1e-11)


def test_dkl_non_binary_reference_is_summed_per_voxel(rng):
    n, k = 6, 8
    gt = rng.random((k, n, n, n)).astype(np.float32)
    gt[0] = (gt[0] > 0.5).astype(np.float32)
    rec = rng.choice(np.array([0.1, 0.5, 0.9], np.float32), (k, n, n, n)).astype(np.float32)
    np.testing.assert_allclose(M.dkl(gt, rec, observed=True), _ref_dkl(gt, rec), rtol=1e-11)


def test_common_values_gives_up_on_many_distinct_values(rng):
    r2 = rng.random((50, 1000)).astype(np.float32)
    assert len(MK.common_values(r2)) == 0
    r2[:, :950] = 0.5
    assert MK.common_values(r2).view(np.float32).tolist()[0] == 0.5


def test_nearest_counts_large_sets_use_offsets_and_agree_with_brute_force(rng):
    from scipy.spatial import cKDTree

    n, k = 10, 12
    gt = (rng.random((k, n, n, n)) < 0.5).astype(np.float32)  # > _BRUTE_MAX targets
    rec = np.where(rng.random((k, n, n, n)) < 0.4, 0.9, 0.1).astype(np.float32)
    rec[0] = 0.1
    rec[0, 9, 9, 9] = 0.9  # one far query voxel
    gt[0] = 0
    gt[0, 0, 0, 0] = 1
    g2, r2 = gt.reshape(k, -1), rec.reshape(k, -1)
    cnt_sp, cnt_ps, d_sp, d_ps = MK.nearest_counts(g2, r2, 0.8, n, [1.0, 3.0], True)
    for c in range(k):
        G, R = np.argwhere(gt[c] > 0.5), np.argwhere(rec[c] > 0.8)
        dsp, dps = cKDTree(R).query(G)[0], cKDTree(G).query(R)[0]
        assert d_sp[c] == pytest.approx(dsp.sum(), rel=1e-12)
        assert d_ps[c] == pytest.approx(dps.sum(), rel=1e-12)
        assert cnt_sp[c].tolist() == [(dsp <= 1.0 + 1e-9).sum(), (dsp <= np.sqrt(3.0) + 1e-9).sum()]
        assert cnt_ps[c].tolist() == [(dps <= 1.0 + 1e-9).sum(), (dps <= np.sqrt(3.0) + 1e-9).sum()]


def test_uint8_and_float32_references_give_identical_metrics(rng):
    n, k = 10, 30
    gt = (rng.random((k, n, n, n)) < 0.1).astype(np.float32)
    rec = rng.choice(np.array([0.12, 0.5, 0.7, 0.97], np.float32), (k, n, n, n)).astype(np.float32)
    rec[3] = rng.random((n, n, n))
    a = M.compute_metrics(gt, rec, 0.1, (0.7, 0.8), (0.05, 0.15), metrics="all")
    for g in (gt.astype(np.uint8), gt > 0.5):
        b = M.compute_metrics(g, rec, 0.1, (0.7, 0.8), (0.05, 0.15), metrics="all")
        assert a.keys() == b.keys()
        for c in a:
            np.testing.assert_array_equal(a[c], b[c], err_msg=c)
    assert MK.as_gt(gt.astype(np.uint8)).dtype == np.uint8
    # any non-zero uint8 is occupied and saturates to 1 - m in DKL, as 2.0 does in float32
    two = (gt * 2).astype(np.uint8)
    for m in ("kap", "dkl", "cov"):
        x = M.compute_metrics(two, rec, 0.1, metrics=(m,))
        y = M.compute_metrics(two.astype(np.float32), rec, 0.1, metrics=(m,))
        for c in x:
            np.testing.assert_allclose(x[c], y[c], rtol=1e-12, err_msg=c)


def test_oversize_cuboids_are_refused_before_any_pass():
    n = 256  # 2**24 voxels: counts in float32 lanes would no longer be exact
    gt = np.zeros((1, n, n, n), np.uint8)
    rec = np.zeros((1, n, n, n), np.float32)
    calls = (
        lambda: M.kappa(gt, rec),
        lambda: M.dkl(gt, rec),
        lambda: MK.dkl_sums(gt.reshape(1, -1), rec.reshape(1, -1), 1e-12),
    )
    for call in calls:
        with pytest.raises(MetricsError, match=r"2\*\*24"):
            call()


def test_empty_batches_give_empty_columns():
    gt = np.zeros((0, 4, 4, 4), np.uint8)
    rec = np.zeros((0, 4, 4, 4), np.float32)
    out = M.compute_metrics(gt, rec, 0.1, metrics="all")
    assert set(out) >= set(M.metric_columns(M.ALL_METRICS)) and all(v.shape == (0,) for v in out.values())


def test_dkl_sums_refuses_invalid_probabilities():
    g2 = np.zeros((2, 64), np.uint8)
    r2 = np.full((2, 64), 0.5, np.float32)
    r2[1, 3] = np.nan
    with pytest.raises(MetricsError, match=r"\[0, 1\]"):
        MK.dkl_sums(g2, r2, M.SATURATION)


def test_dkl_keys_given_by_the_caller_are_checked_and_deduplicated(rng):
    """Keys outside [0, 1] (or repeated) must not let a cuboid made of them skip the input
    check or be counted twice."""
    n, k = 4, 6
    gt = (rng.random((k, n, n, n)) < 0.3).astype(np.uint8)
    rec = rng.choice(np.array([0.2, 0.9], np.float32), (k, n, n, n)).astype(np.float32)
    g2, r2 = gt.reshape(k, -1), rec.reshape(k, -1)
    keys = np.array([0.2, 0.9, 0.2, 1.5, np.nan], np.float32).view(np.int32)
    np.testing.assert_allclose(MK.dkl_sums(g2, r2, M.SATURATION, keys=keys), _ref_dkl(gt, rec), rtol=1e-11)
    bad = r2.copy()
    bad[2] = 1.5
    with pytest.raises(MetricsError, match=r"\[0, 1\]"):
        MK.dkl_sums(g2, bad, M.SATURATION, keys=keys)
