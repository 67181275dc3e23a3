"""``mapqual info PATH [--json]``: what a file is and what it holds.

Dispatch by kind: bags and MCAP recordings (`describe_bag`), scan logs, point clouds
(`formats.clouds.describe_cloud`), meshes (`formats.meshes.describe_mesh`), OctoMap
``.bt``/``.ot`` (`formats.octomap_io.describe_octree`), dense grids ``.npz``
(`VoxelGrid.describe`) and OctoMap scan graphs (`formats.graph.describe_graph`).
Readers of other modules are imported lazily; a missing one is a clear `FormatError`.
"""
from __future__ import annotations

import click

CLOUD_SUFFIXES = (".pcd", ".las", ".laz", ".e57", ".pts", ".ptx", ".xyz", ".txt", ".bin", ".csv")
MESH_SUFFIXES = (".stl", ".obj", ".off")


def _ply_has_faces(path) -> bool:
    """Read the PLY header: a mesh when it declares a non-empty face element."""
    with open(path, "rb") as fh:
        head = fh.read(64 * 1024)
    end = head.find(b"end_header")
    for line in head[: end if end >= 0 else len(head)].decode("ascii", "replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[1] == "face":
            return parts[2].isdigit() and int(parts[2]) > 0
    return False


def _call(module: str, func: str, path, what: str):
    import importlib

    from mapqual.core.errors import FormatError

    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name == module:
            raise FormatError(f"{path}: describing {what} needs {module}, which is not available in this installation") from err
        raise
    fn = getattr(mod, func, None)
    if fn is None:
        raise FormatError(f"{path}: {module} has no {func}(); cannot describe {what}")
    return fn(path)


def _tag(kind: str, path, desc: dict) -> dict:
    """``path`` and ``kind`` first; a reader's own different ``kind`` is kept as ``<kind>_kind``."""
    desc = dict(desc)
    own = desc.pop("kind", kind)
    desc.pop("path", None)
    out = {"path": str(path), "kind": kind}
    if own != kind:
        out[f"{kind}_kind"] = own
    out.update(desc)
    return out


def describe_path(path) -> dict:
    """A JSON-serialisable description of any file mapqual reads."""
    from pathlib import Path

    from mapqual.core.errors import FormatError

    p = Path(path)
    if not p.exists():
        raise FormatError(f"{p}: no such file or folder")
    suffix = p.suffix.lower()
    if p.is_dir():
        if (p / "metadata.yaml").exists():
            from mapqual.formats.bags import describe_bag

            return describe_bag(p)
        return _tag("folder", p, _call("mapqual.formats.folder_source", "describe_folder", p, "a folder of scans"))
    if suffix == ".mcap":
        from mapqual.formats.scanlog import ScanLog, is_scanlog

        if is_scanlog(p):
            return ScanLog(p).describe()
        from mapqual.formats.bags import describe_bag

        return describe_bag(p)
    if suffix in (".bag", ".db3"):
        from mapqual.formats.bags import describe_bag

        return describe_bag(p)
    if suffix == ".npz":
        from mapqual.formats.grid_npz import load_grid_npz

        grid = load_grid_npz(p)
        desc = grid.describe()
        desc["grid_kind"] = desc.pop("kind")  # logodds | probability | binary
        return {"path": str(p), "kind": "grid", **desc, "metadata": grid.metadata}
    if suffix in (".bt", ".ot"):
        return _tag("octomap", p, _call("mapqual.formats.octomap_io", "describe_octree", p, "OctoMap files"))
    if suffix in (".graph", ".log"):
        return _tag("graph", p, _call("mapqual.formats.graph", "describe_graph", p, "scan graphs"))
    if suffix in MESH_SUFFIXES or (suffix == ".ply" and _ply_has_faces(p)):
        return _tag("mesh", p, _call("mapqual.formats.meshes", "describe_mesh", p, "meshes"))
    if suffix in CLOUD_SUFFIXES or suffix == ".ply":
        return _tag("cloud", p, _call("mapqual.formats.clouds", "describe_cloud", p, "point clouds"))
    raise FormatError(
        f"{p}: unknown file type {suffix!r}; mapqual describes bags (.bag/.mcap/.db3/ROS 2 folders), scan logs, "
        "clouds, meshes, OctoMap .bt/.ot, grids .npz and scan graphs .graph/.log"
    )


_DT = {1: "i8", 2: "u8", 3: "i16", 4: "u16", 5: "i32", 6: "u32", 7: "f32", 8: "f64"}


def _fmt(v) -> str:
    if isinstance(v, list) and v and all(isinstance(x, dict) and "name" in x and "datatype" in x for x in v):
        return " ".join(
            f"{x['name']}:{_DT.get(x['datatype'], x['datatype'])}{'x' + str(x['count']) if x.get('count', 1) > 1 else ''}@{x.get('offset')}"
            for x in v
        )
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)) and len(v) <= 8 and all(isinstance(x, (int, float)) for x in v):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        import json

        text = json.dumps(v, default=str)
        return text if len(text) <= 200 else text[:197] + "..."
    return "" if v is None else str(v)


def render(desc: dict, console) -> None:
    """Rich tables: one key/value table for scalars, one table per list of records."""
    from rich.table import Table

    title = f"{desc.get('kind', 'file')}: {desc.get('path', '')}"
    kv = Table(title=title, show_header=False)
    kv.add_column("key", style="bold")
    kv.add_column("value")
    sections = []
    for k, v in desc.items():
        if k in ("path", "kind"):
            continue
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            sections.append((k, v))
        elif isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()) and k != "provenance":
            sections.append((k, [{"name": name, **x} for name, x in v.items()]))
        else:
            kv.add_row(k, _fmt(v))
    console.print(kv)
    for name, rows in sections:
        cols: list[str] = []
        for r in rows:
            cols += [c for c in r if c not in cols]
        t = Table(title=name.replace("_", " "))
        for c in cols:
            t.add_column(c)
        for r in rows:
            t.add_row(*[_fmt(r.get(c)) for c in cols])
        console.print(t)


@click.command()
@click.argument("path", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print the description as JSON on stdout.")
def info(path: str, as_json: bool) -> None:
    """Describe a bag/MCAP, scan log, cloud, mesh, OctoMap file, grid or scan graph."""
    import json
    import sys

    desc = describe_path(path)
    if as_json:
        click.echo(json.dumps(desc, indent=2, default=str))
        return
    from rich.console import Console

    render(desc, Console(file=sys.stdout, width=120))
