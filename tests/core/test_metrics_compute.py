"""compute_metrics (all columns, worst cases, hand-made cuboids) and evaluate_cuboids (Algorithm 1)."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.special import rel_entr
from sklearn.metrics import cohen_kappa_score

from mapqual.core.base.errors import MetricsError
from mapqual.core.quality import metrics as M
from mapqual.core.quality.cuboids import CuboidSet

RES = 0.1
N10 = 1000
DIAG = 10 * RES * math.sqrt(3)


def tree_cuboids(rng, k=12, n=10):
    gt = np.zeros((k, n, n, n), np.float32)
    for c in range(k):
        p = rng.integers(0, n, 3)
        for _ in range(rng.integers(5, 40)):
            p = np.clip(p + rng.integers(-1, 2, 3), 0, n - 1)
            gt[c][tuple(p)] = 1
    rec = np.where(rng.random(gt.shape) < 0.4, 0.5, rng.uniform(0.0, 0.3, gt.shape)).astype(np.float32)
    hit = (gt > 0) & (rng.random(gt.shape) < 0.75)
    rec[hit] = rng.uniform(0.7, 1.0, hit.sum())
    return gt, np.roll(rec, rng.integers(-1, 2), axis=2)


def test_columns_and_independent_values(rng):
    gt, rec = tree_cuboids(rng)
    ps, ds = (0.7, 0.8), (0.05, 0.15)
    out = M.compute_metrics(gt, rec, RES, ps, ds, metrics="all", observed=True)
    cols = M.metric_columns("all", ps, ds)
    assert set(out) == set(cols) | {"n_gt", "n_rec@0.7", "n_rec@0.8", "wd_occ_iter", "wd_free_iter"}
    assert "cov@0.7@0.15" in cols and "ahd@0.8" in cols and "kap@0.7" in cols and "wd_free" in cols
    for c in range(len(gt)):
        G = (np.argwhere(gt[c] > 0.5) + 0.5) * RES
        for p in ps:
            R = (np.argwhere(rec[c].astype(np.float64) > p) + 0.5) * RES
            assert out[f"n_rec@{p:g}"][c] == len(R)
            if len(R):
                dsp, dps = cKDTree(R).query(G)[0], cKDTree(G).query(R)[0]
                a = max(dsp.mean(), dps.mean())
                for d in ds:
                    assert out[f"cov@{p:g}@{d:g}"][c] == pytest.approx(np.mean(dsp <= d))
                    assert out[f"acc@{p:g}@{d:g}"][c] == pytest.approx(np.mean(dps <= d))
            else:
                a = DIAG
            assert out[f"ahd@{p:g}"][c] == pytest.approx(a, rel=1e-12)
            k = cohen_kappa_score((gt[c] > 0.5).ravel(), (rec[c].astype(np.float64) > p).ravel())
            assert out[f"kap@{p:g}"][c] == pytest.approx(k, rel=1e-12)
            pr = np.clip(rec[c].astype(np.float64), 1e-12, 1 - 1e-12)
            g = np.clip(gt[c].astype(np.float64), 1e-12, 1 - 1e-12)
            dk = (rel_entr(pr, g) + rel_entr(1 - pr, 1 - g)).sum()
            combined = 0.5 * a / DIAG + 0.5 * dk / (N10 * math.log((1 - 1e-12) / 1e-12))
            assert out[f"ahd_dkl@{p:g}"][c] == pytest.approx(combined, rel=1e-9)
        assert out["n_gt"][c] == (gt[c] > 0.5).sum()
        assert out["l1"][c] == pytest.approx(rec[c].astype(np.float64).sum(), rel=1e-9)


def test_identical_cuboid_is_perfect(rng):
    gt, _ = tree_cuboids(rng, 2)
    out = M.compute_metrics(gt, gt.copy(), RES, metrics="cov,acc,ahd,kap,dkl,fscore")
    assert np.all(out["cov@0.8@0.05"] == 1) and np.all(out["acc@0.8@0.05"] == 1)
    assert np.all(out["ahd@0.8"] == 0) and np.all(out["kap@0.8"] == 1) and np.all(out["fscore@0.8@0.05"] == 1)
    assert np.all(np.abs(out["dkl"]) < 1e-9)


def test_all_unknown_cuboid_gets_every_worst_case(rng):
    gt, _ = tree_cuboids(rng, 1)
    rec = np.full_like(gt, 0.5)
    out = M.compute_metrics(gt, rec, RES, metrics="all")
    g = np.clip(gt[0].astype(np.float64), 1e-12, 1 - 1e-12)
    dkl_worst = np.sum(0.5 * np.log(0.5 / g) + 0.5 * np.log(0.5 / (1 - g)))
    expected = {
        "cov@0.8@0.05": 0.0,
        "acc@0.8@0.05": 0.0,
        "fscore@0.8@0.05": 0.0,
        "ahd@0.8": DIAG,
        "kap@0.8": -1.0,
        "dkl": dkl_worst,
        "wd_occ": 243.0,
        "wd_free": 243.0,
        "l1": 500.0,
    }
    for k, v in expected.items():
        assert out[k][0] == pytest.approx(v, rel=1e-12), k
    assert out["n_gt"][0] == (gt[0] > 0).sum() and out["n_rec@0.8"][0] == 0
    forced = M.compute_metrics(
        gt, rec, RES, metrics=("kap", "l1"), observed=True
    )  # observed forced: true values
    assert forced["kap@0.8"][0] == 0.0 and forced["l1"][0] == 500.0


def test_warm_start_holder_keeps_values(rng):
    gt, rec = tree_cuboids(rng, 4, 6)
    ws = M.WarmStart()
    cold = M.compute_metrics(gt, rec, RES, metrics=("wd",), observed=True)
    first = M.compute_metrics(gt, rec, RES, metrics=("wd",), observed=True, wd_state=ws)
    rec[:, 0, 0, 0] = 0.95
    again = M.compute_metrics(gt, rec, RES, metrics=("wd",), observed=True, wd_state=ws)
    cold2 = M.compute_metrics(gt, rec, RES, metrics=("wd",), observed=True)
    np.testing.assert_allclose(first["wd_occ"], cold["wd_occ"], rtol=1e-6)
    np.testing.assert_allclose(again["wd_occ"], cold2["wd_occ"], rtol=1e-6)
    assert set(ws.states) == {"wd_occ", "wd_free"}


def test_bad_inputs():
    gt = np.zeros((2, 4, 4, 4), np.float32)
    with pytest.raises(MetricsError, match="unknown metric"):
        M.compute_metrics(gt, gt, RES, metrics="cov,hausdorff")
    with pytest.raises(MetricsError, match="occupancy thresholds"):
        M.compute_metrics(gt, gt, RES, occ_thresholds=(1.5,))
    with pytest.raises(MetricsError, match="registration distances"):
        M.compute_metrics(gt, gt, RES, reg_dists=(-0.1,))
    with pytest.raises(MetricsError, match="no NaN"):
        M.compute_metrics(gt, np.full_like(gt, np.nan), RES)
    with pytest.raises(MetricsError, match="differ in shape"):
        M.compute_metrics(gt, gt[:1], RES)
    with pytest.raises(MetricsError, match=r"\(K, n, n, n\)"):
        M.compute_metrics(gt[:, :2], gt[:, :2], RES)
    with pytest.raises(MetricsError, match="observed mask"):
        M.compute_metrics(gt, gt, RES, observed=np.ones(3, bool))


def test_evaluate_cuboids_follows_algorithm_1(rng):
    gt, rec = tree_cuboids(rng, 6)
    gt[4:] = 0  # U_empty
    rec[3] = 0.5  # unobserved U_occ
    rec[5] = 0.5  # unobserved U_empty
    cs = CuboidSet(gt, rec, np.array([[i, 0, 0] for i in range(6)]), RES, 1.0)
    done = []
    table = M.evaluate_cuboids(cs, (0.8,), (0.05,), progress=done.append, chunk=2)
    assert sum(done) == 6
    assert np.isnan(table["l1"][:4]).all() and np.isfinite(table["l1"][4:]).all()
    assert np.isnan(table["ahd@0.8"][4:]).all() and np.isfinite(table["ahd@0.8"][:4]).all()
    assert (
        table["ahd@0.8"][3] == pytest.approx(DIAG) and table["kap@0.8"][3] == -1 and table["wd_occ"][3] == 243
    )
    assert table["l1"][5] == 500.0 and table["l1"][4] == pytest.approx(
        rec[4].astype(np.float64).sum(), rel=1e-9
    )
    assert table["n_rec@0.8"].tolist() == [(r.astype(np.float64) > 0.8).sum() for r in rec]
    stats = M.summarize({"ahd@0.8": table["ahd@0.8"], "l1": table["l1"]}, cs.occ, cs.observed)
    assert stats["ahd@0.8"]["count"] == 3 and stats["l1"]["count"] == 1
    assert stats["ahd@0.8"]["median"] == pytest.approx(np.median(table["ahd@0.8"][:3]))
    with pytest.raises(MetricsError, match="reference-only"):
        M.evaluate_cuboids(CuboidSet(gt, None, cs.index, RES, 1.0))
