"""Maps, references and their cuboids as eval-metrics, extract-cuboids and show-cuboid read them.

A map is a ``.npz`` dense grid or an OctoMap ``.ot``/``.bt`` (or a `VoxelGrid` already in
memory), or a point cloud voxelised like build-reference at the reference's resolution
(values 0/1, with a warning); a reference is a reference grid ``.npz`` / ``.ot`` / ``.bt``
(build-reference's trees read back as 0/1), a cuboids file (a `CuboidSet`), or a mesh /
world folder / point cloud voxelised on the fly at the map's resolution. A binary grid as
the map, or an occupancy map as the reference, is warned about as a likely swap. Messages
name the command-line flags (``--map``, ``--reference``) as the CLI always has; warnings
go to the caller's ``warn`` (nothing is printed here).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, GridError, ReferenceError_
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.quality.cuboids import CuboidSet

UNITS_RATIO = 100.0  # a source this many times larger (or smaller) than the map: mm vs m?

WarnFn = Callable[[str], None]


def _no_warn(text: str) -> None:
    pass


def span(lo, hi) -> str:
    """``"x y z a..b c..d e..f m"``: a box's extent for messages (metres, one decimal)."""
    return "x y z " + " ".join(f"{a:.1f}..{b:.1f}" for a, b in zip(lo, hi, strict=False)) + " m"


def load_map(path, warn: WarnFn = _no_warn) -> VoxelGrid:
    """A map: ``.npz`` dense grid, or OctoMap ``.ot``/``.bt`` (`formats.products.maps.read_map`);
    a reference grid (binary, or a tree build-reference wrote) is read but warned about."""
    from mapqual.formats.products.maps import read_map

    grid = read_map(path, option="--map", warn=warn)
    if grid.kind == "binary" or is_reference_tree(grid):
        warn(
            f"--map {path} is a reference grid (0/1, from build-reference), not an occupancy map: "
            "--map and --reference swapped?"
        )
    return grid


def is_las(path) -> bool:
    """Whether a path is a LAS/LAZ file (the inputs ``--classes`` / ``--returns`` filter)."""
    from mapqual.formats.clouds.reader import cloud_format

    p = Path(path)
    try:
        return p.is_file() and cloud_format(p) == "las"
    except Exception:  # not a cloud suffix at all
        return False


def las_filter_keywords(inputs, classes, returns: str = "all") -> dict:
    """``{"classes": (...), "returns": ...}`` when filtering (``classes`` a comma list or
    numbers, parsed), {} otherwise; a filter when none of ``inputs`` (paths; other objects
    skipped) is a LAS/LAZ file is a `ConfigError` naming the parameter."""
    from mapqual.formats.clouds.survey import RETURNS, parse_classes

    if isinstance(classes, str):
        classes = parse_classes(classes)
    elif classes is not None:
        classes = parse_classes(",".join(str(int(c)) for c in classes))
    if returns not in RETURNS:
        raise ConfigError(
            f"{{parameter}} must be one of {', '.join(RETURNS)}; got {returns!r}", parameter="returns"
        )
    if classes is None and returns == "all":
        return {}
    files = [str(x) for x in inputs if isinstance(x, (str, Path))]
    if not any(is_las(x) for x in files):
        raise ConfigError(
            "{parameter} filters LAS/LAZ points by their class and return fields; neither the map nor the "
            f"reference is a LAS/LAZ file: {', '.join(files)}",
            parameter="classes" if classes is not None else "returns",
        )
    return {"classes": classes, "returns": returns}


def _las_filters(path, classes, returns) -> dict:
    """The ``classes`` / ``returns`` keywords of `reference_from_path` for ``path``: the
    filters for a LAS/LAZ file, none for any other source (read whole)."""
    if (classes is None and returns == "all") or not is_las(path):
        return {}
    return {"classes": classes, "returns": returns}


def is_map_cloud(path) -> bool:
    """Whether a ``--map`` path is a point cloud (voxelised at the reference's resolution)."""
    from mapqual.formats.kinds import detect

    p = Path(path)
    return p.is_file() and detect(p, ("mesh", "cloud")) == "cloud"


