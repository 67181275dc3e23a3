"""Write the README's performance table from the benchmarks' results (one script writes it).

Each benchmark that records its headline figures writes ``benchmarks/results/NAME.json``
(`machine.record`: the machine line, the date, the figures). This script renders the table of
``ROWS`` from them and writes it between the markers ``<!-- perf-table:start -->`` and
``<!-- perf-table:end -->`` in README.md and in docs/benchmarks.md (the README quotes that page;
tests/cli/test_readme_reference.py checks it). A row whose script has no results file keeps
the text it has in the README's table.

    python benchmarks/perf_table.py            # rewrite both tables
    python benchmarks/perf_table.py --check    # exit 1 when a table differs from the results
    python benchmarks/perf_table.py --run      # run the recording benchmarks first, then write
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
PAGES = (ROOT / "README.md", ROOT / "docs" / "benchmarks.md")
START, END = "<!-- perf-table:start -->", "<!-- perf-table:end -->"


def _range(values, fmt="{:.1f}") -> str:
    lo, hi = min(values), max(values)
    a, b = fmt.format(lo), fmt.format(hi)
    return a if a == b else f"{a}–{b}"


def _map_row(r: dict) -> str:
    same = "identical maps" if r["identical"] else "MAPS DIFFER"
    cpu = f", {r['map_ratio_cpu']:.1f}× per CPU-second" if "map_ratio_cpu" in r else ""
    peer = f", OctoMap on {r['peer_scans']}" if r.get("peer_scans", r["scans"]) != r["scans"] else ""
    return (
        f"{r['map_ratio']:.1f}× on {r['threads']} threads{cpu}, {r['map_ratio_1thread']:.1f}× on 1, {same} "
        f"({r['scans']} scans{peer})"
    )


def _whole_row(r: dict) -> str:
    n, o = r["whole_native"], r["whole_octomap"]
    same = "byte-identical trees" if r["whole_identical"] else "TREES DIFFER"
    cpu = f", {r['whole_cpu_ratio']:.1f}× per CPU-second" if "whole_cpu_ratio" in r else ""
    if "whole_floor_wall" in r:  # what a run of one scan costs: start-up, paid by both engines
        cpu += f"; a one-scan run takes {r['whole_floor_wall']:.2f} s ({r['whole_floor_cpu']:.2f} s CPU)"
    if "whole_ratio_full_start" in r:  # the same run with MAPQUAL_FULL_START=1 (mapqual_cli/fast_start.py)
        cpu += (
            f"; with numba's start-up as before (`MAPQUAL_FULL_START=1`) {r['whole_ratio_full_start']:.1f}×, "
            f"{r['whole_cpu_ratio_full_start']:.1f}× per CPU-second, one scan "
            f"{r['whole_floor_full_start_cpu']:.2f} s CPU"
        )
    return (
        f"{_range(r['whole_ratios'])}× (median {r['whole_ratio']:.1f}×; {n['wall']:.2f} s against "
        f"{o['wall']:.2f} s; start-up {n['rest']:.2f} s, reading {n['read']:.2f} s, mapping "
        f"{n['map']:.2f} s, writing {n['write']:.2f} s){cpu}, {same}"
    )


def _ingest_row(r: dict) -> str:
    row = (
        f"{r['ratio']:.2f}× the floor ({r['mapqual_s']:.2f} s against {r['floor_s']:.2f} s, "
        f"{r['scans']} scans, `--deskew off` as the floor)"
    )
    if "deskew_s" in r:  # results of before 2026-12-22 15:00 have no deskewing figure
        row += f"; deskewed (`--deskew auto`) {r['deskew_ratio']:.2f}× the floor"
    return row


def _stats_row(r: dict) -> str:
    return (
        f"{r['realtime_ratio']:.1f}× real time ({r['rays_per_s'] / 1e6:.2f} M rays/s, 1 core; "
        f"{r['over_map_1thread']:.1f}× the map update's speed)"
    )


def _wd_row(r: dict) -> str:
    w = r["wd"]
    return (
        f"{w['ratio']:.0f}× ({w['ms']:.3f} ms against {w['pot_ms']:.1f} ms per cuboid, "
        f"{w['cuboids']} cuboids; max rel. diff {w['max_rel_diff']:.0e}; POT's cap stops "
        f"{w['pot_capped_share']:.0%} of them)"
    )


def _wd_converged_row(r: dict) -> str:
    c = r["wd_converged"]
    return (
        f"{c['time_ratio']:.1f}× the time of `pot`; mean {c['iter_mean']:.0f} iterations (max "
        f"{c['iter_max']}) against {c['pot_iter_mean']:.0f}; equal to "
        f"{c['max_rel_diff_converged']:.0e} where POT converges; `pot` capped on "
        f"{c['pot_capped_share']:.0%}, `converged` stopped by its safety cap on {c['at_safety_cap']}"
    )


def _whole_map_row(r: dict) -> str:
    m = r["whole_map"]
    capped = f"; WD_occ capped on {m['occ_capped_share']:.0%} of U_occ" if "occ_capped_share" in m else ""
    return f"{m['wall']:.1f} s wall ({m['cpu']:.1f} s CPU, {m['cuboids']:,} cuboids){capped}"


def _degrade_row(r: dict) -> str:
    return (
        f"{r['full_min_cpu']:.1f} min projected on {r['workers']} workers from CPU time "
        f"({r['full_min_wall']:.1f} min from the wall time; {r['peer_ratio']:.0f}× the POT/SciPy peer)"
    )


def _nbv_row(r: dict) -> str:
    out = f"{r['decision_s']:.3f} s ({r['candidates']} candidates; path gains "
    out += f"{r['path_worst_cpu_s']:.3f} s CPU)"
    if "explore_wall_s" in r:
        out += f"; {r['goals']}-goal exploration {r['explore_wall_s']:.0f} s"
    return out


def _first_run_row(r: dict) -> str:
    per = ", ".join(f"{k} {t['after'] / t['warm']:.2f}×" for k, t in r["commands"].items())
    tot = r["total"]
    return (
        f"after `mapqual warmup` ({r['warmup_s']:.0f} s) / second run: {per}; without the warm-up the "
        f"first runs take {tot['cold'] / tot['warm']:.1f}× the second ({tot['cold']:.0f} s against "
        f"{tot['warm']:.0f} s)"
    )


def _plots_share_row(r: dict) -> str:
    shares = {k: v["share"] for k, v in r["demo"].items()}
    if "degrade_study" in r:
        shares["degrade-study"] = r["degrade_study"]["share"]
    over = [f"{k} {v:.0%}" for k, v in sorted(shares.items(), key=lambda kv: -kv[1]) if v > 0.25]
    within = len(shares) - len(over)
    w = r["demo_world"]
    return (
        f"{within} of {len(shares)} commands within; over: {', '.join(over) or 'none'} "
        f"(demo {w['size']:g} m, {w['trees']} trees, {w['stops']} stops)"
    )


def _plots_ratio_row(r: dict) -> str:
    m = r["eval_metrics_whole_map"]
    out = f"{m['ratio']:.2f}× ({m['wall']:.1f} s against {m['no_plots_wall']:.1f} s; "
    out += f"figures {m['share']:.0%})"
    if "degrade_study" in r:
        out += f"; degrade-study {r['degrade_study']['ratio']:.2f}×"
    return out


# (what, script, target, results file or None, formatter) in table order
ROWS: list[tuple[str, str, str, str | None, Callable[[dict], str] | None]] = [
    (
        "ingest, 1,000 Ouster-like scans",
        "bench_ingest.py",
        "≤ 2× the rosbags + numpy floor",
        "bench_ingest",
        _ingest_row,
    ),
    ("map building, OS1-16 scans", "bench_build_map.py", "≥ 30× pyoctomap", "bench_build_map", _map_row),
    (
        "build-map, whole command, 60 sweeps",
        "bench_build_map.py",
        "≥ 15× `--engine octomap`",
        "bench_build_map",
        _whole_row,
    ),
    ("viewpoint-statistics update", "bench_stats.py", "≥ 20× OS1-16 real time", "bench_stats", _stats_row),
    ("WD_occ per cuboid (n = 10)", "bench_metrics.py", "≥ 30× POT `ot.sinkhorn2`", "bench_metrics", _wd_row),
    (
        "WD_occ, `--wd-solver converged` against `pot`",
        "bench_metrics.py",
        "to the tolerance, never capped; equal where POT converges",
        "bench_metrics",
        _wd_converged_row,
    ),
    (
        "whole 60×60×6 m map, all default metrics",
        "bench_metrics.py",
        "< 30 s",
        "bench_metrics",
        _whole_map_row,
    ),
    (
        "eval-metrics whole map, figures on / `--no-plots`",
        "bench_plots.py",
        "≤ 1.5×",
        "bench_plots",
        _plots_ratio_row,
    ),
    (
        "figures' share of each command's wall time",
        "bench_plots.py",
        "≤ 25 %",
        "bench_plots",
        _plots_share_row,
    ),
    (
        "first run per command, fresh numba cache",
        "bench_first_run.py",
        "≤ 1.5× the second run after `mapqual warmup`",
        "bench_first_run",
        _first_run_row,
    ),
    ("degradation study at thesis scale", "bench_degrade.py", "15 min", "bench_degrade", _degrade_row),
    ("NBV decision, ~300 candidates", "bench_nbv.py", "< 1 s", "bench_nbv", _nbv_row),
]
RECORDING = tuple(dict.fromkeys(script for _, script, _, name, _ in ROWS if name))  # written by --run


def _block(text: str) -> str | None:
    if START not in text or END not in text:
        return None
    return text.split(START, 1)[1].split(END, 1)[0]


def _kept_cells(readme: str) -> dict[str, str]:
    """The result cell of each row now in the README's table, by its first cell."""
    block = _block(readme) or readme
    cells = {}
    for line in block.splitlines():
        if re.match(r"\| .* \| `bench_\w+\.py` \|", line):
            parts = [c.strip() for c in line.strip().strip("|").split("|")]
            cells[parts[0]] = parts[-1]
    return cells


