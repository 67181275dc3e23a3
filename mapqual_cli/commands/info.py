"""``mapqual info PATH [--json]``: what a file is and what it holds.

What a path is, and which reader describes it, is the kinds table's business
(`mapqual.formats.kinds`: bags and MCAP recordings, scan logs, point clouds, meshes,
OctoMap ``.bt``/``.ot``, mapqual's ``.npz`` files, scan graphs, folders of scans); this
module only renders the description (rich tables, or ``--json``).
"""

from __future__ import annotations

import click

from mapqual_cli import CONTEXT_SETTINGS


def describe_path(path) -> dict:
    """A JSON-serialisable description of any file mapqual reads (the kinds table decides
    what it is: `mapqual.formats.kinds.describe_file`)."""
    from mapqual.formats.kinds import describe_file

    return describe_file(path)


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
            f"{x['name']}:{_DT.get(x['datatype'], x['datatype'])}"
            f"{'x' + str(x['count']) if x.get('count', 1) > 1 else ''}@{x.get('offset')}"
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


def _frames_text(ids, empty: str) -> str:
    """Frame ids for a table cell, an empty one as ``(empty frame_id)`` (never blank)."""
    return ", ".join(x or empty for x in ids)


def _range_text(lo_hi) -> str:
    return "-" if not lo_hi else f"{_num(float(lo_hi[0]))} .. {_num(float(lo_hi[1]))}"


def _bag_view(desc: dict) -> tuple[dict, list[str]]:
    """A bag's description for the tables: per topic its frame ids in the topics table, its
    header-stamp and log-time ranges in a "topic times" table; the clock notes apart (printed
    whole after the tables)."""
    view = dict(desc)
    notes = list(view.pop("clock_notes", None) or [])
    topics, times = [], []
    for t in desc.get("topics") or []:
        row = {k: t.get(k) for k in ("name", "type", "count", "rate_hz")}
        if "frame_ids" in t:
            frames = _frames_text(t["frame_ids"], "(empty frame_id)")
            if "child_frame_ids" in t:
                frames += " -> " + _frames_text(t["child_frame_ids"], "(empty child_frame_id)")
            row["frame ids"] = frames
        topics.append(row)
        header = _range_text(t.get("header_stamps_s")) if "frame_ids" in t else "(no header)"
        if t.get("zero_stamps"):
            header += f" ({t['zero_stamps']} zero stamps)"
        log_times = _range_text(t.get("log_times_s"))
        times.append({"name": t.get("name"), "header stamps (s)": header, "log times (s)": log_times})
    out: dict = {}
    for k, v in view.items():
        out[k] = topics if k == "topics" else v
        if k == "topics" and times:
            out["topic_times"] = times
    return out, notes


def render(desc: dict, console) -> None:
    """Rich tables: one key/value table for scalars, one table per list of records."""
    from rich.table import Table

    notes: list[str] = []
    if desc.get("kind") == "bag":
        desc, notes = _bag_view(desc)
    title = f"{desc.get('kind', 'file')}: {desc.get('path', '')}"
    kv = Table(title=title, show_header=False)
    kv.add_column("key", style="bold")
    kv.add_column("value")
    sections: list[tuple[str, list | None]] = []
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
    for note in notes:
        console.print(f"note: {note}", markup=False, highlight=False)


@click.command(context_settings=CONTEXT_SETTINGS)
@click.argument("path", type=click.Path())
def info(path: str) -> None:
    """Describe a bag/MCAP, scan log, cloud, mesh, OctoMap file, grid or scan graph.

    The description goes to stdout (with --json: all of it, as one JSON object)."""
    import sys

    from mapqual_cli import ui

    desc = describe_path(path)
    if ui.json_mode():
        ui.result(**desc)
        return
    from rich.console import Console

    out = Console(file=sys.stdout, width=120)
    render(desc, out if out.is_terminal else Console(file=sys.stdout, width=ui.WIDE))