def map_from_cloud(
    path,
    res: float,
    min_points: int = 1,
    bbox=None,
    warn: WarnFn = _no_warn,
    recentre=None,
    classes=None,
    returns: str = "all",
) -> VoxelGrid:
    """A point cloud as a map: voxelised like build-reference at ``res`` (occupied 1, empty 0
    inside the cloud's box, cropped to ``bbox``), with the warning that the probability
    metrics then compare binary grids. A LAS/LAZ cloud is filtered by ``classes`` / ``returns``."""
    from mapqual.formats.clouds.reference_sources import reference_from_path

    filters = _las_filters(path, classes, returns)
    try:
        grid = reference_from_path(
            Path(path), res, min_points=min_points, crop=bbox, warn=warn, recentre=recentre, **filters
        )
    except ReferenceError_ as err:
        if bbox is None or not str(err).startswith("--crop "):
            raise
        raise ReferenceError_(
            f"--map {path}: none of its points lies in the reference's box ({span(bbox[:3], bbox[3:])}): "
            "not the same frame, or not the same units (metres)?"
        ) from None
    grid.metadata["map_from_cloud"] = {"source": str(path), "res": float(res), "min_points": int(min_points)}
    warn(
        f"--map {path} is a point cloud, voxelised at the reference's {res:g} m like build-reference "
        "(values 0/1): DKL, L1 and WD then compare binary grids, not occupancy probabilities"
    )
    return grid


def is_reference_tree(grid: VoxelGrid) -> bool:
    """Whether an OctoMap tree was written by build-reference (its provenance says so)."""
    prov = (grid.metadata or {}).get("source_provenance") or {}
    params = prov.get("parameters") or {}
    return "build-reference" in str(prov.get("command", "")) or {"sources", "min_points"} <= set(params)


def _reference_tree(grid: VoxelGrid) -> VoxelGrid:
    """A build-reference ``.ot``/``.bt`` back as the binary grid it was written from
    (log-odds >= 0 occupied = 1, below = 0, unknown stays NaN)."""
    v = grid.values
    out = np.where(np.isnan(v), np.float32(np.nan), (v >= 0).astype(np.float32)).astype(np.float32)
    return VoxelGrid(out, grid.res, grid.origin_key, "binary", grid.frame_id, dict(grid.metadata))


def load_reference(
    path,
    res: float | None,
    method: str = "exact",
    min_points: int = 1,
    bbox=None,
    warn: WarnFn = _no_warn,
    recentre=None,
    classes=None,
    returns: str = "all",
):
    """A reference grid (``.npz``, or build-reference's ``.ot``/``.bt`` read back as 0/1; any
    other tree stays an occupancy map), a cuboids file (returns a CuboidSet), or a mesh / world
    folder / point cloud voxelised on the fly at ``res`` (cropped to ``bbox``, the map's box; a
    LAS/LAZ cloud filtered by ``classes`` / ``returns``)."""
    p = Path(path)
    if p.suffix.lower() == ".npz":
        from mapqual.formats.products.cuboid_file import is_cuboids_file, load_cuboids
        from mapqual.formats.products.grid_npz import load_grid_npz

        return load_cuboids(p) if is_cuboids_file(p) else load_grid_npz(p)
    if p.suffix.lower() in (".ot", ".bt"):  # build-reference's trees; an occupancy map is warned about
        from mapqual.formats.products.maps import read_map

        tree = read_map(p, option="--reference", warn=warn)
        return _reference_tree(tree) if is_reference_tree(tree) else tree
    if res is None:
        raise ConfigError(
            f"--reference {p}: building a reference on the fly needs the map's resolution; give --map"
        )
    from mapqual.formats.clouds.reference_sources import reference_from_path, source_kind

    try:
        filters = _las_filters(p, classes, returns)
        ref = reference_from_path(
            p, res, method=method, min_points=min_points, crop=bbox, warn=warn, recentre=recentre, **filters
        )
    except ReferenceError_ as err:
        if bbox is None or not str(err).startswith("--crop "):
            raise
        raise ReferenceError_(
            f"--reference {p}: nothing of it lies in the map's box ({span(bbox[:3], bbox[3:])}): "
            "not the same frame, or not the same units (metres)?"
        ) from None
    if bbox is not None:
        _warn_on_scale(p, ref.metadata.get("reference", {}).get("source_bbox"), bbox, warn)
    if bbox is not None and source_kind(p) in ("mesh", "world"):
        ref = _pad_to_box(ref, bbox)  # a mesh describes all space: off the surface is empty
    return ref


