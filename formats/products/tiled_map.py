"""Tiled maps: a folder of one OctoMap ``.ot`` per tile and ``index.json`` (``build-map --tile``).

Layout of ``MAP.tiles/`` (written atomically as a folder, `mapqual.formats.files.atomic.atomic_dir`)::

    index.json              format "mapqual-tiled-map", frame, res, tile size (m and voxels),
                            the mapper's parameters, provenance, per tile: file, known /
                            occupied / free voxels, key and metric bounding boxes, scans used
    tile_x<TX>_y<TY>.ot     the tile's voxels, an ordinary OctoMap .ot (tile (TX, TY) covers
                            x in [TX·T, (TX+1)·T), y in [TY·T, (TY+1)·T), every z)

Tiles are disjoint, so the whole map is the union of the tiles' leaves (`read_tiled_leaves`);
``read_map``, ``convert``, ``info`` read a tiled folder that way (it must fit in memory).
The geometry and the exactness argument are in `mapqual.core.mapping.tiles`.

`TileStore` (a `mapqual.core.runner.TaskStore`) writes each tile's ``.ot`` on the client as
the tiles' tasks (`mapqual.formats.products.tiled_task.map_tile_task`) return them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError, StudyError
from mapqual.core.base.grid import KEY_OFFSET
from mapqual.core.runner import TaskOutput

FORMAT = "mapqual-tiled-map"
FORMAT_VERSION = 1
INDEX = "index.json"


def tile_name(tx: int, ty: int) -> str:
    """The task id and file stem of tile (tx, ty)."""
    return f"tile_x{int(tx)}_y{int(ty)}"


class TileStore:
    """Writes each finished tile's ``.ot`` into ``folder`` (the client side of `run_tasks`).

    No resume: a tiled map is written in one go into a temporary folder, so the store
    holds no earlier result and keeps no manifest; ``tiles`` collects what the index lists.
    """

    def __init__(self, folder: Path, name: str, res: float, provenance: dict) -> None:
        self.folder = Path(folder)
        self.name = name
        self.res = float(res)
        self.provenance = provenance
        self.tiles: dict[str, dict] = {}

    def check(self) -> None:
        pass

    def read_manifest(self) -> dict | None:
        return None

    def saved(self, task_ids, digest: str) -> dict[str, bool]:
        return {}

    def start(self, manifest: dict | None) -> None:
        pass

    def save(self, task_id: str, output: TaskOutput, digest: str) -> None:
        from mapqual.formats.octomap.tree_files import OctreeLeaves, write_ot

        t = output.table
        keys = np.stack([np.asarray(t[c], np.int64) for c in ("kx", "ky", "kz")], axis=1)
        values = np.asarray(t["logodds"], np.float32)
        entry = {"tile": task_id, **output.meta}
        if len(keys):
            lv = OctreeLeaves.from_voxels(keys, values, self.res)
            name = f"{task_id}.ot"
            write_ot(self.folder / name, lv, provenance={**self.provenance, "tile": task_id})
            lo, hi = keys.min(axis=0), keys.max(axis=0) + 1
            occ = int(np.count_nonzero(values > 0))
            entry.update(
                file=name,
                known=int(len(keys)),
                occupied=occ,
                free=int(len(keys)) - occ,
                key_min=lo.tolist(),
                key_max=hi.tolist(),
                bbox_min=((lo - KEY_OFFSET) * self.res).tolist(),
                bbox_max=((hi - KEY_OFFSET) * self.res).tolist(),
            )
        else:
            entry.update(file=None, known=0, occupied=0, free=0)
        self.tiles[task_id] = entry

    def load(self, task_id: str) -> TaskOutput:
        raise StudyError(f"{self.name}: tiles are written, not read back")

    def undo(self) -> None:
        pass

    def finish(self) -> None:
        pass


def write_index(folder: Path, index: dict) -> None:
    """``index.json`` of a tiled map (the temporary folder is published by the caller)."""
    from mapqual.core.base.jsonsafe import json_safe

    (Path(folder) / INDEX).write_text(json.dumps(json_safe(index), indent=1, allow_nan=False) + "\n")


# --------------------------------------------------------------------------- reading
def is_tiled_map(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding a tiled map's ``index.json``."""
    p = Path(path)
    return p.is_dir() and (p / INDEX).is_file()


