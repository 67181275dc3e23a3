"""The report page's jinja2 template and style sheet, as Python string constants.

Kept in Python (not as package data files) so that the wheel needs no data-file declaration
and an editable install and a wheel render the same page. The template is rendered with
autoescaping on (`html.render_report_html`); the only markup passed through unescaped is
what markdown-it rendered from a result folder's Markdown (``|safe``, raw HTML disabled
there) and the base64 ``data:`` URIs of the figures.

Figures are full width (capped at 1100 px) and open full size on click: a CSS-only
lightbox (a hidden checkbox per figure; its label is the picture), so the page stays one
file without a script, and nothing navigates to a ``data:`` URL (Chromium refuses those as
top-level navigations).
"""

from __future__ import annotations

CSS = """
:root { --fg:#1d2430; --muted:#5b6573; --line:#d8dde4; --bg:#f6f7f9; --card:#fff; --acc:#2c5d94; }
* { box-sizing:border-box; }
body { margin:0; font:15px/1.5 system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif; color:var(--fg); background:var(--bg); }
header { background:#1f3550; color:#fff; padding:18px 28px; }
header h1 { margin:0 0 4px; font-size:22px; font-weight:600; }
header p { margin:0; color:#c9d6e6; font-size:13px; }
header code { color:#fff; }
nav { padding:10px 28px; background:#fff; border-bottom:1px solid var(--line); font-size:13px; }
nav a { color:var(--acc); text-decoration:none; margin-right:14px; white-space:nowrap; }
main { padding:18px 28px 40px; max-width:1400px; }
section.card { background:var(--card); border:1px solid var(--line); border-radius:6px; padding:14px 18px; margin:0 0 18px; }
section.headline { border-left:4px solid var(--acc); }
section.headline ul { margin:4px 0 8px; padding-left:20px; }
section.headline li { margin:3px 0; }
section.headline li a { color:var(--fg); font-weight:600; text-decoration:none; }
.flag { background:#fff4e0; border:1px solid #e6b35c; border-left:4px solid #c77700; border-radius:4px; padding:6px 10px; margin:6px 0; color:#5a3a00; }
.flag::before { content:"⚠ "; font-weight:700; }
.ok { color:#1d7a36; }
h2 { font-size:18px; margin:0 0 10px; }
h2 .where { font-weight:400; color:var(--muted); font-size:13px; margin-left:8px; font-family:ui-monospace,Menlo,Consolas,monospace; }
h3, h4, h5, h6 { font-size:15px; margin:14px 0 6px; }
table { border-collapse:collapse; margin:4px 0 10px; font-size:13.5px; max-width:100%; }
.tablewrap { overflow-x:auto; max-width:100%; }
td, th { border:1px solid var(--line); padding:3px 8px; text-align:left; vertical-align:top; }
th { background:#eef1f5; font-weight:600; }
table.facts td:first-child { color:var(--muted); white-space:nowrap; }
td.num { text-align:right; font-variant-numeric:tabular-nums; }
figure { margin:10px 0 14px; border:1px solid var(--line); border-radius:4px; padding:6px; background:#fff; }
input.zoom { display:none; }
label.frame { display:block; cursor:zoom-in; }
label.frame img { display:block; width:100%; max-width:1100px; height:auto; }
input.zoom:checked + label.frame { position:fixed; inset:0; z-index:100; display:flex; overflow:auto; padding:16px; background:rgba(20,24,30,.92); cursor:zoom-out; }
input.zoom:checked + label.frame img { width:auto; max-width:none; height:auto; margin:auto; background:#fff; }
figcaption { font-size:12.5px; color:var(--muted); margin-top:4px; }
pre { background:#f1f3f6; border:1px solid var(--line); border-radius:4px; padding:8px 10px; overflow-x:auto; font-size:12.5px; }
code, pre { font-family:ui-monospace,Menlo,Consolas,monospace; }
details { margin:6px 0; } summary { cursor:pointer; color:var(--acc); }
.note { color:#8a5a00; font-size:13px; }
.md p { margin:4px 0 8px; }
.status-done, .status-this { color:#1d7a36; font-weight:600; } .status-failed { color:#b3261e; font-weight:600; } .status-skipped { color:var(--muted); }
footer { color:var(--muted); font-size:12px; padding:0 28px 24px; }
"""  # noqa: E501 (one rule per line)

