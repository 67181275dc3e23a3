"""Reference sources on disk: meshes, world folders and total-station / TLS cloud files.

`source_kind` says what a ``build-reference`` source is (the kinds table decides files:
`mapqual.formats.kinds`); `reference_from_path` reads the sources and hands the arrays to
`mapqual.core.reference.reference_grid` (`voxelize_mesh`, `reference_from_clouds`), which
never touches files itself.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.grid import VoxelGrid
from mapqual.core.base.transforms import check_transform, invert_pose, transform_points
from mapqual.core.reference.reference_grid import Progress, reference_from_clouds, voxelize_mesh
from mapqual.formats.clouds.meshes import read_mesh, resolve_world_mesh
from mapqual.formats.clouds.precision import coordinate_dtype, quantisation_warning
from mapqual.formats.clouds.reader import cloud_format, read_cloud
from mapqual.formats.kinds import CLOUD_SUFFIXES, MESH_SUFFIXES, detect

REFERENCE_KINDS = ("mesh", "cloud")  # file kinds a reference is built from (plus world folders)


def source_kind(path: str | Path) -> str:
    """``"world"`` (folder), ``"mesh"`` or ``"cloud"`` for a build-reference source."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file or folder")
    if path.is_dir() or path.name == "world.json":
        return "world"
    kind = detect(path, REFERENCE_KINDS)
    if kind is None:
        raise FormatError(
            f"{path}: unknown reference source type {path.suffix.lower()!r}; expected a mesh "
            f"({', '.join(MESH_SUFFIXES)}), a world folder, or a point cloud ({', '.join(CLOUD_SUFFIXES)})"
        )
    return kind