def read_tiled_index(path: str | Path, option: str | None = None) -> dict:
    """The checked ``index.json`` of a tiled map folder; a FormatError naming the folder otherwise."""
    p = Path(path)
    where = f"{option} {p}" if option else str(p)
    try:
        index = json.loads((p / INDEX).read_text())
    except FileNotFoundError:
        raise FormatError(f"{where}: not a tiled map (no {INDEX}; build one with build-map --tile)") from None
    except (OSError, ValueError) as err:
        raise FormatError(f"{where}: cannot read {INDEX} ({err})") from None
    if not isinstance(index, dict) or index.get("format") != FORMAT:
        raise FormatError(f"{where}: {INDEX} is not a mapqual tiled map's index (format {FORMAT!r})")
    if int(index.get("format_version", 0)) > FORMAT_VERSION:
        raise FormatError(
            f"{where}: tiled map format version {index.get('format_version')} is newer than this "
            f"mapqual reads ({FORMAT_VERSION}); update mapqual"
        )
    return index


def read_tiled_leaves(path: str | Path, option: str | None = None):
    """The whole map of a tiled folder as one `OctreeLeaves` (the tiles' voxels together)."""
    from mapqual.formats.octomap.tree_files import OctreeLeaves, read_octree_leaves

    p = Path(path)
    index = read_tiled_index(p, option)
    res = float(index["res"])
    keys, values = [], []
    for entry in index["tiles"]:
        if not entry.get("file"):
            continue
        f = p / entry["file"]
        if not f.is_file():
            raise FormatError(f"{f}: a tile listed in {p / INDEX} is missing; the tiled map is incomplete")
        lv = read_octree_leaves(f).expanded()
        if abs(lv.res - res) > 1e-6 * res:
            raise FormatError(f"{f}: resolution {lv.res:g} m, the index says {res:g} m")
        if len(lv) != int(entry.get("known", len(lv))):
            raise FormatError(f"{f}: holds {len(lv)} voxels, the index says {entry.get('known')}; damaged?")
        keys.append(lv.keys)
        values.append(lv.values)
    k = np.concatenate(keys) if keys else np.zeros((0, 3), np.int64)
    v = np.concatenate(values) if values else np.zeros(0, np.float32)
    return OctreeLeaves.from_voxels(k, v, res, provenance=index.get("provenance"))


def read_tiled_map(path: str | Path, option: str | None = None):
    """A tiled map as one dense log-odds `VoxelGrid` (fine for maps that fit in memory)."""
    index = read_tiled_index(path, option)
    grid = read_tiled_leaves(path, option).to_grid(frame_id=index.get("frame", "map"), name=str(path))
    grid.metadata["source"] = str(path)
    return grid


def describe_tiled_map(path: str | Path) -> dict:
    """``mapqual info MAP.tiles/``: resolution, tile size, tiles, voxel counts, bounding box."""
    index = read_tiled_index(path)
    tiles = index.get("tiles", [])
    full = [t for t in tiles if t.get("file")]
    out = {
        "path": str(path),
        "kind": "tiled-map",
        "frame": index.get("frame"),
        "res": index.get("res"),
        "tile_m": index.get("tile_m"),
        "tiles": len(full),
        "tiles_empty": len(index.get("tiles_empty", [])),  # met by a footprint, no voxel inside
        **{f"voxels_{k}": sum(int(t.get(k, 0)) for t in tiles) for k in ("known", "occupied", "free")},
        "scans": index.get("scans"),
        "parameters": {k: v for k, v in (index.get("parameters") or {}).items() if k != "ingest"},
    }
    if full:
        out["bbox_min"] = np.min([t["bbox_min"] for t in full], axis=0).tolist()
        out["bbox_max"] = np.max([t["bbox_max"] for t in full], axis=0).tolist()
    if index.get("provenance"):
        out["provenance"] = index["provenance"]
    return out
