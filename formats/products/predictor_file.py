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
"""

from __future__ import annotations

import json
import warnings
import zipfile
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from mapqual.core.base.errors import PredictorError
from mapqual.core.stats.predictor import QualityPredictor
from mapqual.formats.files.atomic import atomic_path

FORMAT_NAME = "mapqual-quality-predictor"
FORMAT_VERSION = 1
TRUSTED_TYPES = [
    "sklearn.ensemble._forest.RandomForestRegressor",
    "sklearn.tree._classes.DecisionTreeRegressor",
    "sklearn.tree._tree.Tree",
]
_VERSIONED = ("scikit-learn", "numpy", "skops", "mapqual")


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
    """Read a model file, refusing any object type outside `TRUSTED_TYPES`."""
    import skops.io as sio

    path = Path(path)
    if path.is_dir():
        path = path / "model.skops"
    if not path.is_file():
        raise PredictorError(f"{path}: model file not found")
    try:
        untrusted = set(sio.get_untrusted_types(file=path))
    except (zipfile.BadZipFile, KeyError, ValueError, json.JSONDecodeError, OSError, EOFError) as err:
        raise PredictorError(f"{path}: not a readable skops model file ({err})") from err
    refused = sorted(untrusted - set(TRUSTED_TYPES))
    if refused:
        raise PredictorError(f"{path}: refusing to load untrusted object types {refused}")
    try:
        obj = sio.load(path, trusted=TRUSTED_TYPES)
    except Exception as err:  # skops raises a variety of errors on damaged content
        raise PredictorError(f"{path}: corrupt model file ({type(err).__name__}: {err})") from err
    if not isinstance(obj, dict) or obj.get("format") != FORMAT_NAME:
        fmt = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise PredictorError(f"{path}: not a mapqual quality-predictor file (format={fmt!r})")
    if int(obj.get("format_version", 0)) > FORMAT_VERSION:
        raise PredictorError(
            f"{path}: format version {obj['format_version']} is newer than this mapqual reads "
            f"({FORMAT_VERSION})"
        )
    stored = dict(obj.get("versions", {}))
    now = _versions()
    diff = {k: (stored.get(k), now[k]) for k in _VERSIONED if stored.get(k) != now[k]}
    if diff:
        text = ", ".join(f"{k} {a} (now {b})" for k, (a, b) in diff.items())
        warnings.warn(
            f"{path}: model written with {text}; predictions may differ",
            PredictorVersionWarning,
            stacklevel=2,
        )
    groups = {
        g: {s: QualityPredictor.from_state(st) for s, st in sets.items()} for g, sets in obj["groups"].items()
    }
    return PredictorBundle(
        path=path,
        features=tuple(obj["features"]),
        groups=groups,
        provenance=json.loads(obj.get("provenance", "{}")),
        versions=stored,
    )