def reference_from_path(
    path,
    res: float,
    method: str = "exact",
    transforms: Sequence[np.ndarray] | None = None,
    frame_transform: np.ndarray | None = None,
    min_points: int = 1,
    crop=None,
    outlier_removal: tuple[int, float] | None = None,
    pad: int = 0,
    frame_id: str = "map",
    progress: Progress | None = None,
    classes: Sequence[int] | None = None,
    returns: str = "all",
    warn: Callable[[str], None] | None = None,
    recentre=None,
) -> VoxelGrid:
    """Reference grid of a mesh file, a world folder, or one or several cloud files.

    ``path`` is one path or a list. Meshes (and world folders, resolved to their mesh) are
    voxelised with ``method``; several meshes are merged. Clouds are read station by
    station (PTX/E57 carry one pose per station, points arrive in the file's common
    frame); ``transforms`` — one 4x4 per station, in file order — replace those poses.
    ``frame_transform`` (e.g. from ``mapqual align``) then moves everything into the
    reference frame. Sources of both kinds cannot be mixed.

    ``classes`` and ``returns`` filter the LAS/LAZ sources (`read_cloud`; other cloud formats
    are read whole, a filter without any LAS source is an error); the points each kept are in
    the grid's ``metadata["reference"]["las_filters"]``. A float32 cloud whose coordinate step
    exceeds ``res / 4`` is reported through ``warn`` (`mapqual.formats.clouds.precision`) and in
    ``metadata["reference"]["warnings"]``.

    ``recentre`` (``--recentre``: auto | none | ``"X Y Z"`` | a file with a stored shift, or a
    `Recentring`; `mapqual.formats.clouds.georef`) subtracts a shift from everything after
    ``frame_transform``, before ``crop`` (so ``crop`` is in the recentred frame); the shift and
    the sources' CRS are ``metadata["georef"]`` (also in the provenance). A grid beyond
    OctoMap's key range is refused, naming ``--recentre``.
    """
    paths = [Path(p) for p in ([path] if isinstance(path, (str, Path)) else path)]
    if not paths:
        raise ConfigError("build-reference needs at least one SOURCE")
    kinds = [source_kind(p) for p in paths]
    is_mesh = [k in ("mesh", "world") for k in kinds]
    if any(is_mesh) and not all(is_mesh):
        raise ConfigError(
            f"cannot mix meshes/worlds and point clouds in one reference: {[str(p) for p in paths]}"
        )
    F_T = None if frame_transform is None else check_transform(frame_transform, "--frame-transform")
    source = ", ".join(str(p) for p in paths)
    if all(is_mesh):
        if transforms is not None and len(transforms) not in (0, len(paths)):
            raise ConfigError(
                f"{len(transforms)} --transform given for {len(paths)} mesh sources; "
                "give one per mesh or none"
            )
        verts, tris, offset = [], [], 0
        for i, (p, kind) in enumerate(zip(paths, kinds, strict=True)):
            mesh = read_mesh(resolve_world_mesh(p) if kind == "world" else p)
            V = np.asarray(mesh.vertices, dtype=np.float64)
            if transforms:
                V = transform_points(check_transform(transforms[i], f"--transform #{i + 1}"), V)
            verts.append(V)
            tris.append(np.asarray(mesh.triangles, dtype=np.int64) + offset)
            offset += V.shape[0]
        V = np.concatenate(verts)
        if F_T is not None:
            V = transform_points(F_T, V)
        rc = _recentring(recentre, res, paths, plain=not transforms and F_T is None)
        rc.decide_points(V)
        if rc.shifting:
            V = V - rc.delta
        grid = voxelize_mesh(V, np.concatenate(tris), res, method, crop, pad, frame_id, source, progress)
        return _with_georef(grid, rc, source)
    stations: list = []  # Station
    names: list[str] = []
    filtering = classes is not None or returns != "all"
    fmts = [cloud_format(p) for p in paths]
    if filtering and "las" not in fmts:
        raise ConfigError(
            "{parameter} filters LAS/LAZ points by their class and return fields; none of the sources "
            f"is a LAS/LAZ file: {source}",
            parameter="classes" if classes is not None else "returns",
        )
    filtered, warnings = [], []
    for p, fmt in zip(paths, fmts, strict=True):
        options: dict = {"classes": classes, "returns": returns} if filtering and fmt == "las" else {}
        file_stations = read_cloud(p, **options)
        step_type = coordinate_dtype(p, fmt)
        for s in file_stations:
            stations.append(s)
            names.append(f"{p.name}:{s.name}" if s.name else f"{p.name}#{len(names)}")
            text = quantisation_warning(str(p), s.points, step_type, res)
            if text is not None:
                warnings.append(text)
                if warn is not None:
                    warn(text)
            if options:
                total = len(s) + sum(s.dropped.values())
                after_classes = total - s.dropped.get("classes", 0)
                filtered.append(
                    {
                        "file": names[-1],
                        "points": total,
                        "kept_by_classes": after_classes if classes is not None else None,
                        "kept_by_returns": len(s) if returns != "all" else None,
                    }
                )
    if transforms:
        if len(transforms) != len(stations):
            raise ConfigError(
                f"{len(transforms)} --transform given for {len(stations)} stations ({', '.join(names)}); "
                "give one per station, in file order, or none"
            )
    pairs = []
    for i, s in enumerate(stations):
        if transforms:
            # points arrive in the file's common frame: undo the header pose, apply the given one
            T = check_transform(transforms[i], f"--transform #{i + 1}") @ invert_pose(
                check_transform(s.transform, names[i])
            )
        else:
            T = np.eye(4)
        if F_T is not None:
            T = F_T @ T
        pairs.append((s.points, T))
    rc = _recentring(recentre, res, paths, plain=not transforms and F_T is None)
    if rc.pending:  # auto without a LAS header to decide from: the sources' box (reference frame)
        boxes = [transform_points(T, p).min(axis=0) for p, T in pairs if len(p)]
        boxes += [transform_points(T, p).max(axis=0) for p, T in pairs if len(p)]
        if boxes:
            rc.decide(np.min(boxes, axis=0), np.max(boxes, axis=0))
    if rc.shifting:
        pairs = [(p, rc.matrix() @ T) for p, T in pairs]
    grid = reference_from_clouds(pairs, res, min_points, crop, outlier_removal, pad, frame_id, source, names)
    grid = _with_georef(grid, rc, source)
    info = grid.metadata.setdefault("reference", {})
    if filtering:
        info["las_filters"] = {
            "classes": None if classes is None else [int(c) for c in classes],
            "returns": returns,
            "files": filtered,
        }
    if warnings:
        info["warnings"] = warnings
    return grid


def _recentring(recentre, res: float, paths: list[Path], plain: bool):
    """The `Recentring` of a reference: the first LAS header's offset and box decide ``auto``
    when no transform moves the points (else their box does); the CRS from the files."""
    from mapqual.formats.clouds.georef import Recentring, source_hint

    if isinstance(recentre, Recentring):
        return recentre
    hint = source_hint(paths)
    if not plain:
        hint = {"crs": hint["crs"]} if "crs" in hint else {}
    return Recentring(recentre, res=res, hint=hint, name=", ".join(str(p) for p in paths))


def _with_georef(grid: VoxelGrid, rc, source: str) -> VoxelGrid:
    """The grid with its georef record (``metadata["georef"]`` and in the provenance)."""
    record = rc.record()
    grid.metadata["georef"] = record
    if isinstance(grid.metadata.get("provenance"), dict):
        grid.metadata["provenance"]["georef"] = record
    return grid