def _warn_on_scale(path, source_bbox, bbox, warn: WarnFn) -> None:
    """Warn when an on-the-fly reference source and the map differ in size by more than
    `UNITS_RATIO` (largest extent): most likely different units (mm, cm, ft vs m)."""
    if not source_bbox:
        return
    src = float(np.max(np.subtract(source_bbox[1], source_bbox[0])))
    box = np.asarray(bbox, dtype=np.float64)
    mp = float(np.max(box[3:] - box[:3]))
    if src > 0 and mp > 0 and not (1.0 / UNITS_RATIO <= src / mp <= UNITS_RATIO):
        warn(
            f"--reference {path} spans {src:.4g} m, the map {mp:.4g} m ({src / mp:.3g}x): different units "
            "(mm, cm, ft vs m)? Only the part inside the map's box is compared"
        )


def _pad_to_box(grid: VoxelGrid, bbox) -> VoxelGrid:
    """The grid enlarged with empty (0) voxels to cover ``bbox`` (voxel boundaries)."""
    lo = np.minimum(np.round(np.asarray(bbox[:3]) / grid.res).astype(np.int64) + KEY_OFFSET, grid.origin_key)
    hi = np.maximum(
        np.round(np.asarray(bbox[3:]) / grid.res).astype(np.int64) + KEY_OFFSET, grid.origin_key + grid.shape
    )
    v = np.zeros(tuple(hi - lo), np.float32)
    o = grid.origin_key - lo
    v[o[0] : o[0] + grid.shape[0], o[1] : o[1] + grid.shape[1], o[2] : o[2] + grid.shape[2]] = np.nan_to_num(
        grid.values
    )
    return VoxelGrid(
        v, grid.res, lo, "binary", grid.frame_id, dict(grid.metadata) | {"padded_to": list(map(float, bbox))}
    )


def _name(obj, default: str) -> str:
    """How messages name an input: its path, or ``default`` for an object in memory."""
    return str(obj) if isinstance(obj, (str, Path)) else default


def map_sensor_model(grid: VoxelGrid) -> dict:
    """The sensor model a map was built with, from its metadata (build-map's ``.npz`` keeps
    ``parameters``, its ``.ot``/``.bt`` the provenance's): ``prob_hit``, ``clamp_max``,
    ``scans`` (None when unrecorded) and ``recorded`` (False: OctoMap's defaults 0.7 / 0.971)."""
    meta = grid.metadata or {}
    prov = meta.get("source_provenance") or meta.get("provenance") or {}
    params = meta.get("parameters") or prov.get("parameters") or {}
    stats = meta.get("stats") or prov.get("mapping") or {}
    try:
        hit, cmax = float(params["prob_hit"]), float(params["clamp_max"])
        recorded = True
    except (KeyError, TypeError, ValueError):
        hit, cmax, recorded = 0.7, 0.971, False
    scans = stats.get("scans") if isinstance(stats, dict) else None
    return {
        "prob_hit": hit,
        "clamp_max": cmax,
        "scans": int(scans) if isinstance(scans, (int, float)) else None,
        "recorded": recorded,
    }


