"""Markdown files of result folders (``ratios.md``, ``sensitivity.md``) rendered for the report.

markdown-it-py (CommonMark with GFM tables) renders them; raw HTML in the file is never passed
through (``html=False``), so the page stays self-contained and safe. HTML comments are taken
out before rendering: mapqual keeps a file's provenance in ``<!-- mapqual: {json} -->`` (and
older degrade-study files say ``<!-- produced by mapqual: ... -->``), which is data for the
report, never text to show.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

COMMENT = re.compile(r"<!--(.*?)-->", re.S)
MAPQUAL_COMMENT = re.compile(r"^\s*mapqual:\s*(\{.*\})\s*$", re.S)
LONG_TABLE_ROWS = 12  # tables with more body rows are folded into a <details> block


@dataclass
class MarkdownDoc:
    html: str  # the rendered body (tables wrapped for scrolling; long ones collapsible)
    records: list[dict] = field(default_factory=list)  # the JSON of ``<!-- mapqual: {...} -->`` comments
    headings: list[str] = field(default_factory=list)
    tables: int = 0


def split_comments(text: str) -> tuple[str, list[dict]]:
    """``text`` without its HTML comments, and the JSON objects of the ``mapqual:`` ones."""
    records: list[dict] = []
    for m in COMMENT.finditer(text):
        js = MAPQUAL_COMMENT.match(m.group(1))
        if js:
            try:
                data = json.loads(js.group(1))
            except ValueError:
                continue
            if isinstance(data, dict):
                records.append(data)
    return COMMENT.sub("", text), records


def _parser():
    from markdown_it import MarkdownIt

    md = MarkdownIt("commonmark", {"html": False, "linkify": False, "typographer": False})
    md.enable("table")
    md.disable(["image", "link", "autolink"])  # nothing of the file may point outside the page
    return md


def render_markdown(text: str) -> MarkdownDoc:
    """The file's Markdown as HTML, with its provenance comments read out."""
    body, records = split_comments(text)
    md = _parser()
    tokens = md.parse(body)
    headings: list[str] = []
    for i, t in enumerate(tokens):
        if t.type in ("heading_open", "heading_close"):  # the page's own h1/h2 stay above them
            t.tag = f"h{min(int(t.tag[1]) + 2, 6)}"
            if t.type == "heading_open" and i + 1 < len(tokens):
                headings.append(tokens[i + 1].content)
    # wrap each table (scrolls sideways when wide; folded away when long), via the renderer
    tables = 0
    out: list[str] = []
    start = 0
    depth = 0
    rows = 0
    for i, t in enumerate(tokens):
        if t.type == "table_open":
            if depth == 0:
                out.append(md.renderer.render(tokens[start:i], md.options, {}))
                start, rows = i, 0
            depth += 1
        elif t.type == "tr_open" and depth:
            rows += 1
        elif t.type == "table_close":
            depth -= 1
            if depth == 0:
                tables += 1
                table = md.renderer.render(tokens[start : i + 1], md.options, {})
                body_rows = max(rows - 1, 0)
                wrapped = f'<div class="tablewrap">{table}</div>'
                if body_rows > LONG_TABLE_ROWS:
                    wrapped = f"<details><summary>table of {body_rows} rows</summary>{wrapped}</details>"
                out.append(wrapped)
                start = i + 1
    out.append(md.renderer.render(tokens[start:], md.options, {}))
    return MarkdownDoc("".join(out), records, headings, tables)
