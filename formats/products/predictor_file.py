"""The quality-predictor file (``.skops``): trained forests without pickle's code-execution risk.

Written with ``skops.io.dump``; read with ``skops.io.load`` and an explicit list of trusted
types (the forest, its trees and the tree structure) — a file containing any other
object type is refused before anything is instantiated. The file holds a plain dict::

    {"format": "mapqual-quality-predictor", "format_version": 1,
     "features": [...], "groups": {group: {set: predictor state}},
     "provenance": {...}, "versions": {"scikit-learn": ..., "numpy": ..., "skops": ...}}

where a predictor state carries feature names, target, hyper-parameters, the min–max
bounds of inputs and target, the training size and the fitted ``RandomForestRegressor``.
Loading under other library versions than the training ones emits a
`PredictorVersionWarning` (forests usually load, predictions may differ slightly).

Trusted types are not a trusted content: scikit-learn indexes a tree's node arrays without
bounds checks, so a crafted file of the three trusted types could crash the process or read
its memory when it predicts. `load_predictor` therefore (1) opens the zip itself first and
refuses too many members or members that inflate far beyond the file (`MAX_MEMBERS`,
`MAX_MEMBER_RATIO`, `MAX_INFLATED_BYTES`), (2) checks the loaded object has the types and
keys `save_predictor` writes, and (3) checks every tree of every forest (node count, child
indices, feature indices, finite thresholds and values, array shapes) before anything
predicts; any failure is one `PredictorFileError` line naming the file and the tree/node.
"""

from __future__ import annotations

import json
import math
import warnings
import zipfile
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import PredictorError, PredictorFileError
from mapqual.core.stats.predictor import THESIS_HYPERPARAMETERS, QualityPredictor
from mapqual.formats.files.atomic import atomic_path

FORMAT_NAME = "mapqual-quality-predictor"
FORMAT_VERSION = 1
TRUSTED_TYPES = [
    "sklearn.ensemble._forest.RandomForestRegressor",
    "sklearn.tree._classes.DecisionTreeRegressor",
    "sklearn.tree._tree.Tree",
]
_VERSIONED = ("scikit-learn", "numpy", "skops", "mapqual")
# Caps checked on the zip before skops reads it (docs/formats.md, "Model files"). A model
# holds 3 members per tree, 2 per predictor and schema.json: 100,000 members are ~33,000
# trees, while the zip directory of that many stays a few tens of MB in memory.
MAX_MEMBERS = 100_000
# save_predictor stores members uncompressed (skops' default), so a real model inflates to no
# more than its own size; a deflated schema.json of a 400-tree model compresses 70:1 at most.
MAX_MEMBER_RATIO = 200  # uncompressed : compressed, for members above _RATIO_FROM bytes
_RATIO_FROM = 1 << 20
MAX_INFLATED_BYTES = 2 << 30  # all members together, when more than the file's own size
_TREE_LEAF, _TREE_UNDEFINED = -1, -2  # what scikit-learn writes for a leaf's children and feature


class PredictorVersionWarning(UserWarning):
    """The model file was written with other library versions than the running ones."""


def _versions() -> dict[str, str]:
    out = {}
    for name in _VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


@dataclass
class PredictorBundle:
    """A loaded model file: predictors per group and set, with what trained them."""

    path: Path
    features: tuple[str, ...]
    groups: dict[str, dict[str, QualityPredictor]]
    provenance: dict
    versions: dict

    def predictor(self, group: str | None, set_name: str) -> QualityPredictor:
        if group is None:
            if len(self.groups) != 1:
                raise PredictorError(
                    f"{self.path}: the model has groups {sorted(self.groups)}; choose one with --group"
                )
            group = next(iter(self.groups))
        if group not in self.groups:
            raise PredictorError(
                f"{self.path}: no group {group!r} in the model; groups: {sorted(self.groups)}"
            )
        if set_name not in self.groups[group]:
            raise PredictorError(
                f"{self.path}: group {group!r} has no {set_name!r} predictor; has "
                f"{sorted(self.groups[group])}"
            )
        return self.groups[group][set_name]


def save_predictor(
    groups: dict[str, dict[str, QualityPredictor]], path: str | Path, provenance: dict
) -> Path:
    """Write the trained predictors atomically to ``path`` (``.skops``)."""
    import skops.io as sio

    path = Path(path)
    if not groups:
        raise PredictorError(f"{path}: nothing to save (no trained predictor)")
    feats = {tuple(p.features) for g in groups.values() for p in g.values()}
    if len(feats) != 1:
        raise PredictorError(f"{path}: predictors use different feature lists {sorted(feats)}")
    obj = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "features": list(next(iter(feats))),
        "groups": {g: {s: p.state() for s, p in sets.items()} for g, sets in groups.items()},
        # JSON text: provenance may hold arbitrary nesting; a string is always trusted by skops
        "provenance": json.dumps(provenance, default=str),
        "versions": _versions(),
    }
    with atomic_path(path) as tmp:
        sio.dump(obj, tmp)
    return path