def make_cuboids(
    map_in,
    ref_in,
    cuboid: float,
    z_offset: float,
    crop,
    method: str = "exact",
    min_points: int = 1,
    *,
    warn: WarnFn = _no_warn,
    check_cuboids_file: Callable[[object, CuboidSet], None] | None = None,
    recentre=None,
    classes=None,
    returns: str = "all",
) -> CuboidSet:
    """The CuboidSet for (MAP, REF) as eval-metrics and extract-cuboids understand them.

    ``map_in``: a path, a `VoxelGrid` or None (reference only); ``ref_in``: a path, a
    `VoxelGrid` or a `CuboidSet`. ``check_cuboids_file(ref_in, cset)`` is called when the
    reference is a cuboids file (which keeps its own tiling): the CLI refuses flags given
    that would change it. ``recentre`` (eval-metrics' ``--recentre``, a
    `mapqual.formats.clouds.georef.ComparisonFrame`): auto = grids with different stored
    shifts (or CRSs) are refused, clouds take the grids' shift; ``X Y Z`` or a FILE = every
    input moved into that shift's frame; none = as stored. The frame is ``metadata["georef"]``.
    ``classes`` / ``returns`` filter the LAS/LAZ clouds among the inputs (other inputs are read whole).
    """
    from mapqual.formats.clouds.georef import ComparisonFrame

    las = {"classes": classes, "returns": returns}
    frame = ComparisonFrame(recentre)
    map_path, ref_path = _name(map_in, "<map>"), _name(ref_in, "<reference>")
    ref = ref_in if isinstance(ref_in, (VoxelGrid, CuboidSet)) else None
    if map_in is None or isinstance(map_in, VoxelGrid):
        grid = map_in if map_in is None else frame.take(map_in, f"--map {map_path}")
    elif is_map_cloud(map_in):  # voxelised at the reference's resolution: the reference comes first
        if ref is None and Path(ref_in).suffix.lower() not in (".npz", ".ot", ".bt"):
            raise ConfigError(
                f"--map {map_path} is a point cloud, voxelised at the reference's resolution: --reference "
                "must then be a grid (.npz, .ot or .bt from build-reference)"
            )
        if ref is None:
            ref = load_reference(ref_in, None, method, min_points, None, warn)
        ref = frame.take(ref, f"--reference {ref_path}")
        ref_box = (*ref.bbox_min, *ref.bbox_max) if isinstance(ref, VoxelGrid) else None
        grid = map_from_cloud(map_in, ref.res, min_points, ref_box, warn, recentre=frame.cloud_spec(), **las)
    else:
        grid = frame.take(load_map(map_in, warn), f"--map {map_path}")
    box = None if grid is None else (*grid.bbox_min, *grid.bbox_max)
    if ref is None:
        res = grid.res if grid is not None else None
        ref = load_reference(ref_in, res, method, min_points, box, warn, recentre=frame.cloud_spec(), **las)
    ref = frame.take(ref, f"--reference {ref_path}")  # a grid file: its stored shift checked (or moved)
    if isinstance(ref, CuboidSet):
        if check_cuboids_file is not None:
            check_cuboids_file(ref_in, ref)
        if not len(ref):
            raise ConfigError(f"--reference {ref_path}: the cuboids file holds no cuboid")
        if grid is None:
            return ref
        from mapqual.core.quality.cuboids import attach_map

        try:
            cs = attach_map(ref, grid)
        except GridError as err:  # name the files and their extents
            lo = ref.min_corner.min(axis=0)
            hi = ref.min_corner.max(axis=0) + ref.cuboid
            raise GridError(
                f"--map {map_path} ({span(grid.bbox_min, grid.bbox_max)}) vs --reference {ref_path} "
                f"({span(lo, hi)}): {err}"
            ) from None
        cs.metadata["map_sensor_model"] = map_sensor_model(grid)
        cs.metadata["georef"] = frame.result_record()
        return cs
    if ref.kind in ("probability", "logodds"):
        warn(
            f"--reference {ref_path} is an occupancy map (kind {ref.kind!r}), not a reference grid "
            "(binary, from build-reference): its voxels above 0.5 count as the reference's occupied ones"
            + ("" if grid is None else "; --map and --reference swapped?")
        )
    from mapqual.core.quality.cuboids import extract_cuboids, extract_reference_cuboids

    if grid is None:
        return extract_reference_cuboids(ref, cuboid, z_offset, crop)
    if getattr(ref, "frame_id", None) and grid.frame_id != ref.frame_id:
        warn(
            f"--map {map_path} is in frame {grid.frame_id!r}, --reference {ref_path} in {ref.frame_id!r}; "
            "compared as if they were the same frame"
        )
    try:
        cs = extract_cuboids(grid, ref, cuboid, z_offset, crop)
    except GridError as err:  # name the files and their extents (non-overlap, resolution)
        raise GridError(
            f"--map {map_path} ({span(grid.bbox_min, grid.bbox_max)}) vs --reference {ref_path} "
            f"({span(ref.bbox_min, ref.bbox_max)}): {err}"
        ) from None
    cs.metadata["map_sensor_model"] = map_sensor_model(grid)
    cs.metadata["georef"] = frame.result_record()
    cs.metadata["inputs"] = {
        "map": str(Path(map_path).resolve()) if isinstance(map_in, (str, Path)) else None,
        "reference": str(Path(ref_path).resolve()) if isinstance(ref_in, (str, Path)) else None,
    }
    if cs.rec is None:  # pragma: no cover
        raise ConfigError("no reconstruction")
    return cs


