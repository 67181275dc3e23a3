"""Simulator world folders: ``world.ply`` (the mesh), ``placements.csv`` (one row per asset,
header row first; its provenance in the table sidecar ``placements.csv.json``) and
``world.json`` (size, wall height, parameters, seed, provenance and the folder's own files),
as ``gen-world`` writes them; `load_world` also takes a bare mesh file.

The worlds themselves (`mapqual.core.sim.world.World`, `generate_world`) are pure arrays
and dataclasses in core; this module is their file form. Errors are `SimulationError`
naming the folder or file.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError, SimulationError
from mapqual.core.base.provenance import provenance as make_provenance
from mapqual.core.sim.assets import TriMesh
from mapqual.core.sim.world import PLACEMENT_COLUMNS, Placement, World
from mapqual.formats.clouds.meshes import Mesh, read_mesh, write_mesh
from mapqual.formats.files.atomic import atomic_dir
from mapqual.formats.products.study_table import write_table_csv

WORLD_FILES = ("world.json", "world.ply", "placements.csv", "placements.csv.json")


def _check_world_folder(folder: Path) -> None:
    """A world folder is replaced only when it holds nothing but what a previous `save_world`
    wrote there (``world.json`` lists it); any other non-empty folder is refused."""
    if not folder.exists():
        return
    if not folder.is_dir() or (any(folder.iterdir()) and not (folder / "world.json").exists()):
        raise SimulationError(
            f"{folder}: exists and is not a world folder; refusing to replace it (choose a new -o)"
        )
    try:
        listed = json.loads((folder / "world.json").read_text()).get("files")
    except (OSError, ValueError, AttributeError):
        listed = None
    own = set(listed) if isinstance(listed, list) else set(WORLD_FILES)
    extra = sorted(p.name for p in folder.iterdir() if p.name not in own and p.name != "world.json")
    if extra:
        shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
        raise SimulationError(
            f"{folder}: holds {len(extra)} entr{'y' if len(extra) == 1 else 'ies'} the previous "
            f"world did not write ({shown}); refusing to replace the folder: move them or choose a new -o"
        )


def save_world(world: World, folder: str | Path, provenance: dict | None = None, extra_files=()) -> Path:
    """Write ``world.ply``, ``placements.csv`` and ``world.json`` into ``folder`` atomically.

    An existing world folder is replaced as a whole if it holds only a previous world's
    files; any other non-empty folder is refused. ``extra_files``: names the caller writes
    into the folder afterwards (a preview), listed in ``world.json`` as the world's own."""
    folder = Path(folder)
    _check_world_folder(folder)
    prov = provenance or make_provenance(parameters=world.parameters)
    with atomic_dir(folder, result=False) as tmp:  # its own rule above: world folders only
        write_mesh(
            tmp / "world.ply", Mesh(world.mesh.vertices, world.mesh.triangles), parameters=world.parameters
        )
        table = {
            "asset": np.array([p.asset for p in world.placements], dtype=str),
            "model": np.array([int(p.model) for p in world.placements], dtype=np.int64),
            **{
                c: np.array([float(getattr(p, c)) for p in world.placements], dtype=np.float64)
                for c in PLACEMENT_COLUMNS[2:]
            },
        }
        write_table_csv(table, tmp / "placements.csv", {"provenance": prov})
        desc = {
            "name": world.name,
            "mesh": "world.ply",
            "placements": "placements.csv",
            "size": world.size,
            "wall_height": world.wall_height,
            "n_triangles": world.mesh.n_triangles,
            "parameters": world.parameters,
            "seed": world.seed,
            "provenance": prov,
            "files": sorted({*WORLD_FILES, *map(str, extra_files)}),
        }
        (tmp / "world.json").write_text(json.dumps(desc, indent=2) + "\n")
    return folder


def load_world(path: str | Path) -> World:
    """A world folder written by `save_world`, or a bare mesh file (PLY/STL/OBJ/OFF)."""
    path = Path(path)
    if not path.exists():
        raise SimulationError(f"{path}: no such world folder or mesh file")
    try:
        raw = read_mesh(path)
    except FormatError as err:
        raise SimulationError(str(err)) from err
    mesh = TriMesh(raw.vertices, raw.triangles)
    if path.is_dir():
        meta_path = path / "world.json"
        try:
            meta = json.loads(meta_path.read_text())
            size, wall = float(meta["size"]), float(meta["wall_height"])
        except (ValueError, KeyError, TypeError) as err:
            raise SimulationError(f"{meta_path}: unreadable world description ({err})") from err
        placements = _read_placements(path / meta.get("placements", "placements.csv"))
        return World(
            mesh,
            placements,
            size,
            wall,
            meta.get("parameters", {}),
            meta.get("seed"),
            meta.get("name", path.name),
            path,
        )
    lo, hi = mesh.bounds()
    size = float(2 * max(np.abs(lo[:2]).max(), np.abs(hi[:2]).max()))
    return World(mesh, [], size, float(hi[2] - lo[2]), {"bare_mesh": str(path)}, None, path.stem, path)


def _read_placements(path: Path) -> list[Placement]:
    if not path.exists():
        return []
    out = []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in PLACEMENT_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise SimulationError(
                f"{path}: placement table lacks columns {missing}; expected {list(PLACEMENT_COLUMNS)}"
            )
        for i, row in enumerate(reader, start=2):
            try:
                out.append(
                    Placement(
                        row["asset"], int(row["model"]), *(float(row[c]) for c in PLACEMENT_COLUMNS[2:])
                    )
                )
            except ValueError as err:
                raise SimulationError(f"{path}:{i}: bad placement row {row!r} ({err})") from err
    return out
