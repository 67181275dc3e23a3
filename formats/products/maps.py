"""Maps: one reader for every map file (OctoMap ``.ot``/``.bt``, mapqual's ``.npz`` grid).

``read_map(path)`` returns the map as a dense `VoxelGrid` whatever the file: an OctoMap
``.ot`` (log-odds tree) or ``.bt`` (max-likelihood tree, read as the clamping log-odds), or
mapqual's ``.npz`` grid, dense or sparse (``build-map --sparse``; densified over its keys'
box), or a tiled map folder (``build-map --tile``; its tiles merged,
`mapqual.formats.products.tiled_map`). Every command that takes a map (``eval-metrics``,
``extract-cuboids``, ``plan-nbv``, ``predict-quality``) reads it here, so they accept the
same files and word a wrong one the same way; ``option`` (``"--map"``) names the flag in
messages. The suffixes come from the kinds table (`mapqual.formats.kinds.MAP_SUFFIXES`).

``export_occupied_cloud(map, cloud)`` goes the other way for CloudCompare / PDAL users: the
centres of the voxels above an occupancy threshold as a ``.ply``/``.pcd``/``.las``/``.laz``/``.xyz``
cloud with the probability per point (``mapqual convert MAP cloud.ply``). A map recentred from
survey coordinates (``--recentre``, `mapqual.formats.clouds.georef`) is written back in them
(``recentre="restore"``: the stored shift added in float64; LAS keeps 1 mm with its offset
near the points and gets the stored CRS) or as mapped (``"keep"``: the shift in the provenance).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.grid import VoxelGrid, key_to_coord
from mapqual.formats.kinds import MAP_SUFFIXES


def _where(path: Path, option: str | None) -> str:
    return f"{option} {path}" if option else str(path)


def map_suffix(path: str | Path, option: str | None = None) -> str:
    """The (lower-case) suffix of a map file name: ``.ot``, ``.bt`` or ``.npz``.

    Raises `FormatError` for any other, naming ``option`` (e.g. ``"-o"``) when given.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MAP_SUFFIXES:
        raise FormatError(
            f"{_where(p, option)}: unknown map format {suffix!r}; expected .ot (OctoMap log-odds), "
            ".bt (OctoMap binary) or .npz (dense grid)"
        )
    return suffix


def read_map(
    path: str | Path, option: str | None = None, warn: Callable[[str], None] | None = None
) -> VoxelGrid:
    """A map file as a dense `VoxelGrid` (``.npz`` as stored, ``.ot``/``.bt`` as log-odds).

    ``option`` names the flag the path came from in messages; ``warn`` (e.g. the CLI's
    warning printer) is told about bytes after an OctoMap tree, which are ignored.
    """
    p = Path(path)
    if p.is_dir():  # build-map --tile's folder: the tiles merged (the whole map must fit in memory)
        from mapqual.formats.products.tiled_map import read_tiled_map

        return read_tiled_map(p, option)
    suffix = map_suffix(p, option)
    if suffix == ".npz":
        from mapqual.formats.products.cuboid_file import is_cuboids_file
        from mapqual.formats.products.grid_npz import load_grid_npz

        if is_cuboids_file(p):
            raise ConfigError(
                f"{_where(p, option)}: is a cuboids file, not a map "
                "(eval-metrics and extract-cuboids take it as --reference)"
            )
        return load_grid_npz(p)
    from mapqual.formats.octomap.tree_files import read_octree

    grid = read_octree(p)
    if warn is not None and grid.metadata.get("trailing_bytes"):
        warn(
            f"{_where(p, option)}: {grid.metadata['trailing_bytes']} bytes after the OctoMap tree ignored "
            "(a damaged file, or several trees in one file?)"
        )
    return grid


# ------------------------------------------------------------------ occupied voxels as a cloud
CLOUD_EXPORT_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".xyz")  # formats that keep a named float field
CLOUD_RECENTRE = ("restore", "keep")  # convert --recentre of a cloud OUT; the first is the default


def is_cloud_export(path: str | Path) -> bool:
    """Whether ``path`` names a point cloud that `export_occupied_cloud` writes."""
    return Path(path).suffix.lower() in CLOUD_EXPORT_SUFFIXES


def _probability(logodds) -> np.ndarray:
    """Occupancy probability (float32) of log-odds, as `VoxelGrid.probability` computes it."""
    with np.errstate(over="ignore"):
        return (1.0 / (1.0 + np.exp(-np.asarray(logodds, np.float64)))).astype(np.float32)