def input_fingerprint(path) -> dict | None:
    """Size and modification time of an input file (None for a folder or a missing path):
    recorded in summary.json so show-cuboid can tell when a file changed since."""
    p = Path(path)
    if not p.is_file():
        return None
    st = p.stat()
    return {"bytes": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def map_names(maps) -> list[str]:
    """How tables name several maps: each file's name, or for equal names the shortest
    distinguishing tail of its path (``run1/map.ot``, ``run2/map.ot``; ``#2``... for the same
    path twice); ``map1``, ``map2``... for grids in memory."""
    paths = [Path(m) if isinstance(m, (str, Path)) else None for m in maps]
    names = [p.name if p is not None else f"map{i + 1}" for i, p in enumerate(paths)]
    for depth in range(2, 64):
        dup = {n for n in names if names.count(n) > 1}
        if not dup:
            break
        for i, p in enumerate(paths):
            if names[i] in dup and p is not None and len(p.parts) >= depth:
                names[i] = "/".join(p.parts[-depth:])
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        seen[n] = seen.get(n, 0) + 1
        if seen[n] > 1 or names.count(n) > 1:
            names[i] = f"{n}#{seen[n]}"
    return names


def make_common_cuboids(
    maps,
    ref_in,
    cuboid: float,
    z_offset: float,
    crop,
    method: str = "exact",
    min_points: int = 1,
    *,
    names: list[str] | None = None,
    warn: WarnFn = _no_warn,
    check_cuboids_file: Callable[[object, CuboidSet], None] | None = None,
    recentre=None,
    classes=None,
    returns: str = "all",
) -> list[CuboidSet]:
    """One `CuboidSet` per map, all on the same cuboids (`extract_common_cuboids`): the
    reference's cuboids inside ``crop`` when given, otherwise those wholly inside at least
    one map's grid. Inputs are read as `make_cuboids` reads them (a point-cloud map is
    voxelised at the reference grid's resolution); a warning per map says how many common
    cuboids its grid does not wholly cover (kept, their voxels outside it unknown).
    ``recentre``, ``classes`` and ``returns`` as in `make_cuboids`, for every input."""
    from mapqual.core.quality.cuboids import extract_common_cuboids
    from mapqual.formats.clouds.georef import ComparisonFrame

    names = names or map_names(maps)
    las = {"classes": classes, "returns": returns}
    frame = ComparisonFrame(recentre)
    ref_path = _name(ref_in, "<reference>")
    ref = ref_in if isinstance(ref_in, (VoxelGrid, CuboidSet)) else None
    clouds = [not isinstance(m, VoxelGrid) and is_map_cloud(m) for m in maps]
    if any(clouds) and ref is None:
        if Path(ref_in).suffix.lower() not in (".npz", ".ot", ".bt"):
            first = next(m for m, c in zip(maps, clouds, strict=True) if c)
            raise ConfigError(
                f"--map {first} is a point cloud, voxelised at the reference's resolution: --reference "
                "must then be a grid (.npz, .ot or .bt from build-reference)"
            )
        ref = load_reference(ref_in, None, method, min_points, None, warn)
        ref = frame.take(ref, f"--reference {ref_path}")
    grids = []
    for n, m, cloud in zip(names, maps, clouds, strict=True):
        if isinstance(m, VoxelGrid):
            grids.append(frame.take(m, f"--map {n}"))
        elif cloud:
            if isinstance(ref, CuboidSet):
                raise ConfigError(
                    f"--map {m} is a point cloud: --reference must be a grid (.npz, .ot or .bt from "
                    "build-reference), not a cuboids file"
                )
            assert isinstance(ref, VoxelGrid)
            box = (*ref.bbox_min, *ref.bbox_max)
            spec = frame.cloud_spec()
            grids.append(map_from_cloud(m, ref.res, min_points, box, warn, recentre=spec, **las))
        else:
            grids.append(frame.take(load_map(m, warn), f"--map {m}"))
    res = {float(g.res) for g in grids}
    if len(res) > 1:
        raise GridError(
            "--map: the maps differ in resolution ("
            + ", ".join(f"{n} {g.res:g} m" for n, g in zip(names, grids, strict=True))
            + "); rebuild them at one resolution to compare them on one cuboid set"
        )
    if ref is None:
        lo = np.min([g.bbox_min for g in grids], axis=0)
        hi = np.max([g.bbox_max for g in grids], axis=0)
        box = tuple(crop) if crop is not None else (*lo, *hi)
        ref = load_reference(
            ref_in, grids[0].res, method, min_points, box, warn, recentre=frame.cloud_spec(), **las
        )
    ref = frame.take(ref, f"--reference {ref_path}")  # a grid file: its stored shift checked (or moved)
    if isinstance(ref, CuboidSet):
        if check_cuboids_file is not None:
            check_cuboids_file(ref_in, ref)
        if not len(ref):
            raise ConfigError(f"--reference {ref_path}: the cuboids file holds no cuboid")
    elif ref.kind in ("probability", "logodds"):
        warn(
            f"--reference {ref_path} is an occupancy map (kind {ref.kind!r}), not a reference grid "
            "(binary, from build-reference): its voxels above 0.5 count as the reference's occupied ones; "
            "--map and --reference swapped?"
        )
    ref_frame = getattr(ref, "frame_id", None)
    for n, g in zip(names, grids, strict=True):
        if ref_frame and g.frame_id != ref_frame:
            warn(
                f"--map {n} is in frame {g.frame_id!r}, --reference {ref_path} in {ref_frame!r}; "
                "compared as if they were the same frame"
            )
    try:
        sets, outside = extract_common_cuboids(grids, ref, cuboid, z_offset, crop)
    except GridError as err:  # name the files and their extents
        lo = np.min([g.bbox_min for g in grids], axis=0)
        hi = np.max([g.bbox_max for g in grids], axis=0)
        raise GridError(
            f"--map ({len(grids)} maps, {span(lo, hi)}) vs --reference {ref_path}: {err}"
        ) from None
    k = len(sets[0])
    where = "the --crop box" if crop is not None else "at least one map's grid"
    for n, m, g, out, cs in zip(names, maps, grids, outside, sets, strict=True):
        cs.metadata["map_sensor_model"] = map_sensor_model(g)
        cs.metadata["georef"] = frame.result_record()
        cs.metadata["inputs"] = {
            "map": str(Path(m).resolve()) if isinstance(m, (str, Path)) else None,
            "reference": str(Path(ref_path).resolve()) if isinstance(ref_in, (str, Path)) else None,
        }
        if out:
            warn(
                f"--map {n}: {out} of the {k} common cuboids (the reference's inside {where}) are not wholly "
                f"inside its grid ({span(g.bbox_min, g.bbox_max)}); kept for it with the voxels outside its "
                f"grid unknown (p 0.5), so they count as unobserved unless it observed their part; alone, "
                f"with the same options, it would be scored on {k - out} of them"
            )
    return sets
