"""Quality predictors: random forests from viewpoint statistics to cuboid quality (thesis §5.2.3, §5.3.4).

`QualityPredictor` is a scikit-learn-style regressor for ONE set of cuboids (``occ`` →
AHD, ``empty`` → L1): hyper-parameters in ``__init__`` (thesis defaults
``n_estimators=200, max_depth=None, max_features=3, min_samples_leaf=1,
min_samples_split=2``), ``fit(X, y)`` learns min–max bounds of the inputs AND of the target
from the data it is given — the training subset only — then the forest on the normalised
values; ``predict`` returns quality in the target's own unit.

`train_quality_models` is the thesis procedure (§5.3.4): optional ``z_layer`` filter,
optional grouping (e.g. per world type), a seeded 90/10 random split per (group, set), one
predictor per (group, set) fitted on the training part, and a `SetReport` with R² on train
and test, permutation importance on the test part, the Spearman matrix of the features and
the 10-class confusion matrix (equal-width classes of the normalised target).

Beyond the thesis, ``split`` chooses how the test part is held out: ``random`` (the
thesis: cuboids at random), ``experiment`` (whole experiments) or ``block`` (whole
``block_size`` × ``block_size`` m squares of the x/y plane, the same squares in every
experiment). Neighbouring cuboids of one map share viewpoints and errors, and runs of one
world (a tour at several noise levels, other trajectories) map the same cuboids, so a
random split scores the forest on near-copies of its training cuboids; ``block`` measures
it on places no experiment showed it, ``experiment`` on runs it has not seen (other runs of
the same world stay in training). Both use scikit-learn's ``GroupShuffleSplit``:
``test_size`` is then the share of groups held out (at least one). The grid search (if
any) then cross-validates on folds of the same groups (``GroupKFold``); with ``random`` on
``KFold``'s contiguous chunks of the training rows, as scikit-learn does by default.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from mapqual.core.base.errors import ConfigError, PredictorError

FEATURES = ("n_obs", "r_min", "n_omega", "sigma_theta")
TARGETS = {"occ": "AHD", "empty": "L1"}
THESIS_HYPERPARAMETERS = {
    "n_estimators": 200,
    "max_depth": None,
    "max_features": 3,
    "min_samples_leaf": 1,
    "min_samples_split": 2,
}
DEFAULT_PARAM_GRID: dict[str, list] = {
    "n_estimators": [100, 200],
    "max_depth": [None, 10, 20],
    "max_features": [2, 3],
    "min_samples_leaf": [1, 2, 4],
    "min_samples_split": [2, 4],
}
N_CLASSES = 10
# The largest forest `QualityPredictor` trains: 50x the thesis' 200 trees. Beyond it a forest
# of these datasets gains nothing measurable, takes gigabytes (each tree holds ~one node per
# training cuboid) and scikit-learn builds every estimator object before the first tree.
MAX_ESTIMATORS = 10_000


def check_hyperparameters(n_estimators: int = 200, **_ignored) -> None:
    """Refuse a forest size outside 1..`MAX_ESTIMATORS` (before any data is read or fitted)."""
    if isinstance(n_estimators, bool) or int(n_estimators) != n_estimators or n_estimators < 1:
        raise ConfigError(
            f"{{parameter}} must be a positive integer; got {n_estimators!r}", parameter="n_estimators"
        )
    if n_estimators > MAX_ESTIMATORS:
        raise ConfigError(
            f"{{parameter}} must be at most {MAX_ESTIMATORS:,} trees; got {n_estimators:,}",
            parameter="n_estimators",
        )


def _bounds(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.min(a, axis=0), np.max(a, axis=0)
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


def _scale(a, lo, hi):
    span = np.where(hi > lo, hi - lo, 1.0)
    return (np.asarray(a, dtype=np.float64) - lo) / span


class QualityPredictor:
    """Random-forest regressor of one cuboid set's quality from viewpoint statistics."""

    def __init__(
        self,
        features: tuple[str, ...] = FEATURES,
        target: str = "quality",
        n_estimators: int = 200,
        max_depth: int | None = None,
        max_features: int | float | str | None = 3,
        min_samples_leaf: int = 1,
        min_samples_split: int = 2,
        random_state: int = 0,
        n_jobs: int = 1,
        grid_search: bool = False,
        param_grid: dict | None = None,
        cv: int = 5,
    ) -> None:
        self.features = tuple(features)
        self.target = target
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.max_features = max_features
        self.min_samples_leaf = min_samples_leaf
        self.min_samples_split = min_samples_split
        self.random_state = random_state
        self.n_jobs = n_jobs
        self.grid_search = grid_search
        self.param_grid = param_grid
        self.cv = cv

    # -- normalisation (fitted in `fit`) -------------------------------------------------
    def normalize_X(self, X: np.ndarray) -> np.ndarray:
        return _scale(X, self.x_min_, self.x_max_)

    def normalize_y(self, y: np.ndarray) -> np.ndarray:
        return _scale(y, self.y_min_, self.y_max_)

    def denormalize_y(self, yn: np.ndarray) -> np.ndarray:
        span = self.y_max_ - self.y_min_ if self.y_max_ > self.y_min_ else 1.0
        return np.asarray(yn, dtype=np.float64) * span + self.y_min_

    def hyperparameters(self) -> dict:
        return {
            "n_estimators": self.n_estimators,
            "max_depth": self.max_depth,
            "max_features": self.max_features,
            "min_samples_leaf": self.min_samples_leaf,
            "min_samples_split": self.min_samples_split,
        }

    def _check_X(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != len(self.features):
            raise PredictorError(
                f"feature matrix must have shape (n, {len(self.features)}) for features "
                f"{list(self.features)}; got {X.shape}"
            )
        if not np.all(np.isfinite(X)):
            bad = sorted({self.features[j] for j in np.where(~np.isfinite(X))[1]})
            raise PredictorError(
                f"non-finite feature values in {bad} (unobserved cells must be filtered out)"
            )
        return X

    def fit(self, X, y, groups=None) -> QualityPredictor:
        """Fit on (X, y). ``groups`` (one label per row) makes the grid search's folds
        grouped (scikit-learn's ``GroupKFold``: no group in both the fitting and the
        scoring part of a fold); without it the folds are ``KFold``'s contiguous chunks."""
        from sklearn.ensemble import RandomForestRegressor

        check_hyperparameters(self.n_estimators)
        X = self._check_X(X)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.shape[0] != X.shape[0] or not np.all(np.isfinite(y)):
            raise PredictorError(
                f"target must be {X.shape[0]} finite values; got {y.shape[0]} (finite: "
                f"{np.isfinite(y).sum()})"
            )
        if X.shape[0] < 2:
            raise PredictorError(f"cannot train a predictor on {X.shape[0]} sample(s); need at least 2")
        self.x_min_, self.x_max_ = _bounds(X)
        lo, hi = _bounds(y)
        self.y_min_, self.y_max_ = float(lo), float(hi)
        Xn, yn = self.normalize_X(X), self.normalize_y(y)
        params = self.hyperparameters()
        if isinstance(params["max_features"], int) and params["max_features"] > X.shape[1]:
            warnings.warn(
                f"max_features={params['max_features']} > {X.shape[1]} features; using {X.shape[1]}",
                stacklevel=2,
            )
            params["max_features"] = X.shape[1]
        forest = RandomForestRegressor(random_state=self.random_state, n_jobs=self.n_jobs, **params)
        self.best_params_ = dict(params)
        if self.grid_search:
            from sklearn.model_selection import GridSearchCV

            grid = dict(self.param_grid or DEFAULT_PARAM_GRID)
            for n in grid.get("n_estimators", ()):
                check_hyperparameters(n)
            if "max_features" in grid:
                grid["max_features"] = sorted(
                    {min(int(v), X.shape[1]) if isinstance(v, int) else v for v in grid["max_features"]},
                    key=str,
                )
            if groups is None:
                folds, self.cv_folds_ = min(self.cv, X.shape[0]), "KFold"
            else:
                from sklearn.model_selection import GroupKFold

                groups = np.asarray(groups).reshape(-1)
                if groups.shape[0] != X.shape[0]:
                    raise PredictorError(f"{groups.shape[0]} group labels for {X.shape[0]} samples")
                n_groups = len(set(groups.tolist()))
                if n_groups < 2:
                    raise PredictorError(
                        "a grouped grid search needs at least 2 groups in the training part; it has "
                        f"{n_groups}"
                    )
                folds, self.cv_folds_ = GroupKFold(n_splits=min(self.cv, n_groups)), "GroupKFold"
            search = GridSearchCV(forest, grid, cv=folds, scoring="r2", n_jobs=self.n_jobs)
            search.fit(Xn, yn, groups=groups)
            forest = search.best_estimator_
            self.best_params_ = {k: forest.get_params()[k] for k in params}
            self.cv_r2_ = float(search.best_score_)
        else:
            forest.fit(Xn, yn)
        self.forest_ = forest
        self.n_train_ = int(X.shape[0])
        return self

    def predict_normalized(self, X) -> np.ndarray:
        self._check_fitted()
        return self.forest_.predict(self.normalize_X(self._check_X(X)))

    def predict(self, X) -> np.ndarray:
        """Predicted quality in the target's unit (AHD in metres, L1 in voxels)."""
        return self.denormalize_y(self.predict_normalized(X))

    def score(self, X, y) -> float:
        from sklearn.metrics import r2_score

        return float(r2_score(self.normalize_y(y), self.predict_normalized(X)))

    def _check_fitted(self) -> None:
        if not hasattr(self, "forest_"):
            raise PredictorError("predictor is not trained yet (call fit first)")

    # -- plain state for persistence (formats/predictor_file.py) ----------------------------
    def state(self) -> dict:
        self._check_fitted()
        return {
            "features": list(self.features),
            "target": self.target,
            "hyperparameters": self.best_params_,
            "random_state": self.random_state,
            "x_min": self.x_min_,
            "x_max": self.x_max_,
            "y_min": self.y_min_,
            "y_max": self.y_max_,
            "n_train": self.n_train_,
            "forest": self.forest_,
        }

    @classmethod
    def from_state(cls, st: dict) -> QualityPredictor:
        hp = dict(st["hyperparameters"])
        p = cls(features=tuple(st["features"]), target=st["target"], random_state=st["random_state"], **hp)
        p.best_params_ = hp
        p.x_min_ = np.asarray(st["x_min"], dtype=np.float64)
        p.x_max_ = np.asarray(st["x_max"], dtype=np.float64)
        p.y_min_, p.y_max_ = float(st["y_min"]), float(st["y_max"])
        p.n_train_ = int(st["n_train"])
        p.forest_ = st["forest"]
        return p


def quality_classes(yn: np.ndarray, n_classes: int = N_CLASSES) -> np.ndarray:
    """Equal-width classes over [0, 1] of a normalised target (values outside are clipped)."""
    return np.clip(np.floor(np.asarray(yn, dtype=np.float64) * n_classes), 0, n_classes - 1).astype(np.int64)


@dataclass
class SetReport:
    """Evaluation of one (group, set) predictor (thesis Figs. 5.4–5.7)."""

    group: str
    set: str
    target: str
    features: list[str]
    n_train: int
    n_test: int
    r2_train: float
    r2_test: float
    importance_mean: list[float]
    importance_std: list[float]
    spearman: list[list[float]]
    confusion: list[list[int]]
    hyperparameters: dict
    grid_search: dict | None = None  # folds and best mean cross-validated R² (with --grid-search)
    train_index: np.ndarray | None = field(repr=False, default=None)
    test_index: np.ndarray | None = field(repr=False, default=None)

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k not in ("train_index", "test_index")}
        return d


