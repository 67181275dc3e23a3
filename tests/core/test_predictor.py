"""Quality predictor: no test-data leakage, agreement with scikit-learn, skops round trip."""

import warnings

import numpy as np
import pytest
from sklearn.ensemble import RandomForestRegressor
from sklearn.metrics import r2_score

from mapqual.core.base.errors import PredictorError
from mapqual.core.stats.predictor import (
    FEATURES,
    QualityPredictor,
    grouped_split_indices,
    quality_classes,
    split_groups,
    split_indices,
    train_quality_models,
)


def _dataset(rng, n=240, worlds=("RECT",)):
    n_obs = rng.integers(1, 60, n).astype(float)
    r_min = rng.uniform(0.5, 20, n)
    n_omega = np.minimum(32, rng.integers(1, 33, n)).astype(float)
    sigma = rng.uniform(0, 0.6, n)
    q = 1.0 / n_obs + 0.02 * r_min - 0.3 * sigma + rng.normal(0, 0.01, n)
    return {
        "set": np.where(np.arange(n) % 2 == 0, "occ", "empty"),
        "quality": q,
        "n_obs": n_obs,
        "r_min": r_min,
        "n_omega": n_omega,
        "sigma_theta": sigma,
        "z": np.where(np.arange(n) % 3 == 0, 1.0, 0.0),
        "world": np.array([worlds[(i // 2) % len(worlds)] for i in range(n)]),
    }


def test_fit_matches_plain_sklearn_forest_on_minmax_scaled_data(rng):
    d = _dataset(rng)
    X = np.column_stack([d[f] for f in FEATURES])
    y = d["quality"]
    pred = QualityPredictor(n_estimators=25, random_state=3).fit(X, y)
    lo, hi = X.min(0), X.max(0)
    Xn = (X - lo) / (hi - lo)
    yn = (y - y.min()) / (y.max() - y.min())
    ref = RandomForestRegressor(n_estimators=25, max_features=3, random_state=3).fit(Xn, yn)
    np.testing.assert_allclose(pred.predict_normalized(X), ref.predict(Xn), rtol=0, atol=1e-12)
    np.testing.assert_allclose(pred.predict(X), ref.predict(Xn) * (y.max() - y.min()) + y.min(), atol=1e-12)
    assert pred.score(X, y) == pytest.approx(r2_score(y, pred.predict(X)), abs=1e-12)


def test_normalisation_fitted_on_training_subset_only(rng):
    d = _dataset(rng, n=200)
    occ = np.flatnonzero(d["set"] == "occ")
    tr, te = split_indices(occ.size, 0.1, seed=7)
    # put extreme values into the TEST rows: they must not move any bound
    for f in FEATURES:
        d[f] = d[f].copy()
        d[f][occ[te]] = 1e6
    d["quality"] = d["quality"].copy()
    d["quality"][occ[te]] = -1e6
    models, reports = train_quality_models(d, sets=("occ",), seed=7, n_estimators=20)
    p = models["all"]["occ"]
    X_tr = np.column_stack([d[f][occ[tr]] for f in FEATURES])
    np.testing.assert_array_equal(p.x_min_, X_tr.min(0))
    np.testing.assert_array_equal(p.x_max_, X_tr.max(0))
    assert p.y_min_ == d["quality"][occ[tr]].min() and p.y_max_ == d["quality"][occ[tr]].max()
    rep = reports[0]
    np.testing.assert_array_equal(rep.test_index, occ[te])
    assert rep.n_train == tr.size == 90 and rep.n_test == te.size == 10
    # the forest is the same whatever the test rows contain
    d2 = dict(d)
    for f in FEATURES:
        d2[f] = d[f].copy()
        d2[f][occ[te]] = -5.0
    models2, _ = train_quality_models(d2, sets=("occ",), seed=7, n_estimators=20)
    np.testing.assert_array_equal(models2["all"]["occ"].predict(X_tr), p.predict(X_tr))


def test_report_contents(rng):
    d = _dataset(rng, n=400)
    models, reports = train_quality_models(d, seed=1, n_estimators=30, n_repeats=3)
    assert {(r.group, r.set) for r in reports} == {("all", "occ"), ("all", "empty")}
    r = reports[0]
    p = models["all"][r.set]
    X_te = np.column_stack([d[f][r.test_index] for f in FEATURES])
    y_te = d["quality"][r.test_index]
    assert r.r2_test == pytest.approx(r2_score(y_te, p.predict(X_te)), abs=1e-10)
    assert r.r2_train > r.r2_test and r.r2_train > 0.8
    assert np.sum(r.confusion) == r.n_test
    assert len(r.importance_mean) == 4
    assert np.all(np.isfinite(r.importance_mean)) and r.importance_mean[FEATURES.index("n_obs")] > 0.05
    rho = np.array(r.spearman)
    assert rho.shape == (4, 4) and np.allclose(np.diag(rho), 1.0)


def test_quality_classes_by_hand():
    v = np.array([0.0, 0.05, 0.1, 0.55, 0.99, 1.0, 1.2, -0.1])
    np.testing.assert_array_equal(quality_classes(v), [0, 0, 1, 5, 9, 9, 9, 0])


def test_z_layer_and_group_by(rng):
    d = _dataset(rng, n=300, worlds=("RECT", "TREES"))
    models, reports = train_quality_models(
        d, seed=0, z_layer=0.0, group_by="world", n_estimators=10, n_repeats=2
    )
    assert set(models) == {"RECT", "TREES"}
    n_layer0_rect_occ = int(np.sum((d["z"] == 0) & (d["world"] == "RECT") & (d["set"] == "occ")))
    rep = [r for r in reports if r.group == "RECT" and r.set == "occ"][0]
    assert rep.n_train + rep.n_test == n_layer0_rect_occ
    with pytest.raises(PredictorError, match="layers present"):
        train_quality_models(d, z_layer=3.0)


def test_bad_inputs_are_clear(rng):
    with pytest.raises(PredictorError, match="non-finite"):
        QualityPredictor().fit(np.array([[1, np.inf, 1, 0.1], [2, 3, 1, 0.2]]), [0.1, 0.2])
    with pytest.raises(PredictorError, match="shape"):
        QualityPredictor().fit(np.zeros((5, 3)), np.zeros(5))
    with pytest.raises(PredictorError, match="not trained"):
        QualityPredictor().predict(np.zeros((1, 4)))
    with pytest.raises(PredictorError, match="test-size"):
        split_indices(10, 1.5, 0)


def test_with_z_feature_and_grid_search(rng):
    d = _dataset(rng, n=120)
    feats = (*FEATURES, "z")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models, reports = train_quality_models(
            d,
            features=feats,
            sets=("occ",),
            grid_search=True,
            cv=2,
            param_grid={"n_estimators": [5, 10], "max_features": [2, 3]},
            n_repeats=2,
        )
    assert reports[0].hyperparameters["n_estimators"] in (5, 10)
    assert len(reports[0].importance_mean) == 5


# -- grouped splits ---------------------------------------------------------------------


def _per_experiment_dataset(rng, n_exp=10, per=40):
    """Quality = an offset of each experiment (unrelated to the viewpoints) + noise; r_min
    names the experiment (a constant per experiment): a forest can memorise it."""
    exp = np.repeat([f"e{i}" for i in range(n_exp)], per)
    offset = np.repeat(rng.normal(0, 1, n_exp), per)
    n = exp.size
    return {
        "experiment": exp,
        "set": np.full(n, "occ"),
        "quality": offset + rng.normal(0, 0.05, n),
        "n_obs": rng.integers(1, 60, n).astype(float),
        "r_min": np.repeat(rng.permutation(n_exp) * 2.0 + 1.0, per),
        "n_omega": rng.integers(1, 33, n).astype(float),
        "sigma_theta": rng.uniform(0, 0.6, n),
        "x": np.tile(np.arange(per) % 8 * 1.0, n_exp),
        "y": np.tile(np.arange(per) // 8 * 1.0, n_exp),
    }


def test_grouped_split_keeps_groups_apart_and_follows_sklearn(rng):
    from sklearn.model_selection import GroupShuffleSplit

    d = _per_experiment_dataset(rng)
    g = split_groups(d, "experiment", 5.0)
    tr, te = grouped_split_indices(g, 0.2, seed=4)
    assert not set(g[tr]) & set(g[te]) and len(set(g[te])) == 2 and tr.size + te.size == g.size
    ref_tr, ref_te = next(GroupShuffleSplit(n_splits=1, test_size=2, random_state=4).split(g, groups=g))
    np.testing.assert_array_equal(te, np.sort(ref_te))
    np.testing.assert_array_equal(tr, grouped_split_indices(g, 0.2, seed=4)[0])  # seeded
    # blocks: (floor(x / B), floor(y / B)) in every experiment; 8 x 5 cuboids of 1 m -> 2 x 2 squares of 4 m
    b = split_groups(d, "block", 4.0)
    assert len(set(b.tolist())) == 2 * 2
    i = np.flatnonzero((d["experiment"] == "e3") & (d["x"] == 5.0) & (d["y"] == 3.0))[0]
    assert b[i] == "1|0"
    tr, te = grouped_split_indices(b, 0.25, seed=0)  # one square out, in all ten experiments
    assert len(set(b[te])) == 1 and len(set(d["experiment"][te])) == 10 and not set(b[tr]) & set(b[te])
    assert split_groups(d, "random", 4.0) is None


def test_grouped_split_reveals_what_a_random_split_hides(rng):
    """A random split scores the forest on experiments it has seen (memorised offsets: high
    R²); holding out whole experiments shows it cannot predict an unseen one."""
    d = _per_experiment_dataset(rng)
    _, rep_random = train_quality_models(d, sets=("occ",), seed=1, n_estimators=30, n_repeats=2)
    _, rep_exp = train_quality_models(
        d, sets=("occ",), seed=1, n_estimators=30, n_repeats=2, split="experiment", test_size=0.3
    )
    assert rep_random[0].r2_test > 0.95
    assert rep_exp[0].r2_test < 0.5
    g = d["experiment"]
    assert not set(g[rep_exp[0].train_index]) & set(g[rep_exp[0].test_index])


def test_grid_search_folds_follow_the_grouped_split(rng):
    """With a grouped split the grid search's folds are grouped too (GroupKFold): on data
    whose quality is a per-block offset named by a feature, ungrouped folds score the
    memorised offsets (high CV R²), grouped folds do not; the score equals scikit-learn's."""
    from sklearn.model_selection import GridSearchCV, GroupKFold

    n_blk, per = 12, 30
    blk = np.repeat(np.arange(n_blk), per)
    X = np.column_stack(
        [
            rng.integers(1, 60, blk.size),
            np.repeat(rng.permutation(n_blk) * 2.0 + 1.0, per),
            rng.integers(1, 33, blk.size),
            rng.uniform(0, 0.6, blk.size),
        ]
    ).astype(float)
    y = np.repeat(rng.normal(0, 1, n_blk), per) + rng.normal(0, 0.05, blk.size)
    order = rng.permutation(blk.size)  # rows shuffled: KFold's contiguous chunks mix the blocks
    X, y, blk = X[order], y[order], blk[order]
    grid = {"n_estimators": [10], "max_features": [2, 3]}
    kw = dict(grid_search=True, param_grid=grid, cv=4, random_state=2)
    grouped = QualityPredictor(**kw).fit(X, y, groups=blk)
    plain = QualityPredictor(**kw).fit(X, y)
    assert grouped.cv_folds_ == "GroupKFold" and plain.cv_folds_ == "KFold"
    assert plain.cv_r2_ > 0.9 and grouped.cv_r2_ < 0.5
    Xn = (X - X.min(0)) / (X.max(0) - X.min(0))
    yn = (y - y.min()) / (y.max() - y.min())
    ref = GridSearchCV(
        RandomForestRegressor(random_state=2, max_features=3), grid, cv=GroupKFold(n_splits=4), scoring="r2"
    ).fit(Xn, yn, groups=blk)
    assert grouped.cv_r2_ == pytest.approx(ref.best_score_, abs=1e-12)
    assert grouped.best_params_["max_features"] == ref.best_params_["max_features"]
    with pytest.raises(PredictorError, match="at least 2 groups in the training part"):
        QualityPredictor(**kw).fit(X, y, groups=np.zeros(blk.size))
    # train_quality_models hands the split's groups to the search
    d = _per_experiment_dataset(rng)
    kw.pop("random_state")
    _, rep = train_quality_models(d, sets=("occ",), split="experiment", test_size=0.3, n_repeats=2, **kw)
    assert rep[0].grid_search["folds"] == "GroupKFold" and rep[0].grid_search["cv_r2"] < 0.5
    _, rep = train_quality_models(d, sets=("occ",), n_repeats=2, **kw)
    assert rep[0].grid_search["folds"] == "KFold"


def test_grouped_split_errors(rng):
    d = _per_experiment_dataset(rng, n_exp=1)
    with pytest.raises(PredictorError, match="at least 2 groups"):
        train_quality_models(d, sets=("occ",), split="experiment", n_estimators=5)
    with pytest.raises(PredictorError, match="--split"):
        split_groups(d, "spatial", 5.0)
    with pytest.raises(PredictorError, match="block-size"):
        split_groups(d, "block", 0.0)
    with pytest.raises(PredictorError, match="experiment"):
        split_groups({"set": np.array(["occ"])}, "experiment", 5.0)
    with pytest.raises(PredictorError, match=r"lacks columns \['x', 'y'\]"):
        split_groups({"set": np.array(["occ"])}, "block", 5.0)


# -- persistence ------------------------------------------------------------------------


def test_skops_round_trip_and_version_warning(rng, tmp_path, monkeypatch):
    from mapqual.formats.products import predictor_file as pf

    d = _dataset(rng)
    models, _ = train_quality_models(d, n_estimators=15, n_repeats=2)
    path = pf.save_predictor(
        models, tmp_path / "model.skops", {"producer": "test", "parameters": {"seed": 0}}
    )
    assert path == tmp_path / "model.skops"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # same versions: no warning
        b = pf.load_predictor(tmp_path)  # a folder resolves to folder/model.skops
    assert b.features == FEATURES and b.provenance["parameters"] == {"seed": 0}
    X = np.column_stack([d[f] for f in FEATURES])
    for s in ("occ", "empty"):
        np.testing.assert_array_equal(b.predictor(None, s).predict(X), models["all"][s].predict(X))
        assert b.predictor("all", s).y_max_ == models["all"][s].y_max_
    with pytest.raises(PredictorError, match="no group"):
        b.predictor("TREES", "occ")
    monkeypatch.setattr(
        pf, "_versions", lambda: {"scikit-learn": "0.1", "numpy": "1.0", "skops": "0.0", "mapqual": "0"}
    )
    old = pf.save_predictor(models, tmp_path / "old.skops", {})
    monkeypatch.undo()
    with pytest.warns(pf.PredictorVersionWarning, match="scikit-learn 0.1"):
        pf.load_predictor(old)


class _Sneaky:
    def __init__(self):
        self.payload = "x"


def test_untrusted_and_corrupt_files_are_refused(tmp_path):
    import skops.io as sio

    from mapqual.formats.products.predictor_file import load_predictor

    bad = tmp_path / "bad.skops"
    sio.dump({"format": "mapqual-quality-predictor", "obj": _Sneaky()}, bad)
    with pytest.raises(PredictorError, match="untrusted"):
        load_predictor(bad)
    trunc = tmp_path / "trunc.skops"
    trunc.write_bytes(bad.read_bytes()[:100])
    with pytest.raises(PredictorError, match="trunc.skops"):
        load_predictor(trunc)
    with pytest.raises(PredictorError, match="not found"):
        load_predictor(tmp_path / "none.skops")
    other = tmp_path / "other.skops"
    sio.dump({"format": "something-else"}, other)
    with pytest.raises(PredictorError, match="not a mapqual"):
        load_predictor(other)
