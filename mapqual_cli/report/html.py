"""The report page: one self-contained HTML file (inline CSS, images as base64 data URIs),
rendered from the jinja2 template of `templates` with autoescaping on.

No external resource of any kind (no fonts, scripts, style sheets or links to files), so
the page opens offline, by e-mail or from a USB stick. The report's own provenance is a
JSON data block ``<script type="application/json" id="mapqual-provenance">`` (a data
block, never executed). Written atomically.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

from mapqual.formats.files.atomic import atomic_path
from mapqual_cli.report.markdown import LONG_TABLE_ROWS
from mapqual_cli.report.templates import CSS, PAGE


def _is_num(text: str) -> bool:
    t = str(text).replace(",", "").replace("%", "").strip()
    try:
        float(t)
    except ValueError:
        return False
    return True


def _png_size(fig) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, or None."""
    if fig.mime != "image/png":
        return None
    try:
        if fig.data is not None:
            head = fig.data[:24]
        else:
            with open(fig.path, "rb") as fh:
                head = fh.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _data_uri(fig) -> str | None:
    data = fig.data
    if data is None:
        try:
            data = Path(fig.path).read_bytes()
        except OSError:
            return None
    return f"data:{fig.mime};base64," + base64.b64encode(data).decode("ascii")


def _where(path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def _figure(i: int, j: int, fig, root: Path) -> dict:
    size = _png_size(fig)
    return {
        "id": f"fig-{i}-{j}",
        "caption": fig.caption,
        "uri": _data_uri(fig),
        "where": _where(fig.path, root) if fig.path is not None else "",
        "width": size[0] if size else None,
        "height": size[1] if size else None,
    }


def _section(i: int, s) -> dict:
    tables = [
        {
            "title": t.title,
            "headers": t.headers,
            "rows": t.rows,
            "note": t.note,
            "long": len(t.rows) > LONG_TABLE_ROWS,
        }
        for t in s.tables
    ]
    records = [
        {
            "command": r.command,
            "file": r.file.name,
            "created": r.created,
            "parameters": json.dumps(r.parameters, indent=1, default=str)[:6000] if r.parameters else "",
        }
        for r in s.records
    ]
    return {
        "id": f"s{i}",
        "kind": s.kind,
        "title": s.title,
        "where": s.where,
        "facts": [[k, v] for k, v in s.facts],
        "tables": tables,
        "markdown": s.markdown,
        "figures": [_figure(i, j, f, s.root) for j, f in enumerate(s.figures)],
        "notes": s.notes,
        "records": records,
        "files": [_where(f, s.root) for f in s.files],
    }


def _run_names(report) -> str:
    """The run folders as given, "." and ".." by their real names ("demo", never ".")."""
    names = []
    for r in report.runs:
        p = Path(r)
        names.append((p.resolve().name or str(p.resolve())) if p.name in ("", ".", "..") else str(p))
    return ", ".join(names)


def _commands(report) -> tuple[list[dict], str, list[str]]:
    steps = [
        {
            "title": st.title or st.name,
            "status": "this page" if st.status == "writing" else st.status,
            "status_class": "this" if st.status == "writing" else (st.status.split() or [""])[0],
            "time": "" if st.seconds is None else f"{st.seconds:.1f} s",
            "note": "" if st.status == "writing" else st.note,
        }
        for st in report.steps
    ]
    if report.steps:
        lines = [st.command for st in report.steps if st.command]
        intro = "Run these in the demo folder to redo each step by hand:"
        if lines and report.workdir:
            lines = [f"cd {report.workdir}", *lines]
    else:
        lines = [r.command for r in report.commands()]
        intro = (
            "The command lines recorded in the outputs' provenance, in the order they ran "
            "(paths relative to where they ran):"
        )
    return steps, intro, lines


def _environment():
    import jinja2

    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    env.filters["is_num"] = _is_num
    return env.from_string(PAGE)


def render_report_html(report, provenance: dict) -> str:
    """The whole page as a string (jinja2, autoescaped)."""
    from markupsafe import Markup

    from mapqual_cli.report.headline import findings as headline_findings

    findings = headline_findings(report)
    steps, intro, lines = _commands(report)
    versions = report.versions() or provenance.get("versions", {})
    # a JSON data block: "<" escaped so that no "</script>" or "<!--" can end or confuse it
    prov_json = json.dumps(provenance, default=str).replace("<", "\\u003c")
    return _environment().render(
        title=report.title,
        css=Markup(CSS),  # the page's own style sheet: not escaped (quotes must stay quotes in <style>)
        mapqual_version=provenance.get("versions", {}).get("mapqual", ""),
        n_sections=len(report.sections),
        runs=_run_names(report),
        created=provenance.get("created", ""),
        command=provenance.get("command", "mapqual report"),
        findings=findings,
        n_flags=sum(len(f.flags) for f in findings),
        steps=steps,
        commands_intro=intro,
        command_lines=lines,
        notes=report.notes,
        sections=[_section(i, s) for i, s in enumerate(report.sections)],
        versions=[[k, str(v)] for k, v in versions.items()],
        provenance_json=prov_json,
    )


def write_report_html(report, path: str | Path, provenance: dict) -> Path:
    """Render and write atomically; returns the path."""
    text = render_report_html(report, provenance)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return Path(path)