def _search_summary(pred: QualityPredictor) -> dict | None:
    if not getattr(pred, "grid_search", False) or not hasattr(pred, "cv_r2_"):
        return None
    return {"folds": pred.cv_folds_, "cv_r2": pred.cv_r2_}


def split_indices(n: int, test_size: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded random split of ``range(n)`` into train and test index arrays."""
    if not (0.0 < test_size < 1.0):
        raise PredictorError(f"--test-size must lie in (0, 1); got {test_size!r}")
    n_test = int(round(n * test_size))
    if n_test < 1 or n - n_test < 2:
        raise PredictorError(f"{n} samples are too few for a {test_size:g} test split")
    perm = np.random.default_rng(seed).permutation(n)
    return np.sort(perm[n_test:]), np.sort(perm[:n_test])


SPLITS = ("random", "experiment", "block")


def split_groups(columns: dict[str, np.ndarray], split: str, block_size: float) -> np.ndarray | None:
    """Group label per row for a grouped split (None for ``random``): the experiment, or
    the ``block_size`` square of the cuboid's (x, y) corner (in whichever experiment)."""
    if split not in SPLITS:
        raise PredictorError(f"--split {split!r}; expected one of {', '.join(SPLITS)}")
    if split == "random":
        return None
    if split == "experiment":
        if "experiment" not in columns:
            raise PredictorError("--split experiment: the dataset has no 'experiment' column")
        return np.asarray(columns["experiment"]).astype(str)
    if not (np.isfinite(block_size) and block_size > 0):
        raise PredictorError(f"--block-size must be > 0 m; got {block_size!r}")
    missing = [c for c in ("x", "y") if c not in columns]
    if missing:
        raise PredictorError(f"--split block: the dataset lacks columns {missing}")
    bx = np.floor(np.asarray(columns["x"], dtype=np.float64) / block_size + 1e-9).astype(np.int64)
    by = np.floor(np.asarray(columns["y"], dtype=np.float64) / block_size + 1e-9).astype(np.int64)
    return np.array([f"{i}|{j}" for i, j in zip(bx, by)], dtype=object)


def grouped_split_indices(groups: np.ndarray, test_size: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded split that keeps every group on one side (scikit-learn's GroupShuffleSplit;
    ``test_size`` = share of the groups, at least one)."""
    from sklearn.model_selection import GroupShuffleSplit

    if not (0.0 < test_size < 1.0):
        raise PredictorError(f"--test-size must lie in (0, 1); got {test_size!r}")
    n_groups = len(set(groups.tolist()))
    if n_groups < 2:
        raise PredictorError(f"a grouped split needs at least 2 groups; this dataset has {n_groups}")
    n_test = min(n_groups - 1, max(1, int(round(n_groups * test_size))))
    gss = GroupShuffleSplit(n_splits=1, test_size=n_test, random_state=seed)
    tr, te = next(gss.split(np.zeros((len(groups), 1)), groups=groups))
    if tr.size < 2:
        raise PredictorError(f"{len(groups)} samples in {n_groups} groups are too few for a grouped split")
    return np.sort(tr), np.sort(te)


def evaluate(pred: QualityPredictor, X_tr, y_tr, X_te, y_te, n_repeats: int, seed: int) -> dict:
    from scipy.stats import spearmanr
    from sklearn.inspection import permutation_importance
    from sklearn.metrics import confusion_matrix

    Xn_te, yn_te = pred.normalize_X(X_te), pred.normalize_y(y_te)
    imp = permutation_importance(
        pred.forest_, Xn_te, yn_te, n_repeats=n_repeats, random_state=seed, scoring="r2"
    )
    X_all = np.vstack([X_tr, X_te])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # constant columns give NaN correlations; reported as such
        rho = spearmanr(X_all).statistic if X_all.shape[1] > 1 else np.ones((1, 1))
    rho = np.atleast_2d(np.asarray(rho, dtype=np.float64))
    cm = confusion_matrix(
        quality_classes(yn_te), quality_classes(pred.predict_normalized(X_te)), labels=np.arange(N_CLASSES)
    )
    return {
        "r2_train": pred.score(X_tr, y_tr),
        "r2_test": pred.score(X_te, y_te),
        "importance_mean": imp.importances_mean.tolist(),
        "importance_std": imp.importances_std.tolist(),
        "spearman": rho.tolist(),
        "confusion": cm.astype(int).tolist(),
    }


def train_quality_models(
    columns: dict[str, np.ndarray],
    features: tuple[str, ...] = FEATURES,
    sets: tuple[str, ...] = ("occ", "empty"),
    test_size: float = 0.1,
    seed: int = 0,
    z_layer: float | None = None,
    group_by: str | None = None,
    n_repeats: int = 10,
    progress=None,
    split: str = "random",
    block_size: float = 5.0,
    targets: dict[str, str] | None = None,
    **predictor_kwargs,
) -> tuple[dict[str, dict[str, QualityPredictor]], list[SetReport]]:
    """Train one predictor per (group, set) on a joined dataset; see the module docstring."""
    split_by = split_groups(columns, split, block_size)
    need = (
        ["set", "quality", *features]
        + (["z"] if z_layer is not None else [])
        + ([group_by] if group_by else [])
    )
    missing = [c for c in need if c not in columns]
    if missing:
        raise PredictorError(f"dataset lacks columns {missing}; has {sorted(columns)}")
    keep = np.ones(len(columns["set"]), dtype=bool)
    if z_layer is not None:
        keep &= np.isclose(np.asarray(columns["z"], dtype=np.float64), float(z_layer), atol=1e-6)
        if not keep.any():
            layers = sorted({round(float(v), 6) for v in columns["z"]})
            raise PredictorError(f"--z-layer {z_layer!r}: no cuboid at that height; layers present: {layers}")
    groups = (
        np.asarray(columns[group_by]).astype(str).astype(object) if group_by else np.full(keep.shape, "all")
    )
    set_col = np.asarray(columns["set"]).astype(str)
    X_full = np.column_stack([np.asarray(columns[f], dtype=np.float64) for f in features])
    y_full = np.asarray(columns["quality"], dtype=np.float64)
    models: dict[str, dict[str, QualityPredictor]] = {}
    reports: list[SetReport] = []
    for group in sorted({str(g) for g in groups[keep]}):
        for set_name in sets:
            rows = np.flatnonzero(keep & (groups == group) & (set_col == set_name))
            if rows.size < 3:
                warnings.warn(
                    f"group {group!r} set {set_name!r}: only {rows.size} cuboids; no model trained",
                    stacklevel=2,
                )
                continue
            if split_by is None:
                tr, te = split_indices(rows.size, test_size, seed)
            else:
                try:
                    tr, te = grouped_split_indices(split_by[rows], test_size, seed)
                except PredictorError as err:
                    raise PredictorError(
                        f"group {group!r} set {set_name!r}, --split {split}: {err}"
                    ) from None
            pred = QualityPredictor(
                features=features,
                target=(targets or TARGETS).get(set_name, "quality"),
                random_state=seed,
                **predictor_kwargs,
            )
            try:
                pred.fit(
                    X_full[rows[tr]],
                    y_full[rows[tr]],
                    groups=None if split_by is None else split_by[rows[tr]],
                )
            except PredictorError as err:
                raise PredictorError(f"group {group!r} set {set_name!r}, --split {split}: {err}") from None
            ev = evaluate(
                pred, X_full[rows[tr]], y_full[rows[tr]], X_full[rows[te]], y_full[rows[te]], n_repeats, seed
            )
            models.setdefault(group, {})[set_name] = pred
            reports.append(
                SetReport(
                    group=group,
                    set=set_name,
                    target=pred.target,
                    features=list(features),
                    n_train=int(tr.size),
                    n_test=int(te.size),
                    hyperparameters=dict(pred.best_params_),
                    grid_search=_search_summary(pred),
                    train_index=rows[tr],
                    test_index=rows[te],
                    **ev,
                )
            )
            if progress is not None:
                progress(1)
    if not reports:
        raise PredictorError("no (group, set) has enough cuboids to train a predictor")
    return models, reports
