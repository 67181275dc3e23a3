"""Facts, tables and figures of each kind of report section (see `core.report`).

`describe(section)` fills a `Section` from its files. Every kind gets the generic part
(provenance records, embedded pictures, markdown tables, small CSV tables); the inputs
add their own facts here (worlds, recordings and scan logs, voxel counts of grids, cells
of stats grids, the demo's steps), result folders in `core.report_results` (metric
distributions over the observed ``U_occ`` cuboids, R² of predictors, indicator ratios,
NBV goals and candidates, studies).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual_cli.report import files as rf
from mapqual_cli.report import results as report_results
from mapqual_cli.report.model import (
    KIND_TITLES,
    Figure,
    Section,
    Step,
    Table,
    file_record,
    fmt_value,
    parse_number,
    record_of,
)

SUMMARY_JSON = (
    "summary.json",
    "report.json",
    "plan.json",
    "run.json",
    "result.json",
    "goal.json",
    "decision.json",
)
SMALL_TABLE_KINDS = {"nbv", "explore", "degrade", "policies", "study", "other", "indicators", "predictor"}
MAX_TABLE_ROWS = 15
MAX_TABLE_COLUMNS = 12
# tables better seen as the folder's figures, or too long to be useful as a first rows excerpt
SKIP_TABLES = {
    "predictor": {"confusion.csv", "spearman.csv"},
    "indicators": {"dataset.csv"},
    "degrade": {"curves.csv", "precision_recall.csv", "sensitivity.csv"},
    "policies": {"runs.csv", "curves.csv"},
}


def _handler(kind: str):
    return globals().get(f"_describe_{kind}") or getattr(report_results, f"describe_{kind}", None)


def describe(s: Section) -> None:
    s.title = KIND_TITLES.get(s.kind, s.kind)
    for f in s.files:
        if f.is_file():
            rec = file_record(f)
            if rec is not None:
                s.records.append(rec)
    handler = _handler(s.kind)
    if handler is not None:
        try:
            handler(s)
        except (OSError, ValueError, KeyError, TypeError, IndexError) as err:  # a damaged file: say so, go on
            s.notes.append(f"could not read all of {s.where}: {err}")
    if s.kind in SMALL_TABLE_KINDS:
        _small_tables(s)
    _markdown(s)
    _summary_facts(s)
    _images(s)


# ----------------------------------------------------------------------------- generic parts
def _images(s: Section) -> None:
    owner = s.path.name[: -len(s.path.suffix)] + "." if s.path.is_file() and s.path.suffix else ""
    for f in s.files:
        if f.suffix.lower() in rf.IMAGE_SUFFIXES:
            if rf.image_ok(f):
                s.figures.append(Figure(_caption(f, owner), f, mime=rf.IMAGE_SUFFIXES[f.suffix.lower()]))
            else:
                s.notes.append(f"{f.name}: not a readable image; left out")


def _caption(f: Path, owner: str = "") -> str:
    """``stats.n_obs.png`` of ``stats.npz`` → "n obs"; ``heatmap_ahd_at_0.8.png`` → "heatmap ahd at 0.8"."""
    stem = f.name[: -len(f.suffix)]
    if owner and stem.startswith(owner):
        stem = stem[len(owner) :]
    return stem.replace("_", " ")


def _markdown(s: Section) -> None:
    """Each ``.md`` file rendered by markdown-it (its ``<!-- mapqual: ... -->`` provenance
    comment is read as a record by `file_record`, never shown)."""
    from mapqual_cli.report.markdown import render_markdown

    for f in s.files:
        if f.suffix.lower() == ".md":
            try:
                text = f.read_text(errors="replace")
            except OSError:
                continue
            doc = render_markdown(text)
            if doc.html.strip():
                s.markdown.append((f.name, doc.html))


def _small_tables(s: Section) -> None:
    shown = {t.source for t in s.tables} | SKIP_TABLES.get(s.kind, set())
    shown |= {f.stem + ".csv" for f in s.files if f.suffix.lower() == ".md"}  # ratios.md shows ratios.csv
    for f in s.files:
        if f.suffix.lower() != ".csv" or f.name in shown:
            continue
        got = rf.read_csv_columns(f, MAX_TABLE_ROWS)
        if got is None:
            continue
        head, rows, total = got
        notes = [f"first {len(rows)} of {total:,} rows"] if total > len(rows) else []
        if len(head) > MAX_TABLE_COLUMNS:
            notes.append(f"{len(head) - MAX_TABLE_COLUMNS} more columns in the file")
            head, rows = head[:MAX_TABLE_COLUMNS], [r[:MAX_TABLE_COLUMNS] for r in rows]
        rows = [[fmt_value(parse_number(c)) for c in r] for r in rows]
        s.tables.append(Table(f.name, head, rows, "; ".join(notes), f.name))


def _summary_facts(s: Section) -> None:
    """Top-level scalars of a result folder's summary JSON (goal, policy, counts, ...)."""
    if s.kind in ("world", "recording", "demo", "map", "reference", "stats", "prediction"):
        return
    known = {k for k, _ in s.facts}
    for f in s.files:
        if f.name in SUMMARY_JSON:
            data = rf.read_json(f) or {}
            warnings = data.get("warnings")
            if isinstance(warnings, list) and all(isinstance(w, str) for w in warnings):
                s.data["warnings"] = warnings  # shown as flags in "What this shows"
            for k, v in data.items():
                if (
                    k in ("provenance", "parameters", "versions", "producer", "warnings")
                    or k.replace("_", " ") in known
                    or len(s.facts) >= 20
                ):
                    continue
                if isinstance(v, (str, int, float, bool)) or (
                    isinstance(v, list) and len(v) <= 6 and all(isinstance(x, (int, float, str)) for x in v)
                ):
                    s.facts.append((k.replace("_", " "), fmt_value(v)))
            return


