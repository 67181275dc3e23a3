"""The report page: one self-contained HTML file (inline CSS, images as base64 data URIs).

No external resource of any kind (no fonts, scripts, style sheets or links to files), so
the page opens offline, by e-mail or from a USB stick. The report's own provenance is a
JSON data block ``<script type="application/json" id="mapqual-provenance">`` (a data
block, never executed). Written atomically.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

from mapqual.formats.files.atomic import atomic_path

CSS = """
:root { --fg:#1d2430; --muted:#5b6573; --line:#d8dde4; --bg:#f6f7f9; --card:#fff; --acc:#2c5d94; }
* { box-sizing:border-box; }
body { margin:0; font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif; color:var(--fg); background:var(--bg); }
header { background:#1f3550; color:#fff; padding:18px 28px; }
header h1 { margin:0 0 4px; font-size:22px; font-weight:600; }
header p { margin:0; color:#c9d6e6; font-size:13px; }
nav { padding:10px 28px; background:#fff; border-bottom:1px solid var(--line); font-size:13px; }
nav a { color:var(--acc); text-decoration:none; margin-right:14px; white-space:nowrap; }
main { padding:18px 28px 40px; max-width:1400px; }
section.card { background:var(--card); border:1px solid var(--line); border-radius:6px; padding:14px 18px; margin:0 0 18px; }
h2 { font-size:17px; margin:0 0 10px; }
h2 .where { font-weight:400; color:var(--muted); font-size:13px; margin-left:8px; font-family:ui-monospace,Menlo,Consolas,monospace; }
h3 { font-size:14px; margin:14px 0 6px; }
table { border-collapse:collapse; margin:4px 0 10px; font-size:13px; max-width:100%; }
.tablewrap { overflow-x:auto; max-width:100%; }
td, th { border:1px solid var(--line); padding:3px 8px; text-align:left; vertical-align:top; }
th { background:#eef1f5; font-weight:600; }
table.facts td:first-child { color:var(--muted); white-space:nowrap; }
td.num { text-align:right; font-variant-numeric:tabular-nums; }
.figs { display:flex; flex-wrap:wrap; gap:12px; }
figure { margin:0; border:1px solid var(--line); border-radius:4px; padding:6px; background:#fff; max-width:100%; min-width:0; }
figure img { display:block; max-width:100%; height:auto; }
.figs.many figure { max-width:calc(50% - 6px); }
figcaption { font-size:12px; color:var(--muted); margin-top:4px; }
pre { background:#f1f3f6; border:1px solid var(--line); border-radius:4px; padding:8px 10px; overflow-x:auto; font-size:12.5px; }
code, pre { font-family:ui-monospace,Menlo,Consolas,monospace; }
details { margin:6px 0; } summary { cursor:pointer; color:var(--acc); }
.note { color:#8a5a00; font-size:12.5px; }
.status-done, .status-this { color:#1d7a36; font-weight:600; } .status-failed { color:#b3261e; font-weight:600; } .status-skipped { color:var(--muted); }
footer { color:var(--muted); font-size:12px; padding:0 28px 24px; }
"""


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _is_num(text: str) -> bool:
    t = str(text).replace(",", "").replace("%", "").strip()
    try:
        float(t)
    except ValueError:
        return False
    return True


def _table(headers: list[str], rows: list[list[str]], cls: str = "") -> str:
    out = [f'<table class="{cls}">' if cls else "<table>"]
    if any(headers):
        out.append("<tr>" + "".join(f"<th>{_e(h)}</th>" for h in headers) + "</tr>")
    for r in rows:
        out.append(
            "<tr>"
            + "".join(f'<td class="num">{_e(c)}</td>' if _is_num(c) else f"<td>{_e(c)}</td>" for c in r)
            + "</tr>"
        )
    out.append("</table>")
    return "\n".join(out)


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


def _figure(fig, root: Path) -> str:
    uri = _data_uri(fig)
    if uri is None:
        return f'<p class="note">figure {_e(fig.caption)} could not be read</p>'
    where = ""
    if fig.path is not None:
        try:
            where = str(Path(fig.path).relative_to(root))
        except ValueError:
            where = str(fig.path)
    cap = _e(fig.caption) + (f" — <code>{_e(where)}</code>" if where else "")
    size = _png_size(fig)  # shown at its natural size, shrunk to the page width if wider
    dims = f' width="{size[0]}" height="{size[1]}"' if size else ""
    return f'<figure><img alt="{_e(fig.caption)}"{dims} src="{uri}"><figcaption>{cap}</figcaption></figure>'


def _commands(report) -> str:
    out = ['<section class="card" id="commands"><h2>How this was produced</h2>']
    if report.steps:
        rows = [
            [
                str(i + 1),
                st.title or st.name,
                "this page" if st.status == "writing" else st.status,
                "" if st.seconds is None else f"{st.seconds:.1f} s",
                "" if st.status == "writing" else st.note,
            ]
            for i, st in enumerate(report.steps)
        ]
        out.append("<table><tr><th>#</th><th>step</th><th>status</th><th>time</th><th>note</th></tr>")
        for r in rows:
            out.append(
                f'<tr><td class="num">{_e(r[0])}</td><td>{_e(r[1])}</td><td '
                f'class="status-{_e(r[2].split()[0])}">{_e(r[2])}</td><td '
                f'class="num">{_e(r[3])}</td><td>{_e(r[4])}</td></tr>'
            )
        out.append("</table>")
        lines = [st.command for st in report.steps if st.command]
        intro = "Run these in the demo folder to redo each step by hand:"
    else:
        lines = [r.command for r in report.commands()]
        intro = (
            "The command lines recorded in the outputs' provenance, in the order they ran "
            "(paths relative to where they ran):"
        )
    if lines:
        prefix = [f"cd {report.workdir}"] if report.steps and report.workdir else []
        out.append(f"<p>{_e(intro)}</p><pre>" + _e("\n".join(prefix + lines)) + "</pre>")
    else:
        out.append('<p class="note">no command line was recorded in these outputs</p>')
    out.append("</section>")
    return "\n".join(out)


def _section(i: int, s) -> str:
    out = [
        f'<section class="card kind-{_e(s.kind)}" id="s{i}"><h2>{_e(s.title)}<span '
        f'class="where">{_e(s.where)}</span></h2>'
    ]
    if s.facts:
        out.append(_table([], [[k, v] for k, v in s.facts], "facts"))
    for t in s.tables:
        out.append(f"<h3>{_e(t.title)}</h3><div class=\"tablewrap\">" + _table(t.headers, t.rows) + "</div>")
        if t.note:
            out.append(f'<p class="note">{_e(t.note)}</p>')
    if s.figures:
        cls = "figs many" if len(s.figures) >= 4 else "figs"  # two columns when a section has many pictures
        out.append(f'<div class="{cls}">' + "\n".join(_figure(f, s.root) for f in s.figures) + "</div>")
    for n in s.notes:
        out.append(f'<p class="note">{_e(n)}</p>')
    if s.records:
        out.append("<details><summary>commands and parameters</summary>")
        for r in s.records:
            out.append(
                f"<p><code>{_e(r.command)}</code> <span class=\"note\">({_e(r.file.name)}, "
                f"{_e(r.created)})</span></p>"
            )
            if r.parameters:
                out.append("<pre>" + _e(json.dumps(r.parameters, indent=1, default=str)[:6000]) + "</pre>")
        out.append("</details>")
    if s.files:
        out.append("<details><summary>files</summary><ul>")
        for f in s.files:
            try:
                rel = f.relative_to(s.root)
            except ValueError:
                rel = f
            out.append(f"<li><code>{_e(rel)}</code></li>")
        out.append("</ul></details>")
    out.append("</section>")
    return "\n".join(out)


def render_report_html(report, provenance: dict) -> str:
    """The whole page as a string."""
    runs = ", ".join(str(r) for r in report.runs)
    nav = ['<a href="#commands">commands</a>'] + [
        f'<a href="#s{i}">{_e(s.title)}</a>' for i, s in enumerate(report.sections)
    ]
    versions = report.versions() or provenance.get("versions", {})
    body = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        '<meta name="generator" content="mapqual report '
        f'{_e(provenance.get("versions", {}).get("mapqual", ""))}">',
        f"<title>{_e(report.title)}</title><style>{CSS}</style></head><body>",
        f"<header><h1>{_e(report.title)}</h1><p>{len(report.sections)} sections from {_e(runs)} · written "
        f"{_e(provenance.get('created', ''))} by "
        f"<code>{_e(provenance.get('command', 'mapqual report'))}</code></p></header>",
        "<nav>" + " ".join(nav) + "</nav>",
        "<main>",
        _commands(report),
    ]
    if report.notes:
        body.append(
            '<section class="card"><h2>Notes</h2>'
            + "".join(f'<p class="note">{_e(n)}</p>' for n in report.notes)
            + "</section>"
        )
    body += [_section(i, s) for i, s in enumerate(report.sections)]
    if versions:
        body.append(
            '<section class="card" id="versions"><h2>Library versions</h2>'
            + _table(["library", "version"], [[k, v] for k, v in versions.items()])
            + "</section>"
        )
    prov_json = json.dumps(provenance, default=str).replace("</", "<\\/")
    body += [
        "</main>",
        "<footer>mapqual report · self-contained page: pictures embedded, no external resource.</footer>",
        f'<script type="application/json" id="mapqual-provenance">{prov_json}</script>',
        "</body></html>",
    ]
    return "\n".join(body) + "\n"


def write_report_html(report, path: str | Path, provenance: dict) -> Path:
    """Render and write atomically; returns the path."""
    text = render_report_html(report, provenance)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return Path(path)