PAGE = """<!DOCTYPE html>
{%- macro table(headers, rows, cls="") -%}
<table{% if cls %} class="{{ cls }}"{% endif %}>
{%- if headers and (headers | select | list) %}<thead><tr>{% for h in headers %}<th>{{ h }}</th>{% endfor %}</tr></thead>{% endif %}
<tbody>
{%- for r in rows %}<tr>{% for c in r %}<td{% if c | is_num %} class="num"{% endif %}>{{ c }}</td>{% endfor %}</tr>
{% endfor -%}
</tbody></table>
{%- endmacro %}
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="mapqual report {{ mapqual_version }}">
<title>{{ title }}</title><style>{{ css }}</style></head><body>
<header><h1>{{ title }}</h1><p>{{ n_sections }} section{{ "" if n_sections == 1 else "s" }} from {{ runs }} · written {{ created }} by <code>{{ command }}</code></p></header>
<nav><a href="#headline">what this shows</a> <a href="#commands">commands</a>
{%- for s in sections %} <a href="#{{ s.id }}">{{ s.title }}</a>{% endfor %}</nav>
<main>
<section class="card headline" id="headline"><h2>What this shows</h2>
{%- if findings %}
<ul>
{%- for f in findings %}
<li>{% if f.anchor %}<a href="#{{ f.anchor }}">{{ f.stage }}</a>{% else %}<strong>{{ f.stage }}</strong>{% endif %}{% if f.sentences %}: {{ f.sentences | join(" ") }}{% endif %}
{%- for flag in f.flags %}<div class="flag">{{ flag }}</div>{% endfor %}</li>
{%- endfor %}
</ul>
{%- if not n_flags %}<p class="ok">Nothing was flagged: no low R², empty threshold, capped solve or mismatched cuboid set.</p>{% endif %}
{%- else %}<p class="note">The outputs found hold no result to summarise (see the sections below).</p>{% endif %}
</section>
<section class="card" id="commands"><h2>How this was produced</h2>
{%- if steps %}
<table><thead><tr><th>#</th><th>step</th><th>status</th><th>time</th><th>note</th></tr></thead><tbody>
{%- for st in steps %}<tr><td class="num">{{ loop.index }}</td><td>{{ st.title }}</td><td class="status-{{ st.status_class }}">{{ st.status }}</td><td class="num">{{ st.time }}</td><td>{{ st.note }}</td></tr>
{% endfor -%}
</tbody></table>
{%- endif %}
{%- if command_lines %}
<p>{{ commands_intro }}</p><pre>{{ command_lines | join("\\n") }}</pre>
{%- else %}
<p class="note">no command line was recorded in these outputs</p>
{%- endif %}
</section>
{%- if notes %}
<section class="card"><h2>Notes</h2>{% for n in notes %}<p class="note">{{ n }}</p>{% endfor %}</section>
{%- endif %}
{%- for s in sections %}
<section class="card kind-{{ s.kind }}" id="{{ s.id }}"><h2>{{ s.title }}<span class="where">{{ s.where }}</span></h2>
{%- if s.facts %}{{ table([], s.facts, "facts") }}{% endif %}
{%- for t in s.tables %}
{%- if t.long %}
<details><summary>{{ t.title }} ({{ t.rows | length }} rows)</summary><div class="tablewrap">{{ table(t.headers, t.rows) }}</div></details>
{%- else %}
<h3>{{ t.title }}</h3><div class="tablewrap">{{ table(t.headers, t.rows) }}</div>
{%- endif %}
{%- if t.note %}<p class="note">{{ t.note }}</p>{% endif %}
{%- endfor %}
{%- for name, body in s.markdown %}
<h3>{{ name }}</h3><div class="md">{{ body | safe }}</div>
{%- endfor %}
{%- for fig in s.figures %}
{%- if fig.uri %}
<figure><input type="checkbox" class="zoom" id="{{ fig.id }}"><label class="frame" for="{{ fig.id }}" title="click: full size; click again: back"><img alt="{{ fig.caption }}"{% if fig.width %} width="{{ fig.width }}" height="{{ fig.height }}"{% endif %} src="{{ fig.uri }}"></label>
<figcaption>{{ fig.caption }}{% if fig.where %} — <code>{{ fig.where }}</code>{% endif %} · click to open full size</figcaption></figure>
{%- else %}
<p class="note">figure {{ fig.caption }} could not be read</p>
{%- endif %}
{%- endfor %}
{%- for n in s.notes %}<p class="note">{{ n }}</p>{% endfor %}
{%- if s.records %}
<details><summary>commands and parameters</summary>
{%- for r in s.records %}
<p><code>{{ r.command }}</code> <span class="note">({{ r.file }}, {{ r.created }})</span></p>
{%- if r.parameters %}<pre>{{ r.parameters }}</pre>{% endif %}
{%- endfor %}
</details>
{%- endif %}
{%- if s.files %}
<details><summary>files ({{ s.files | length }})</summary><ul>{% for f in s.files %}<li><code>{{ f }}</code></li>{% endfor %}</ul></details>
{%- endif %}
</section>
{%- endfor %}
{%- if versions %}
<section class="card" id="versions"><h2>Library versions</h2>{{ table(["library", "version"], versions) }}</section>
{%- endif %}
</main>
<footer>mapqual report · self-contained page: pictures embedded, no external resource.</footer>
<script type="application/json" id="mapqual-provenance">{{ provenance_json | safe }}</script>
</body></html>
"""  # noqa: E501 (one element per line)