# ----------------------------------------------------------------------------- kinds
def _describe_demo(s: Section) -> None:
    data = rf.read_json(s.path / "demo.json") or {}
    s.title = "mapqual demo"
    steps = demo_steps(s.path / "demo.json")
    total = data.get("seconds")
    s.facts += [("steps", f"{sum(st.status == 'done' for st in steps)} done of {len(steps)}")]
    if isinstance(total, (int, float)):
        s.facts.append(("total time", f"{total:.0f} s"))
    for k, v in (data.get("parameters") or {}).items():
        s.facts.append((k.replace("_", " "), fmt_value(v)))


def demo_steps(path: Path) -> list[Step]:
    data = rf.read_json(path) or {}
    out = []
    for st in data.get("steps", []):
        if isinstance(st, dict):
            out.append(
                Step(
                    str(st.get("name", "")),
                    str(st.get("title", "")),
                    str(st.get("command", "")),
                    str(st.get("status", "")),
                    st.get("seconds"),
                    [str(o) for o in st.get("outputs", [])],
                    str(st.get("note", "")),
                )
            )
    return out


def _describe_world(s: Section) -> None:
    w = rf.read_json(s.path / "world.json") or {}
    p = w.get("parameters", {})
    s.title = f"Simulated world {w.get('name', s.path.name)}"
    made_by = {r.subcommand for r in s.records}
    if made_by and "gen-world" not in made_by:
        s.title += f" (copy written by {', '.join(sorted(made_by))})"
    for key, label in (
        ("asset", "assets"),
        ("count", "count"),
        ("distribution", "placement"),
        ("seed", "seed"),
    ):
        if key in p:
            s.facts.append((label, fmt_value(p[key])))
    if "size" in w:
        s.facts.append(("size", f"{w['size']:g} × {w['size']:g} m"))
    s.data["world"] = {"name": w.get("name", s.path.name), "size": w.get("size"), **p}
    if "n_triangles" in w:
        s.facts.append(("triangles", fmt_value(w["n_triangles"])))
    mesh = s.path / str(w.get("mesh", "world.ply"))
    try:  # the mesh itself, not only what world.json says of it: a damaged world must not look healthy
        from mapqual.formats.clouds.meshes import read_mesh

        n = read_mesh(mesh).n_triangles
    except Exception as err:
        s.notes.append(f"{mesh.name}: unreadable ({err}); commands that load this world will refuse it")
        return
    if "n_triangles" in w and int(w["n_triangles"]) != n:
        s.notes.append(
            f"{mesh.name} holds {n:,} triangles, world.json says {int(w['n_triangles']):,}: edited or damaged"
        )


