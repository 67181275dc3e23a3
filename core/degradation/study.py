"""Assembling a degradation study: reference cuboids, world types, stratified sampling,
the task list, and the final per-(cuboid, model, state) table.

World type of a reference (the strata of the sampling and the curves' colours), first hit:

1. the grid's metadata: ``world_type`` (build-reference records it when its sources are
   simulator worlds), else ``world.asset`` / ``world.parameters.asset``;
2. a ``world.json`` (simulator world folder) beside the reference file or beside the
   reference's recorded ``source`` mesh: its ``parameters.asset``;
3. the file name: the first asset kind (``rect``, ``cross``, ``helicoid``, ``trees``/``tree``)
   found in the name, else the name without its extension and trailing digits.

Sampling: ``samples`` cuboids are split as evenly as possible between the world types
(sorted by name, remainders to the first ones); a world type with fewer ``U_occ`` cuboids
than its share gives all it has and the shortfall goes to the others. Within a world type
the cuboids of all its references are pooled (sorted by file name) and drawn without replacement with a
generator keyed by (seed, "sampling", world type).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mapqual.core.base.errors import StudyError
from mapqual.core.runner import task_seed

if TYPE_CHECKING:
    from mapqual.core.base.grid import VoxelGrid
    from mapqual.core.quality.cuboids import CuboidSet

ASSET_NAMES = (
    ("helicoid", "helicoid"),
    ("cross", "cross"),
    ("rect", "rect"),
    ("trees", "trees"),
    ("tree", "trees"),
)


@dataclass
class ReferenceCuboids:
    """The ``U_occ`` cuboids of one reference: values (K, n, n, n) in [0, 1] and min corners (K, 3) m."""

    source: str
    world: str
    cuboids: np.ndarray
    corners: np.ndarray
    res: float
    metadata: dict = field(default_factory=dict)


@dataclass
class StudySamples:
    """The sampled cuboids, in sample-id order."""

    cuboids: np.ndarray  # (S, n, n, n) float32
    world: np.ndarray  # (S,) str
    source: np.ndarray  # (S,) str
    corners: np.ndarray  # (S, 3) float64
    available: dict  # world -> number of U_occ cuboids available
    res: float

    def __len__(self) -> int:
        return int(self.cuboids.shape[0])


# ----------------------------------------------------------------------------- worlds
def world_type_of(path: str | Path, metadata: dict | None = None) -> str:
    """The world type of a reference file (see the module docstring for the order)."""
    path = Path(path)
    md = metadata or {}
    if md.get("world_type"):
        return str(md["world_type"])
    world = md.get("world")
    if isinstance(world, dict):
        asset = world.get("asset") or (world.get("parameters") or {}).get("asset")
        if asset:
            return str(asset)
    from mapqual.core.sim.world import world_asset

    candidates = [path]  # a world.json beside the reference file
    src = md.get("source")
    if isinstance(src, str) and src:
        candidates.append(Path(src))  # as recorded: relative to the folder build-reference ran in
    for c in candidates:
        w = world_asset(c)
        if w:
            return w
    name = path.name.lower()
    for key, kind in ASSET_NAMES:
        if key in name:
            return kind
    stem = name.split(".")[0]
    return re.sub(r"[_\-. ]*\d+$", "", stem) or stem


# --------------------------------------------------------------------------- sampling
def split_quotas(available: dict[str, int], total: int) -> dict[str, int]:
    """Even split of ``total`` over the world types, capped by what each has (water filling)."""
    if total < 1:
        raise StudyError(f"--samples must be >= 1; got {total!r}")
    worlds = sorted(available)
    quota = {w: 0 for w in worlds}
    left = min(total, sum(available.values()))
    open_ = [w for w in worlds if available[w] > 0]
    while left > 0 and open_:
        share, extra = divmod(left, len(open_))
        given = 0
        for k, w in enumerate(open_):
            want = share + (1 if k < extra else 0)
            g = min(want, available[w] - quota[w])
            quota[w] += g
            given += g
        left -= given
        open_ = [w for w in open_ if quota[w] < available[w]]
        if given == 0:
            break
    return quota


def sample_cuboids(refs: list[ReferenceCuboids], samples: int, seed: int) -> StudySamples:
    """Stratified draw of ``samples`` cuboids over the world types of ``refs``."""
    if not refs:
        raise StudyError("no reference given")
    res = refs[0].res
    shapes = {r.cuboids.shape[1:] for r in refs if len(r.cuboids)}
    if len({r.res for r in refs}) > 1 or len(shapes) > 1:
        detail = ", ".join(f"{r.source}: res {r.res} cuboid {r.cuboids.shape[1:]}" for r in refs)
        raise StudyError(
            f"references differ in resolution or cuboid size ({detail}); expected one res and one cuboid size"
        )
    pools: dict[str, list[ReferenceCuboids]] = {}
    for r in refs:
        pools.setdefault(r.world, []).append(r)
    available = {w: int(sum(len(r.cuboids) for r in rs)) for w, rs in pools.items()}
    if sum(available.values()) == 0:
        raise StudyError(f"no U_occ cuboid (with an occupied reference voxel) in {[r.source for r in refs]}")
    quota = split_quotas(available, samples)
    cub, wor, src, cor = [], [], [], []
    for w in sorted(pools):
        if quota[w] == 0:
            continue
        rs = sorted(pools[w], key=lambda r: r.source)  # independent of the order given
        all_c = np.concatenate([r.cuboids for r in rs])
        all_k = np.concatenate([r.corners for r in rs])
        all_s = np.concatenate([np.full(len(r.cuboids), r.source, dtype=object) for r in rs])
        rng = np.random.default_rng(task_seed(seed, "sampling", w))
        pick = np.sort(rng.choice(len(all_c), size=quota[w], replace=False))
        cub.append(all_c[pick])
        cor.append(all_k[pick])
        src += all_s[pick].tolist()
        wor += [w] * quota[w]
    return StudySamples(
        np.ascontiguousarray(np.concatenate(cub), dtype=np.float32),
        np.array(wor, dtype=str),
        np.array(src, dtype=str),
        np.concatenate(cor).astype(np.float64),
        available,
        float(res),
    )


def study_table(results_table: dict, samples: StudySamples) -> dict:
    """Add world, source and cuboid corner columns to the concatenated task tables."""
    s = np.asarray(results_table["sample"], dtype=np.int64)
    out = {
        "sample": results_table["sample"],
        "world": samples.world[s],
        "source": samples.source[s],
        "cuboid_x": samples.corners[s, 0],
        "cuboid_y": samples.corners[s, 1],
        "cuboid_z": samples.corners[s, 2],
    }
    for k, v in results_table.items():
        if k != "sample":
            out[k] = v
    return out


# ------------------------------------------------------------------------------ checks
def check_metric_options(options) -> None:
    """The checks `degradation_task` runs on its metric options, up front: the metric
    names (``degradation.split_metrics``: ``--metrics``) and p̂ / d_r
    (``metrics._check_thresholds``: ``--occ-threshold`` / ``--reg-dist``)."""
    from mapqual.core.base.errors import ConfigError, MetricsError
    from mapqual.core.degradation.degrade import STUDY_METRICS, split_metrics
    from mapqual.core.quality.metrics import _check_thresholds

    split_metrics(options.get("metrics", STUDY_METRICS))
    occ, reg = options.get("occ_thresholds", (0.8,)), options.get("reg_dists", (0.05,))
    for name, args in (("--occ-threshold", (occ, 0.0)), ("--reg-dist", (0.5, reg))):
        try:
            _check_thresholds(*args)
        except (MetricsError, TypeError, ValueError) as err:
            raise ConfigError(f"{name}: {err}") from err
    if "res" in options:
        res = float(options["res"])
        if not (math.isfinite(res) and res > 0):
            raise ConfigError(
                f"the cuboids' voxel size must be a positive number of metres; got {options['res']!r}"
            )


def check_degradation_tasks(tasks) -> None:
    """Everything `degradation_task` checks before its real work, for every task, so that a
    bad parameter fails before the study folder is written: the cuboid (``_check_cuboid``),
    the model, the number of iterations (``iterations_for``) and the metric options."""
    from mapqual.core.degradation.degrade import MODELS, _check_cuboid, iterations_for

    seen_gt: set[int] = set()
    seen_options: list = []
    for t in tasks:
        p = t.params
        if p["model"] not in MODELS:
            raise StudyError(f"unknown degradation model {p['model']!r}; expected one of {MODELS}")
        if int(p["sample"]) not in seen_gt:
            seen_gt.add(int(p["sample"]))
            gt = _check_cuboid(p["gt"])
            iterations_for(gt.size, int(p["iterations"]))
        opts = p["metric_options"]
        if opts not in seen_options:
            check_metric_options(opts)
            seen_options.append(opts)


# ------------------------------------------------------------------------- references
def reference_cuboids_of(
    path: str | Path, data: CuboidSet | VoxelGrid, cuboid: float = 1.0, z_offset: float = 0.0
) -> ReferenceCuboids:
    """``U_occ`` cuboids of one reference, read from ``path`` (which names it and gives its
    world type, `world_type_of`): a reference grid (``data`` a `VoxelGrid` of kind
    ``binary``, from build-reference, tiled with ``cuboid``/``z_offset``) or a cuboids file
    (``data`` a `CuboidSet`, from extract-cuboids; its own tiling is kept and only its
    reference side is used). Reading the file is the caller's part (the formats layer's
    ``load_reference_cuboids``)."""
    from mapqual.core.base.errors import ConfigError
    from mapqual.core.quality.cuboids import CuboidSet, _z_offset_voxels, extract_reference_cuboids

    path = Path(path)
    if isinstance(data, CuboidSet):
        cs = data
        meta = dict(cs.metadata)
        ref = meta["reference"] if isinstance(meta.get("reference"), dict) else {}
        meta.setdefault("source", ref.get("source"))
        cs = cs.subset(np.flatnonzero(cs.occ))
        kind = "cuboids"
    else:
        grid = data
        if grid.kind != "binary":
            raise StudyError(
                f"{path}: a {grid.kind} grid (a map?); expected a reference grid (kind 'binary', from "
                "build-reference)"
            )
        try:
            _z_offset_voxels(
                z_offset, grid.res, "--ground-offset"
            )  # the study's name for the tiling's z origin
        except ConfigError as err:
            raise ConfigError(f"{path}: {err}") from None
        cs = extract_reference_cuboids(grid, cuboid, z_offset, occupied_only=True)
        meta = dict(grid.metadata)
        kind = "grid"
    return ReferenceCuboids(
        str(path),
        world_type_of(path, meta),
        cs.gt,
        cs.min_corner,
        float(cs.res),
        {"kind": kind, "cuboid": cs.cuboid, "z_offset": cs.z_offset, "count": len(cs)},
    )
