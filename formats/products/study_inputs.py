"""The file-reading ends of the studies: what degrade-study and compare-policies read.

Core reads no file, so its study pieces take what they need already read, or a reader:

* `load_reference_cuboids` reads one reference of a degradation study (a reference grid
  ``.npz`` from build-reference, or a cuboids ``.npz`` from extract-cuboids) and hands it
  to `mapqual.core.degradation.study.reference_cuboids_of`;
* `exploration_task` and `check_policy_tasks` are the policy study's task and pre-flight
  check with the world-folder and predictor-file readers bound. The task is a
  module-level function, so Dask ships it by reference (workers import mapqual); its spec
  is unchanged — the world folder and model travel as paths — so task ids, digests and
  the results of existing study folders stay the same and a resume reuses them;
* `policy_inputs` reads, on the client, the world folders and model files the tasks name;
  compare-policies hands them to `mapqual.core.runner.run_tasks` as its ``inputs``, which
  sends them once to every Dask worker, and `exploration_task` takes them from there: a
  worker reads no path (it may not see the client's files). A path missing from
  ``inputs`` is read from its file, as without them.
"""

from __future__ import annotations

import functools
from pathlib import Path

from mapqual.core.base.errors import FormatError, StudyError
from mapqual.core.degradation.study import ReferenceCuboids, reference_cuboids_of
from mapqual.core.nbv import study as nbv_study
from mapqual.core.nbv.policies import POLICIES
from mapqual.core.runner import TaskOutput, TaskSpec


def load_reference_cuboids(path: str | Path, cuboid: float = 1.0, z_offset: float = 0.0) -> ReferenceCuboids:
    """``U_occ`` cuboids of a reference grid (``.npz`` from build-reference, tiled with
    ``cuboid``/``z_offset``) or of a cuboids file (``.npz`` from extract-cuboids; its own
    tiling is kept and only its reference side is used)."""
    from mapqual.formats.products.cuboid_file import is_cuboids_file, load_cuboids
    from mapqual.formats.products.grid_npz import load_grid_npz

    path = Path(path)
    if not path.is_file():
        raise StudyError(f"{path}: no such reference file")
    if is_cuboids_file(path):
        return reference_cuboids_of(path, load_cuboids(path), cuboid, z_offset)
    try:
        grid = load_grid_npz(path)
    except FormatError as err:
        raise StudyError(f"{path}: neither a reference grid nor a cuboids file ({err})") from err
    return reference_cuboids_of(path, grid, cuboid, z_offset)


def _load_world(path):
    from mapqual.formats.products.world_folder import load_world

    return load_world(path)


def _load_model(path):
    from mapqual.formats.products.predictor_file import load_predictor

    return load_predictor(path)


def policy_inputs(tasks: list[TaskSpec]) -> dict:
    """The world folders and quality model files ``tasks`` name, read once each:
    ``{"worlds": {path: World}, "models": {path: model}}`` (generated worlds travel as their
    parameters and are not in it). Errors are those of the readers, naming the file."""
    import dataclasses

    worlds: dict = {}
    models: dict = {}
    for t in tasks:
        w = t.params["world"]
        if "path" in w and w["path"] not in worlds:
            # without its ray-casting scene (built on demand, native: not picklable)
            worlds[w["path"]] = dataclasses.replace(_load_world(w["path"]), _scene=None)
        policy = POLICIES.get(t.params["policy"])
        model_path = (
            t.params["explore"].get("model") if policy is not None and policy.needs_predictor else None
        )
        if model_path and model_path not in models:
            models[model_path] = _load_model(model_path)
    return {"worlds": worlds, "models": models}


def _from(inputs: dict | None, kind: str, read, path):
    got = (inputs or {}).get(kind, {})
    return got[path] if path in got else read(path)


def _readers(inputs: dict | None) -> dict:
    return {
        "load_world": functools.partial(_from, inputs, "worlds", _load_world),
        "load_model": functools.partial(_from, inputs, "models", _load_model),
    }


def exploration_task(task: TaskSpec, inputs: dict | None = None) -> TaskOutput:
    """`mapqual.core.nbv.study.exploration_task` taking its world and quality model from
    ``inputs`` (`policy_inputs`, sent by the runner), or else from their files (the task
    compare-policies runs)."""
    return nbv_study.exploration_task(task, **_readers(inputs))


def check_policy_tasks(tasks: list[TaskSpec], inputs: dict | None = None) -> None:
    """`mapqual.core.nbv.study.check_policy_tasks` with the same readers as the tasks."""
    nbv_study.check_policy_tasks(tasks, **_readers(inputs))
