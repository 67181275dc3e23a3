"""``mapqual info PATH [--json]``: what a file is and what it holds.

Dispatch by kind: bags and MCAP recordings (`describe_bag`), scan logs, point clouds
(`formats.clouds.describe_cloud`), meshes (`formats.meshes.describe_mesh`), OctoMap
``.bt``/``.ot`` (`formats.octomap_io.describe_octree`), dense grids ``.npz``
(`VoxelGrid.describe`) and OctoMap scan graphs (`formats.graph.describe_graph`).
Readers of other modules are imported lazily; a missing one is a clear `FormatError`.
"""

from __future__ import annotations

import click

from mapqual_cli import CONTEXT_SETTINGS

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

    from mapqual.core.base.errors import FormatError

    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name == module:
            raise FormatError(
                f"{path}: describing {what} needs {module}, which is not available in this installation"
            ) from err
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

    from mapqual.core.base.errors import FormatError

    p = Path(path)
    if not p.exists():
        raise FormatError(f"{p}: no such file or folder")
    suffix = p.suffix.lower()
    if p.is_dir():
        if (p / "metadata.yaml").exists():
            from mapqual.formats.recordings.bags import describe_bag

            return describe_bag(p)
        return _tag(
            "folder",
            p,
            _call("mapqual.formats.sources.folder_source", "describe_folder", p, "a folder of scans"),
        )
    if suffix == ".mcap":
        from mapqual.formats.recordings.scanlog import ScanLog, is_scanlog

        if is_scanlog(p):
            return ScanLog(p).describe()
        from mapqual.formats.recordings.bags import describe_bag

        return describe_bag(p)
    if suffix in (".bag", ".db3"):
        from mapqual.formats.recordings.bags import describe_bag

        return describe_bag(p)
    if suffix == ".npz":
        from mapqual.core.quality.cuboids import CUBOIDS_FORMAT
        from mapqual.formats.files.text_file import npz_format
        from mapqual.formats.products.grid_npz import load_grid_npz
        from mapqual.formats.products.stats_file import FORMAT_NAME as STATS_FORMAT

        fmt = npz_format(p)
        if fmt == STATS_FORMAT:
            from mapqual.formats.products.stats_file import load_stats_npz

            g = load_stats_npz(p)
            return {"path": str(p), "kind": "stats grid", **g.describe(), "metadata": g.metadata}
        if fmt == CUBOIDS_FORMAT:
            from mapqual.core.quality.cuboids import load_cuboids

            cs = load_cuboids(p)
            return {
                "path": str(p),
                "kind": "cuboids",
                "cuboids": len(cs),
                "n": int(cs.gt.shape[1]),
                "res": cs.res,
                "cuboid": cs.cuboid,
                "with_reconstruction": cs.rec is not None,
                "u_occ": int(cs.occ.sum()),
                "observed": int(cs.observed.sum()),
                "metadata": cs.metadata,
            }
        grid = load_grid_npz(p)
        desc = grid.describe()
        desc["grid_kind"] = desc.pop("kind")  # logodds | probability | binary
        return {"path": str(p), "kind": "grid", **desc, "metadata": grid.metadata}
    if suffix in (".bt", ".ot"):
        return _tag(
            "octomap", p, _call("mapqual.formats.octomap.tree_files", "describe_octree", p, "OctoMap files")
        )
    if suffix in (".graph", ".log"):
        return _tag("graph", p, _call("mapqual.formats.octomap.graph", "describe_graph", p, "scan graphs"))
    if suffix in MESH_SUFFIXES or (suffix == ".ply" and _ply_has_faces(p)):
        return _tag("mesh", p, _call("mapqual.formats.clouds.meshes", "describe_mesh", p, "meshes"))
    if suffix in CLOUD_SUFFIXES or suffix == ".ply":
        return _tag("cloud", p, _call("mapqual.formats.clouds.reader", "describe_cloud", p, "point clouds"))
    raise FormatError(
        f"{p}: unknown file type {suffix!r}; mapqual describes bags (.bag/.mcap/.db3/ROS 2 folders), scan logs, "
        "clouds, meshes, OctoMap .bt/.ot, grids .npz and scan graphs .graph/.log"
    )


_DT = {1: "i8", 2: "u8", 3: "i16", 4: "u16", 5: "i32", 6: "u32", 7: "f32", 8: "f64"}
_MAX_TEXT = 200


def _num(x) -> str:
    """A number for people: integers as such, 6 significant digits, but never an exponent
    for large values (stamps in seconds since 1970, UTM coordinates keep their decimals)."""
    if isinstance(x, bool) or not isinstance(x, float):
        return str(x)
    if x != x or x in (float("inf"), float("-inf")):
        return str(x)
    if x == int(x) and abs(x) < 1e15:
        return str(int(x))
    if abs(x) >= 1e5:
        return f"{x:.3f}".rstrip("0").rstrip(".")
    return f"{x:.6g}"