def occupied_voxels(
    path: str | Path, threshold: float = 0.5, bbox=None, option: str | None = None
) -> tuple[np.ndarray, np.ndarray, float, dict | None]:
    """The voxels of a map file with probability ``p > threshold``: keys (M, 3) int64 in key
    order, ``p`` (M,) float32, the resolution and the map's own provenance.

    ``.ot``/``.bt`` trees are read sparsely (a pruned leaf above the threshold gives each of
    its voxels); ``bbox`` (XMIN YMIN ZMIN XMAX YMAX ZMAX, m) keeps the voxels it touches.
    """
    from mapqual.formats.octomap import tree_files

    p = Path(path)
    thr = np.float64(threshold)
    if map_suffix(p, option) == ".npz":
        grid = read_map(p, option)
        prob = grid.probability()
        with np.errstate(invalid="ignore"):
            idx = np.argwhere(prob > thr)  # unknown (NaN) is never above
        keys, vals = idx + grid.origin_key, prob[tuple(idx.T)]
        res, prov = grid.res, grid.metadata.get("provenance")
    else:
        lv = tree_files.read_octree_leaves(p)
        leaf_p = _probability(lv.values)
        sel = leaf_p > thr
        sub = tree_files.OctreeLeaves(lv.keys[sel], lv.depth[sel], lv.values[sel], lv.res).expanded()
        keys, vals = sub.keys, _probability(sub.values)
        res, prov = lv.res, lv.provenance
    if bbox is not None:
        kmin, kmax = tree_files.metric_box_keys(bbox, res)
        inside = np.all((keys >= kmin) & (keys < kmax), axis=1)
        keys, vals = keys[inside], vals[inside]
    order = np.lexsort(keys.T[::-1])
    return keys[order], vals[order], float(res), prov


def export_occupied_cloud(
    map_path: str | Path,
    out: str | Path,
    threshold: float = 0.5,
    bbox=None,
    option: str | None = None,
    parameters: dict | None = None,
    recentre: str = CLOUD_RECENTRE[0],
) -> dict:
    """Write the centres of the voxels with ``p > threshold`` as a point cloud, atomically.

    ``out``: ``.ply``, ``.pcd``, ``.las``, ``.laz`` or ``.xyz`` (`mapqual.formats.clouds.reader.write_cloud`);
    each point carries its voxel's probability as the float32 field ``probability`` (a PLY
    vertex property, a PCD field, a LAS extra dimension, an XYZ column; not intensity), the provenance
    names the map and keeps its own. LAS stores coordinates to 1 mm (`write_las`'s scale), so
    centres are exact for resolutions that are multiples of 2 mm. Raises `ConfigError`, and
    writes nothing, when no voxel passes. Returns the counts for the command's summary.

    A map recentred by a shift ``s`` (its georef record): ``recentre="restore"`` writes
    ``centre + s`` (the survey's coordinates: float64 in PLY/PCD where float32 would round
    them, 17 digits in XYZ, 1 mm in LAS from an offset at ``s``) and records shift 0 with
    the map's CRS, which a LAS file also declares in its CRS VLR (`write_las`); ``"keep"``
    writes the map's coordinates and keeps the map's record (shift and CRS) in the provenance
    only. ``--bbox`` is in the map's frame either way. A map without a shift is written as it is.
    """
    from mapqual.formats.clouds.georef import georef_shift, shift_text, stored_georef
    from mapqual.formats.clouds.reader import write_cloud

    if not 0.0 <= float(threshold) < 1.0:
        raise ConfigError(f"--occ-threshold must be a probability in [0, 1); got {threshold!r}")
    if recentre not in CLOUD_RECENTRE:
        raise ConfigError(
            f"{{parameter}} of a cloud export must be one of {', '.join(CLOUD_RECENTRE)}; got {recentre!r}",
            parameter="recentre",
        )
    q = Path(out)
    if not is_cloud_export(q):
        raise FormatError(
            f"{q}: convert exports occupied voxels as {', '.join(CLOUD_EXPORT_SUFFIXES)}; "
            f"got {q.suffix or 'no suffix'!r}"
        )
    keys, prob, res, source_prov = occupied_voxels(map_path, threshold, bbox, option)
    if not len(keys):
        raise ConfigError(
            f"{_where(Path(map_path), option)}: no voxel has p > {float(threshold):g}"
            + (" inside --bbox" if bbox is not None else "")
            + "; nothing written (lower --occ-threshold)"
        )
    params = {"input": str(map_path), "occ_threshold": float(threshold), "res": res, "recentre": recentre}
    params["bbox"] = [float(v) for v in np.ravel(bbox)] if bbox is not None else None
    georef = stored_georef({"provenance": source_prov})
    shift = georef_shift(georef)
    points = key_to_coord(keys, res)
    extra: dict = {"source": str(map_path), "source_provenance": source_prov}
    restored = georef is not None and recentre == "restore" and bool(np.any(shift != 0))
    if restored:
        points = points + shift  # float64: the survey's coordinates
        extra["georef"] = {
            "shift": [0.0, 0.0, 0.0],
            "crs": (georef or {}).get("crs"),
            "how": f"convert --recentre restore: the map's shift {shift_text(shift)} m added back",
            "restored_shift": [float(v) for v in shift],
        }
    elif georef is not None:
        extra["georef"] = dict(georef)  # keep: coordinates as mapped, the shift stays on record
    write_cloud(
        q, points, {"probability": prob}, parameters=params | (parameters or {}), extra_provenance=extra
    )
    return {
        "points": int(len(keys)),
        "res": res,
        "occ_threshold": float(threshold),
        "probability_min": float(prob.min()),
        "probability_max": float(prob.max()),
        "shift": [float(v) for v in shift],
        "restored": restored,
        "crs": (georef or {}).get("crs"),
    }