def render(readme: str) -> str:
    """The table block (between the markers) from the results files and the README's kept rows."""
    kept = _kept_cells(readme)
    results = {}
    for path in sorted(RESULTS.glob("*.json")):
        results[path.stem] = json.loads(path.read_text(encoding="utf-8"))
    lines, machines = [], {}
    for what, script, target, name, fmt in ROWS:
        r = results.get(name or "")
        try:
            text = fmt(r) if r is not None and fmt is not None else None
        except KeyError:  # a run of some parts only: this row's figures are not in it
            text = None
        if text is not None and r is not None:
            load = f", load {r['load']:.1f}" if "load" in r else ""
            quick = ", quick mode" if r.get("quick") else ""
            cell = f"{text} ({r['date']}{quick}{load})"
            machines[r["machine"]] = script
        else:
            cell = kept.get(what, "not measured yet")
        lines.append(f"| {what} | `{script}` | {target} | {cell} |")
    head = [
        "",
        "Written by `benchmarks/perf_table.py` from `benchmarks/results/*.json`; rows without a results "
        "file keep their earlier figures (2026-12-20, 2-core AMD EPYC, Zen 5).",
        *(f"`{s}` ran on: {m}" for m, s in machines.items()),
        "",
        "| what | script (`benchmarks/`) | target | result |",
        "|---|---|---|---|",
    ]
    return "\n".join(head + lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when a table is not what the results give")
    ap.add_argument("--run", action="store_true", help="run the recording benchmarks first")
    args = ap.parse_args()
    if args.run:
        for script in RECORDING:
            subprocess.run([sys.executable, str(HERE / script)], check=True)
    block = render(PAGES[0].read_text(encoding="utf-8"))
    stale = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        if _block(text) is None:
            raise SystemExit(f"{page}: no {START} ... {END} markers")
        if _block(text) == block:
            continue
        stale.append(page)
        if not args.check:
            head, rest = text.split(START, 1)
            page.write_text(head + START + block + END + rest.split(END, 1)[1], encoding="utf-8")
    if args.check and stale:
        raise SystemExit(
            f"stale performance table in {', '.join(map(str, stale))}: run benchmarks/perf_table.py"
        )
    for page in stale:
        print(f"wrote the performance table of {page.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