def _is_numbers(v) -> bool:
    return isinstance(v, (list, tuple)) and all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v
    )


def _is_matrix4(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == 4 and all(_is_numbers(r) and len(r) == 4 for r in v)


def _pose(v, with_translation: bool = True) -> str:
    """A 4x4 rigid transform in one short line: ``identity`` or roll/pitch/yaw (degrees) and t."""
    import numpy as np

    from mapqual.core.base.transforms import matrix_to_quat, quat_to_euler

    M = np.asarray(v, dtype=np.float64)
    if np.allclose(M, np.eye(4), atol=1e-12):
        return "identity"
    rpy = np.degrees(quat_to_euler(matrix_to_quat(M[:3, :3])))
    text = "rpy [" + ", ".join(f"{a:.4g}" for a in rpy) + "]°"
    if with_translation:
        text += " t [" + ", ".join(_num(float(x)) for x in M[:3, 3]) + "]"
    return text


def _fmt(v, row: dict | None = None) -> str:
    """One table cell: compact, readable, never a wall of digits (``--json`` has everything)."""
    if v is None or (isinstance(v, (list, tuple, dict)) and not v):
        return "-"
    if isinstance(v, list) and all(isinstance(x, dict) and "name" in x and "datatype" in x for x in v):
        return " ".join(
            f"{x['name']}:{_DT.get(x['datatype'], x['datatype'])}{'x' + str(x['count']) if x.get('count', 1) > 1 else ''}@{x.get('offset')}"
            for x in v
        )
    if isinstance(v, (int, float)):
        return _num(v)
    if isinstance(v, dict) and v.get("producer") and "command" in v:  # provenance: who made it, when
        made = ", ".join(
            x for x in (f"mapqual {v.get('versions', {}).get('mapqual', '?')}", v.get("created")) if x
        )
        v = f"{v['command']} ({made})"
    if _is_matrix4(v):
        return _pose(v, with_translation=not (row and "origin" in row))
    if _is_numbers(v):
        shown = ", ".join(_num(x) for x in v[:8])
        return f"[{shown}]" if len(v) <= 8 else f"[{shown}, ... ({len(v)} values)]"
    if isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v):
        text = ", ".join(v)
    elif isinstance(v, dict) and set(v) == {"min", "max"} and _is_numbers(v["min"]):
        text = f"min {_fmt(v['min'])}  max {_fmt(v['max'])}"
    elif isinstance(v, dict) and all(
        isinstance(x, (str, int, float, bool)) or x is None or _is_numbers(x) for x in v.values()
    ):
        text = ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    elif isinstance(v, (dict, list, tuple)):
        import json

        text = json.dumps(v, default=str)
    else:
        text = str(v)
    return text if len(text) <= _MAX_TEXT else text[: _MAX_TEXT - 3] + "..."


def _summary_rows(summary: dict) -> list[tuple[str, str]]:
    """An ingest summary (scan logs carry theirs) as the rows ``mapqual ingest`` prints."""
    rows = [("scans read", summary.get("scans_read")), ("scans kept", summary.get("scans_kept"))]
    rows += [(f"  scans dropped: {k}", v) for k, v in sorted(summary.get("scans_dropped", {}).items())]
    rows += [("points read", summary.get("points_read")), ("points kept", summary.get("points_kept"))]
    rows += [(f"  points dropped: {k}", v) for k, v in sorted(summary.get("points_dropped", {}).items())]
    return [(k, _fmt(v)) for k, v in rows]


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
        if k == "ingest_summary" and isinstance(v, dict):
            sections.append((k, None))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            sections.append((k, v))
        elif isinstance(v, dict) and v and all(isinstance(x, dict) for x in v.values()) and k != "provenance":
            sections.append((k, [{"name": name, **x} for name, x in v.items()]))
        else:
            kv.add_row(k, _fmt(v))
    console.print(kv)
    for name, rows in sections:
        if rows is None:  # the ingest summary of a scan log
            t = Table(title=name.replace("_", " "), show_header=False)
            t.add_column("count")
            t.add_column("value", justify="right")
            for r in _summary_rows(desc[name]):
                t.add_row(*r)
            console.print(t)
            continue
        cols: list[str] = []
        for r in rows:
            cols += [c for c in r if c not in cols]
        t = Table(title=name.replace("_", " "))
        for c in cols:
            t.add_column(c)
        for r in rows:
            t.add_row(*[_fmt(r.get(c), r) for c in cols])
        console.print(t)


@click.command(context_settings=CONTEXT_SETTINGS)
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