def load_predictor(path: str | Path) -> PredictorBundle:
    """Read a model file, refusing any object type outside `TRUSTED_TYPES`, a zip that would
    inflate far beyond its size, and content that is not what `save_predictor` writes (every
    tree is checked before anything predicts). Errors are `PredictorFileError`."""
    path = Path(path)
    if path.is_dir():
        path = path / "model.skops"
    if not path.is_file():
        raise PredictorFileError(f"{path}: model file not found")
    _check_zip(path)
    import skops.io as sio  # after the zip checks: importing it takes seconds (all of scikit-learn)

    try:
        untrusted = set(sio.get_untrusted_types(file=path))
    except (zipfile.BadZipFile, KeyError, ValueError, json.JSONDecodeError, OSError, EOFError) as err:
        raise PredictorFileError(f"{path}: not a readable skops model file ({err})") from err
    refused = sorted(untrusted - set(TRUSTED_TYPES))
    if refused:
        raise PredictorFileError(f"{path}: refusing to load untrusted object types {refused}")
    try:
        obj = sio.load(path, trusted=TRUSTED_TYPES)
    except Exception as err:  # skops raises a variety of errors on damaged content
        raise PredictorFileError(f"{path}: corrupt model file ({type(err).__name__}: {err})") from err
    if not isinstance(obj, dict) or obj.get("format") != FORMAT_NAME:
        fmt = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise PredictorFileError(f"{path}: not a mapqual quality-predictor file (format={fmt!r})")
    version = obj.get("format_version", 0)
    if not _is_int(version):
        raise _crafted(path, "format_version", f"is {version!r}, expected an integer")
    if version > FORMAT_VERSION:
        raise PredictorFileError(
            f"{path}: format version {version} is newer than this mapqual reads ({FORMAT_VERSION})"
        )
    features, provenance = _check_structure(path, obj)
    stored = dict(obj["versions"])
    now = _versions()
    diff = {k: (stored.get(k), now[k]) for k in _VERSIONED if stored.get(k) != now[k]}
    if diff:  # before the forests are checked: says why one that fails might
        text = ", ".join(f"{k} {a} (now {b})" for k, (a, b) in diff.items())
        warnings.warn(
            f"{path}: model written with {text}; predictions may differ",
            PredictorVersionWarning,
            stacklevel=2,
        )
    for g, sets in obj["groups"].items():
        for s, st in sets.items():
            _check_forest(path, f"group {g!r} set {s!r}", st["forest"], len(features))
    groups = {
        g: {s: QualityPredictor.from_state(st) for s, st in sets.items()} for g, sets in obj["groups"].items()
    }
    return PredictorBundle(
        path=path, features=features, groups=groups, provenance=provenance, versions=stored
    )


# -- checks of a model file (crafted or damaged files) -------------------------------------


def _crafted(path: Path, where: str, what: str) -> PredictorFileError:
    return PredictorFileError(
        f"{path}: {where} {what} (not a model train-predictor writes; retrain with train-predictor)"
    )


def _is_int(v) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def _is_real(v) -> bool:
    return (_is_int(v) or isinstance(v, float | np.floating)) and math.isfinite(float(v))


def _check_zip(path: Path) -> None:
    """Refuse, before skops reads anything, a zip with too many members or members that
    inflate far beyond the file (a zip bomb): the caps are `MAX_MEMBERS`,
    `MAX_MEMBER_RATIO` and `MAX_INFLATED_BYTES`. The sizes are the zip directory's; zipfile
    never inflates a member beyond its recorded size (a lying size fails its CRC check)."""
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as err:
        raise PredictorFileError(f"{path}: not a readable skops model file ({err})") from err
    if len(infos) > MAX_MEMBERS:
        raise PredictorFileError(
            f"{path}: the zip holds {len(infos):,} members, more than a model has ({MAX_MEMBERS:,} at "
            "most); refusing to load it"
        )
    total = 0
    for info in infos:
        size, packed = int(info.file_size), int(info.compress_size)
        if size > _RATIO_FROM and size > MAX_MEMBER_RATIO * max(packed, 1):
            raise PredictorFileError(
                f"{path}: zip member {info.filename!r} inflates {packed:,} bytes to {size:,} (more than "
                f"{MAX_MEMBER_RATIO}:1; a zip bomb, not a model train-predictor writes); refusing to load it"
            )
        total += size
    limit = max(MAX_INFLATED_BYTES, path.stat().st_size)
    if total > limit:
        raise PredictorFileError(
            f"{path}: the zip members inflate to {total:,} bytes, more than {limit:,} (the file's size or "
            f"{MAX_INFLATED_BYTES:,}); refusing to load it"
        )


