"""Helpers of the reproduction scripts' ``make_results.py`` (standard library only).

Every RESULTS.md is written from the files the experiment produced: these helpers read
mapqual's CSV tables (header row first; the ``# mapqual:`` comment line of older tables is
skipped), the JSON summaries and the experiment's command log, and format markdown tables.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path


def read_csv(path: str | Path) -> list[dict]:
    """Rows of a mapqual CSV table (an older table's provenance comment line skipped)."""
    with open(path, newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def read_json(path: str | Path) -> dict:
    with open(path) as f:
        return json.load(f)


def num(v) -> float:
    """A CSV/JSON cell as float (empty or 'nan' -> nan)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def fmt(v, digits: int = 2) -> str:
    """A number for a table: fixed digits, '—' for missing/NaN."""
    x = num(v)
    if math.isnan(x):
        return "—"
    return f"{x:.{digits}f}"


def md_table(headers: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(str(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def command_log(out: str | Path) -> list[tuple[float, float, str]]:
    """[(seconds, load average at its end, command line)] of every step logged in OUT/commands.tsv."""
    path = Path(out) / "commands.tsv"
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        parts = line.split("\t", 3)
        if len(parts) == 4:
            rows.append((num(parts[1]), num(parts[2]), parts[3]))
        elif len(parts) == 3:  # older logs without the load column
            rows.append((num(parts[1]), math.nan, parts[2]))
    return rows


def command_name(cmd: str) -> str:
    """'build-map' for 'mapqual build-map ...', 'waypoints.py' for '/x/python waypoints.py ...'."""
    words = cmd.split()
    for i, w in enumerate(words[:-1]):
        if Path(w).name == "mapqual":
            return words[i + 1]
    if len(words) > 1 and Path(words[0]).name.startswith("python"):
        return Path(words[1]).name
    return Path(words[0]).name if words else "?"


def timing_section(out: str | Path, extra_note: str = "") -> str:
    """Markdown: the cost of the experiment from its command log and out/timing.json."""
    out = Path(out)
    log = command_log(out)
    total = sum(s for s, _, _ in log)
    loads = [ld for _, ld, _ in log if not math.isnan(ld)]
    per: dict[str, list[float]] = {}
    for s, _, cmd in log:
        per.setdefault(command_name(cmd), []).append(s)
    load = (
        "; 1-min load average on the "
        f"{read_json(out / 'timing.json').get('cores', '?') if (out / 'timing.json').is_file() else '?'}"
        f" cores during the steps: mean {sum(loads) / len(loads):.1f}, max {max(loads):.1f}"
        if loads
        else ""
    )
    lines = [
        f"Sum of the logged command times (the cost of a fresh run): **{total / 60:.1f} min** "
        f"({len(log)} commands{load}; the machine was shared with other jobs).",
        "",
        md_table(
            ["command", "calls", "seconds"],
            [[k, len(v), f"{sum(v):.0f}"] for k, v in sorted(per.items(), key=lambda kv: -sum(kv[1]))],
        ),
    ]
    if extra_note:
        lines += ["", extra_note]
    return "\n".join(lines)


def commands_section(out: str | Path, limit: int = 12) -> str:
    """Markdown code block with the (first) command lines the experiment ran."""
    log = command_log(out)
    shown = [cmd for _, _, cmd in log[:limit]]
    more = f"\n# ... {len(log) - limit} more (see out/commands.tsv)" if len(log) > limit else ""
    return "```bash\n" + "\n".join(shown) + more + "\n```"


def copy_figure(src: str | Path, dst: str | Path, max_kb: int = 300) -> str | None:
    """Copy a PNG next to RESULTS.md; re-render smaller (matplotlib) if above max_kb. Returns the name."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        return None
    shutil.copyfile(src, dst)
    if dst.stat().st_size > max_kb * 1024:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.image as mpimg
            import matplotlib.pyplot as plt
        except ImportError:
            dst.unlink()
            return None
        img = mpimg.imread(src)
        h, w = img.shape[:2]
        scale = 1.0
        while dst.stat().st_size > max_kb * 1024 and scale > 0.2:
            scale *= 0.8
            fig = plt.figure(figsize=(w * scale / 100, h * scale / 100), dpi=100)
            ax = fig.add_axes((0, 0, 1, 1))
            ax.imshow(img, interpolation="antialiased")
            ax.set_axis_off()
            fig.savefig(dst, dpi=100)
            plt.close(fig)
    return dst.name