def _describe_recording(s: Section) -> None:
    main = s.path
    s.title = f"Recording {main.name}"
    s.facts.append(("size on disk", rf.human_size(rf.path_size(main))))
    side = main.with_name(main.name + ".json")
    data = rf.read_json(side) if side.is_file() else None
    if data:
        if side not in s.files:
            s.files.append(side)
            rec = file_record(side)
            if rec:
                s.records.append(rec)
        for k in ("scans", "points", "cloud_topic", "world"):
            if k in data:
                s.facts.append((k.replace("_", " "), fmt_value(data[k])))
        topics = data.get("topics")
        if isinstance(topics, dict):
            s.tables.append(
                Table("topics", ["topic", "messages"], [[t, fmt_value(n)] for t, n in topics.items()])
            )
        return
    if main.suffix.lower() != ".mcap":
        return
    info = rf.mcap_summary(main)
    if info is None:
        s.notes.append(f"{main.name}: unreadable MCAP file (truncated?)")
        return
    meta = info["metadata"]
    if meta.get("format") == "mapqual-scanlog":
        s.title = f"Scan log {main.name}"
        for k in ("fixed_frame", "scans", "points"):
            if k in meta:
                s.facts.append((k.replace("_", " "), fmt_value(parse_number(str(meta[k])))))

        rec = record_of(meta, main)
        if rec is not None:
            s.records.append(rec)
    if "seconds" in info:
        s.facts.append(("duration", f"{info['seconds']:.1f} s"))
    if info["topics"]:
        s.tables.append(
            Table(
                "topics",
                ["topic", "messages"],
                [[t, fmt_value(n)] for t, n in sorted(info["topics"].items())],
            )
        )


def _grid_facts(s: Section) -> None:
    f = s.path
    s.title = f"{KIND_TITLES[s.kind]} {f.name}"
    s.facts.append(("file", f"{f.name} ({rf.human_size(rf.path_size(f))})"))
    if f.suffix.lower() != ".npz":
        s.facts.append(
            (
                "format",
                "OctoMap "
                + ("full probabilities (.ot)" if f.suffix.lower() == ".ot" else "max-likelihood (.bt)"),
            )
        )
        return
    meta = rf.npz_meta(f) or {}
    values = rf.npz_array(f, "values")
    key = rf.npz_array(f, "origin_key")
    res = float(meta.get("res", 0.0))
    s.facts += [
        ("kind", str(meta.get("kind", "?"))),
        ("frame", str(meta.get("frame_id", "?"))),
        ("res", f"{res:g} m"),
    ]
    if values is not None:
        known = np.isfinite(values)
        occ = known & (values > 0.5) if meta.get("kind") != "logodds" else known & (values > 0.0)
        s.data["grid"] = {
            "name": f.name,
            "res": res,
            "shape": list(values.shape),
            "voxels": int(values.size),
            "known": int(known.sum()),
            "occupied": int(occ.sum()),
        }
        s.facts += [
            ("grid (voxels)", " × ".join(map(str, values.shape))),
            (
                "known voxels",
                f"{int(known.sum()):,} ({100.0 * known.mean():.1f} %)" if known.size else "0 (empty grid)",
            ),
            ("occupied voxels", f"{int(occ.sum()):,}"),
            ("free voxels", f"{int((known & ~occ).sum()):,}"),
        ]
        if key is not None and res > 0:
            lo = (np.asarray(key, dtype=np.int64) - 32768) * res
            hi = lo + np.array(values.shape) * res
            s.data["grid"]["extent"] = [float(x) for x in hi - lo]
            s.facts.append(
                (
                    "box (m)",
                    f"[{lo[0]:.1f}, {hi[0]:.1f}] × [{lo[1]:.1f}, {hi[1]:.1f}] × [{lo[2]:.1f}, {hi[2]:.1f}]",
                )
            )


_describe_map = _grid_facts
_describe_reference = _grid_facts


def _describe_stats(s: Section) -> None:
    f = s.path
    s.title = f"Viewpoint statistics {f.name}"
    meta = rf.npz_meta(f) or {}
    n_obs = rf.npz_array(f, "n_obs")
    for k, label in (
        ("scans", "scans"),
        ("cuboid", "cell edge (m)"),
        ("sectors", "azimuth sectors"),
        ("max_range", "max range (m)"),
    ):
        if k in meta:
            s.facts.append((label, fmt_value(meta[k])))
    if n_obs is not None:
        s.data["stats"] = {
            "scans": meta.get("scans"),
            "cells": int(n_obs.size),
            "observed": int((n_obs > 0).sum()),
            "cuboid": meta.get("cuboid"),
        }
        s.facts += [
            ("grid (cells)", " × ".join(map(str, n_obs.shape))),
            ("observed cells", f"{int((n_obs > 0).sum()):,}"),
            ("max n_obs", fmt_value(int(n_obs.max()) if n_obs.size else 0)),
        ]