def _check_structure(path: Path, obj: dict) -> tuple[tuple[str, ...], dict]:
    """The types of every key `save_predictor` writes; returns the features and provenance."""
    features = obj.get("features")
    if (
        not isinstance(features, list)
        or not features
        or not all(isinstance(f, str) for f in features)
        or len(set(features)) != len(features)
    ):
        raise _crafted(path, "features", f"is {features!r}, expected a list of distinct names")
    versions = obj.get("versions", {})
    if not isinstance(versions, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in versions.items()
    ):
        raise _crafted(path, "versions", "is not a mapping of library names to version strings")
    obj["versions"] = versions
    text = obj.get("provenance", "{}")
    try:
        provenance = json.loads(text) if isinstance(text, str) else None
    except json.JSONDecodeError:
        provenance = None
    if not isinstance(provenance, dict):
        raise _crafted(path, "provenance", "is not the JSON text of a mapping")
    groups = obj.get("groups")
    if not isinstance(groups, dict) or not groups:
        raise _crafted(path, "groups", f"is {type(groups).__name__}, expected a mapping of groups")
    for g, sets in groups.items():
        if not isinstance(g, str) or not isinstance(sets, dict) or not sets:
            raise _crafted(path, f"group {g!r}", "is not a named mapping of cuboid sets to predictors")
        for s, st in sets.items():
            where = f"group {g!r} set {s!r}"
            if not isinstance(s, str) or not isinstance(st, dict):
                raise _crafted(path, where, "is not a named predictor state")
            _check_state(path, where, st, features)
    return tuple(features), provenance


_STATE_KEYS = ("features", "target", "hyperparameters", "random_state", "x_min", "x_max", "y_min", "y_max")


def _check_state(path: Path, where: str, st: dict, features: list[str]) -> None:
    missing = [k for k in (*_STATE_KEYS, "n_train", "forest") if k not in st]
    if missing:
        raise _crafted(path, where, f"lacks {missing}")
    if st["features"] != features:
        raise _crafted(path, f"{where} features", f"are {st['features']!r}, the model's are {features}")
    if not isinstance(st["target"], str):
        raise _crafted(path, f"{where} target", f"is {st['target']!r}, expected a name")
    hp = st["hyperparameters"]
    if (
        not isinstance(hp, dict)
        or not set(hp) <= set(THESIS_HYPERPARAMETERS)
        or not all(v is None or isinstance(v, int | float | str | np.number) for v in hp.values())
    ):
        raise _crafted(
            path,
            f"{where} hyperparameters",
            f"are {hp!r}, expected values for {list(THESIS_HYPERPARAMETERS)}",
        )
    if not _is_int(st["random_state"]) or not _is_int(st["n_train"]) or st["n_train"] < 1:
        raise _crafted(path, where, "random_state or n_train is not a (positive) integer")
    for k in ("x_min", "x_max"):
        a = st[k]
        if (
            not isinstance(a, np.ndarray)
            or a.shape != (len(features),)
            or a.dtype.kind not in "iuf"
            or not np.all(np.isfinite(a))
        ):
            raise _crafted(path, f"{where} {k}", f"is not {len(features)} finite numbers")
    for k in ("y_min", "y_max"):
        if not _is_real(st[k]):
            raise _crafted(path, f"{where} {k}", f"is {st[k]!r}, expected a finite number")


