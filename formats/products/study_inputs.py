"""The file-reading ends of the studies: what degrade-study and compare-policies read.

Core reads no file, so its study pieces take what they need already read, or a reader:

* `load_reference_cuboids` reads one reference of a degradation study (a reference grid
  ``.npz`` from build-reference, or a cuboids ``.npz`` from extract-cuboids) and hands it
  to `mapqual.core.degradation.study.reference_cuboids_of`;
* `exploration_task` and `check_policy_tasks` are the policy study's task and pre-flight
  check with the world-folder and predictor-file readers bound. The task is a
  module-level function, so Dask ships it by reference (workers import mapqual); its spec
  is unchanged — the world folder and model travel as paths — so task ids, digests and
  the results of existing study folders stay the same and a resume reuses them.
"""

from __future__ import annotations

from pathlib import Path

from mapqual.core.base.errors import FormatError, StudyError
from mapqual.core.degradation.study import ReferenceCuboids, reference_cuboids_of
from mapqual.core.nbv import study as nbv_study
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


def exploration_task(task: TaskSpec) -> TaskOutput:
    """`mapqual.core.nbv.study.exploration_task` reading its world folder and quality model
    from their files (the task compare-policies runs)."""
    return nbv_study.exploration_task(task, load_world=_load_world, load_model=_load_model)


def check_policy_tasks(tasks: list[TaskSpec]) -> None:
    """`mapqual.core.nbv.study.check_policy_tasks` with the same file readers as the tasks."""
    nbv_study.check_policy_tasks(tasks, load_world=_load_world, load_model=_load_model)