def _check_forest(path: Path, where: str, forest, n_features: int) -> None:
    """The forest and each of its trees are what scikit-learn's fit builds, so predicting
    reads only inside the arrays (scikit-learn does not check this itself)."""
    from sklearn.ensemble import RandomForestRegressor
    from sklearn.tree import DecisionTreeRegressor
    from sklearn.tree._tree import Tree

    if type(forest) is not RandomForestRegressor:
        raise _crafted(
            path, f"{where} forest", f"is a {type(forest).__name__}, expected a RandomForestRegressor"
        )
    estimators = getattr(forest, "estimators_", None)
    if not isinstance(estimators, list) or not estimators:
        raise _crafted(path, f"{where} forest", "has no list of fitted trees (estimators_)")
    for name in ("n_features_in_", "n_outputs_", "n_estimators"):
        if not _is_int(getattr(forest, name, None)):
            raise _crafted(path, f"{where} forest", f"has {name} = {getattr(forest, name, None)!r}")
    if (
        forest.n_features_in_ != n_features
        or forest.n_outputs_ != 1
        or forest.n_estimators != len(estimators)
    ):
        raise _crafted(
            path,
            f"{where} forest",
            f"has n_features_in_ {forest.n_features_in_}, n_outputs_ {forest.n_outputs_}, n_estimators "
            f"{forest.n_estimators} for {len(estimators)} trees; expected {n_features} features and 1 output",
        )
    for k, est in enumerate(estimators):
        at = f"{where} tree {k}"
        if type(est) is not DecisionTreeRegressor:
            raise _crafted(path, at, f"is a {type(est).__name__}, expected a DecisionTreeRegressor")
        if getattr(est, "n_features_in_", None) != n_features or getattr(est, "n_outputs_", None) != 1:
            raise _crafted(path, at, f"has n_features_in_ or n_outputs_ other than {n_features} and 1")
        tree = getattr(est, "tree_", None)
        if type(tree) is not Tree:
            raise _crafted(path, at, f"has a tree_ of type {type(tree).__name__}, expected a Tree")
        _check_tree(path, at, tree, n_features)
    try:  # what else predict uses (n_jobs, criterion, ...) must work: one probe row
        probe = forest.predict(np.full((1, n_features), 0.5))
    except Exception as err:
        raise _crafted(path, f"{where} forest", f"cannot predict ({type(err).__name__}: {err})") from None
    if np.shape(probe) != (1,) or not np.all(np.isfinite(probe)):
        raise _crafted(path, f"{where} forest", f"predicts {probe!r} for a probe row")


def _check_tree(path: Path, at: str, tree, n_features: int) -> None:
    """One tree's arrays (public ``tree_`` API), as scikit-learn's builders write them:
    children stored after their parent (no loop), every node but the root the child of
    exactly one split, split features < ``n_features``, leaves ``-1``/``-1`` and feature ``-2``,
    finite thresholds and values, values of shape (node_count, 1, 1)."""
    n, capacity = tree.node_count, tree.capacity
    if not (_is_int(n) and _is_int(capacity) and 1 <= n <= capacity):  # before any array is read
        raise _crafted(path, at, f"has node_count {n} for arrays of {capacity} nodes")
    if tree.n_outputs != 1 or tree.max_n_classes != 1 or tree.n_features != n_features:
        raise _crafted(
            path,
            at,
            f"has n_outputs {tree.n_outputs}, n_classes {tree.max_n_classes}, n_features {tree.n_features}; "
            f"expected 1, 1, {n_features}",
        )
    left, right = np.asarray(tree.children_left), np.asarray(tree.children_right)
    feature, threshold = np.asarray(tree.feature), np.asarray(tree.threshold)
    value = np.asarray(tree.value)
    if any(a.shape != (n,) for a in (left, right, feature, threshold)) or value.shape != (n, 1, 1):
        raise _crafted(path, at, f"has arrays of other lengths than its node_count {n}")
    leaf = left == _TREE_LEAF
    node = np.arange(n)
    split = ~leaf

    def first(bad: np.ndarray) -> int:
        return int(np.flatnonzero(bad)[0])

    bad = leaf != (right == _TREE_LEAF)
    if bad.any():
        i = first(bad)
        raise _crafted(path, f"{at} node {i}", f"has children ({left[i]}, {right[i]}): one is a leaf mark")
    bad = split & ((left <= node) | (left >= n) | (right <= node) | (right >= n) | (left == right))
    if bad.any():
        i = first(bad)
        raise _crafted(
            path, f"{at} node {i}", f"has children ({left[i]}, {right[i]}), expected two in ({i}, {n})"
        )
    kids = np.concatenate([left[split], right[split]])
    if kids.size != n - 1 or np.unique(kids).size != n - 1:
        raise _crafted(path, at, "is not a tree (a node is the child of two splits, or of none)")
    bad = (split & ((feature < 0) | (feature >= n_features))) | (leaf & (feature != _TREE_UNDEFINED))
    if bad.any():
        i = first(bad)
        raise _crafted(
            path,
            f"{at} node {i}",
            f"splits on feature {feature[i]}; expected 0..{n_features - 1} (or {_TREE_UNDEFINED} at a leaf)",
        )
    bad = ~np.isfinite(threshold)
    if bad.any():
        i = first(bad)
        raise _crafted(path, f"{at} node {i}", f"has threshold {threshold[i]}")
    bad = ~np.isfinite(value[:, 0, 0])
    if bad.any():
        i = first(bad)
        raise _crafted(path, f"{at} node {i}", f"has value {value[i, 0, 0]}")
    if not (_is_int(tree.max_depth) and 0 <= tree.max_depth < n):
        raise _crafted(path, at, f"has max_depth {tree.max_depth} for {n} nodes")
