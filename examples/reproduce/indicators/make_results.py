#!/usr/bin/env python3
"""Write indicators/RESULTS.md from out/ (mapqual test-indicators) beside thesis Table 5.3.

Ratios, p-values and population sizes are read from the test-indicators outputs; the
thesis values are the constants below, transcribed from the thesis text.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from results_util import (  # noqa: E402 (results_util lives one folder up, on the path just inserted)
    commands_section,
    copy_figure,
    fmt,
    md_table,
    num,
    read_csv,
    read_json,
    timing_section,
)

STATS = ["n_obs", "r_min", "n_omega", "sigma_theta"]
LABEL = {"n_obs": "n_obs", "r_min": "r_min", "n_omega": "n_Ω", "sigma_theta": "σ_θ"}
# Thesis Table 5.3: "Ratio of the experiments for which the p-value of the test is smaller
# than 0.05" over 18 WAYPOINTS experiments (3 TREES + 3 RECT worlds x 3 noise levels).
THESIS_TABLE_5_3 = {
    "occ": {"n_obs": 0.83, "r_min": 0.62, "n_omega": 0.67, "sigma_theta": 0.81},
    "empty": {"n_obs": 1.0, "r_min": 1.0, "n_omega": 1.0, "sigma_theta": 1.0},
}
# Thesis Table 5.2: cuboid populations per experiment (mean ± std) in 60 m x 60 m worlds.
THESIS_TABLE_5_2 = {
    "trees": {"occ": "1492 ± 347", "empty": "6008 ± 1069"},
    "rect": {"occ": "705 ± 132", "empty": "4364 ± 801"},
}


def ratios(folder: Path) -> dict:
    """{(statistic, set): (ratio, significant, defined)} from ratios.csv."""
    return {
        (r["statistic"], r["set"]): (num(r["ratio"]), int(num(r["significant"])), int(num(r["defined"])))
        for r in read_csv(folder / "ratios.csv")
    }


def cell(v) -> str:
    ratio, sig, n = v
    return f"{fmt(ratio)} ({sig}/{n})"


def experiment_type(name: str) -> str:
    for t in ("waypoints", "random", "front", "lat"):
        if f"_{t}_" in f"_{name}_":
            return t
    return "other"


def main() -> int:
    out = HERE / "out"
    runs_out = HERE.parent / "runs" / "out"
    wp, alls = ratios(out / "waypoints"), ratios(out / "all")
    n_wp = max(v[2] for v in wp.values())
    n_all = max(v[2] for v in alls.values())

    rows, diffs = [], []
    for s in STATS:
        rows.append(
            [
                LABEL[s],
                cell(wp[(s, "occ")]),
                cell(alls[(s, "occ")]),
                fmt(THESIS_TABLE_5_3["occ"][s]),
                cell(wp[(s, "empty")]),
                cell(alls[(s, "empty")]),
                fmt(THESIS_TABLE_5_3["empty"][s]),
            ]
        )
        for st in ("occ", "empty"):
            diffs.append(abs(wp[(s, st)][0] - THESIS_TABLE_5_3[st][s]))

    tests = read_csv(out / "all" / "tests.csv")
    by_exp: dict = {}
    for t in tests:
        by_exp.setdefault(t["experiment"], {})[(t["statistic"], t["set"])] = t
    exp_rows = []
    for e in sorted(by_exp, key=lambda e: (experiment_type(e), e)):
        cells = []
        for st in ("occ", "empty"):
            for s in STATS:
                t = by_exp[e].get((s, st))
                if t is None or math.isnan(num(t["p_value"])):
                    cells.append("—")
                else:
                    p = num(t["p_value"])
                    cells.append(
                        ("**" if t["significant"] == "True" else "")
                        + f"{p:.1e}"
                        + ("**" if t["significant"] == "True" else "")
                    )
        exp_rows.append([e] + cells)

    # direction of the effect: median quality of the "better" half vs the other, U_occ
    direction_rows = []
    for s in STATS:
        better = worse = 0
        for e in by_exp:
            t = by_exp[e].get((s, "occ"))
            if t is None:
                continue
            mb, mw = num(t["median_quality_better"]), num(t["median_quality_worse"])
            if mb < mw:
                better += 1
            elif mb > mw:
                worse += 1
        direction_rows.append([LABEL[s], better, worse])

    report = read_json(out / "all" / "report.json")
    pops: dict = {}
    for info in report["provenance"].get("experiments", []):
        w = info.get("world", "all")
        pops.setdefault(w, []).append((info.get("kept_occ", 0), info.get("kept_empty", 0)))
    pop_rows = []
    for w in sorted(pops):
        occ = [a for a, _ in pops[w]]
        emp = [b for _, b in pops[w]]
        mean = lambda v: sum(v) / len(v)
        sd = lambda v, mean=mean: (sum((x - mean(v)) ** 2 for x in v) / max(len(v) - 1, 1)) ** 0.5
        th = THESIS_TABLE_5_2.get(w, {})
        pop_rows.append(
            [
                w,
                f"{mean(occ):.0f} ± {sd(occ):.0f}",
                th.get("occ", "—"),
                f"{mean(emp):.0f} ± {sd(emp):.0f}",
                th.get("empty", "—"),
                len(occ),
            ]
        )

    figures = []
    for src, name, caption in [
        (
            out / "all" / "quality_vs_statistic.png",
            "fig_quality_vs_statistic.png",
            "quality against each statistic (cf. thesis Fig. 5.2)",
        ),
        (
            out / "all" / "quality_by_height.png",
            "fig_quality_by_height.png",
            "quality by cuboid height (cf. thesis Fig. 5.3)",
        ),
    ]:
        got = copy_figure(src, HERE / name)
        if got:
            figures.append(f"![{caption}]({got})\n\n*{caption}*")

    # ablation: ground voxel layer inside the cuboids (z tiling from 0) vs from 0.1 m
    ablation_rows = []
    gfolder = out / "ground_layer" / "tests"
    if (gfolder / "tests.csv").is_file():
        ground = {(t["experiment"], t["statistic"], t["set"]): t for t in read_csv(gfolder / "tests.csv")}
        gpop = {
            i["experiment"]: i
            for i in read_json(gfolder / "report.json")["provenance"].get("experiments", [])
        }
        apop = {i["experiment"]: i for i in report["provenance"].get("experiments", [])}
        for e in sorted(gpop):
            for label, tests_of, pop in (
                ("from 0.1 m (main)", lambda s_, e=e: by_exp.get(e, {}).get((s_, "occ")), apop.get(e, {})),
                ("from 0 (ground layer in)", lambda s_, e=e: ground.get((e, s_, "occ")), gpop[e]),
            ):
                cells = []
                for s_ in STATS:
                    t = tests_of(s_)
                    cells.append(
                        "—"
                        if t is None
                        else (
                            ("**" if t["significant"] == "True" else "")
                            + f"{num(t['p_value']):.1e}"
                            + ("**" if t["significant"] == "True" else "")
                        )
                    )
                ablation_rows.append([e, label, pop.get("kept_occ", "—")] + cells)

    # where the non-significant U_occ tests are (the thesis saw no trend by asset or noise level)
    fails: dict = {}
    for e, tt in by_exp.items():
        for s_ in STATS:
            t = tt.get((s_, "occ"))
            if t is not None and t["significant"] != "True":
                key = (e.split("_")[0], experiment_type(e))
                fails[key] = fails.get(key, 0) + 1
    n_fail = sum(fails.values())
    fail_text = ", ".join(f"{w} {x}: {c}" for (w, x), c in sorted(fails.items())) if fails else "none"

    mean_abs = sum(diffs) / len(diffs)
    cfg = read_json(runs_out / "config.json")
    types, seeds, levels = cfg["assets"].split(), cfg["world_seeds"].split(), cfg["noise_levels"].split()
    worlds_txt = (
        f"{' and '.join(t.upper() for t in types)}, {len(seeds)} world(s) each (seeds {', '.join(seeds)}), "
        f"{cfg['world_size']:g} m × {cfg['world_size']:g} m, {cfg['world_count']} assets"
    )
    wp_txt = (
        f"{n_wp} WAYPOINTS runs ({len(types) * len(seeds)} worlds × noise levels {'/'.join(levels)}; one "
        f"{cfg['tour_length']:g} m tour per seed driven at {cfg['speed']:g} m/s)"
    )
    extra_txt = (
        f"RANDOM ({cfg['random_stops']} stops), FRONT, LAT ({cfg['line_length']:g} m lines), noise 0, "
        f"in every world: {n_all} runs in all"
    )
    ratio_header = ["statistic", "U_occ ours (WAYPOINTS)", "U_occ ours (all)", "U_occ thesis"]
    ratio_header += ["U_empty ours (WAYPOINTS)", "U_empty ours (all)", "U_empty thesis"]
    exp_header = ["experiment"] + [f"{LABEL[s]} occ" for s in STATS] + [f"{LABEL[s]} empty" for s in STATS]
    ablation_header = ["experiment", "cuboid tiling", "U_occ cuboids"] + [f"{LABEL[s]} occ" for s in STATS]
    text = f"""# Viewpoint statistics as quality indicators — thesis Table 5.3

Reproduced with `mapqual test-indicators` by `run.sh` on the simulated runs of
`../runs/make_runs.sh` (this file is written by `make_results.py` from the files in `out/`).

## Set-up

| | this run | thesis |
|---|---|---|
| worlds | {worlds_txt} | 3 RECT + 3 TREES, 60 m × 60 m |
| experiments for Table 5.3 | {wp_txt} | 18 WAYPOINTS runs |
| extra experiments | {extra_txt} | — |
| quality | AHD (p̂ = 0.8) in U_occ, L1 in U_empty; observed cuboids only | the same |
| test | one-sided Mann–Whitney U, split at the median of the statistic, p < 0.05 | the same |

The cuboid tiling starts 0.1 m above the ground (`--z-offset 0.1` in eval-metrics and stats),
so the ground voxel layer is in no cuboid; see the ablation below.

## Table 5.3 side by side: ratio of experiments with p < 0.05 (significant/defined)

{md_table(ratio_header, rows)}

Mean absolute difference to the thesis over the 8 cells (WAYPOINTS runs): {mean_abs:.2f}.

## Per experiment: p-values (bold: p < 0.05)

{md_table(exp_header, exp_rows)}

Non-significant U_occ tests (p ≥ 0.05), {n_fail} of {4 * len(by_exp)}, by world and experiment: {fail_text}.
The thesis found no trend in its non-significant tests across asset types and noise levels.

Direction in U_occ (all runs): number of runs where the median AHD of the cuboids on the
"better" side of the split (many / diverse / close observations) is lower (as hypothesised)
or higher than on the other side.

{md_table(["statistic", "as hypothesised", "opposite"], direction_rows)}

## Ablation: the ground voxel layer inside the cuboids

The WAYPOINTS recordings of the first world of each type (noise 0) evaluated with the cuboid \
tiling from z = 0, so the
first layer holds the ground voxels [0, 0.1) m and every ground cuboid is in U_occ. U_occ
p-values (bold: p < 0.05) and the number of observed U_occ cuboids:

{md_table(ablation_header, ablation_rows) if ablation_rows else '(not run)'}

## Cuboid populations (cf. thesis Table 5.2, 60 m × 60 m worlds)

{md_table(["world", "U_occ ours", "U_occ thesis", "U_empty ours", "U_empty thesis", "runs"], pop_rows)}

## Figures

{(chr(10) * 2).join(figures) if figures else '(no figure found)'}

## What was reproduced, what was not

- Reproduced: the test design of Table 5.3 (per-run median split, one-sided Mann–Whitney U,
  AHD/L1, ratio of runs with p < 0.05) on {n_wp} WAYPOINTS runs instead of 18, in
  {len(seeds)} world(s) per type instead of three, {cfg['world_size']:g} m worlds instead of 60 m, \
a {cfg['tour_length']:g} m tour.
- With so few runs a ratio moves in steps of 1/{n_wp}; it is an estimate with a wide margin.
- Not reproduced: the thesis' exact waypoints and Gazebo worlds.
- Thesis scale: `WORLD_SIZE=60 WORLD_COUNT=50 WORLD_SEEDS="1 2 3" TOUR_LENGTH=120 ./run.sh`.

## Cost

Shared runs (`../runs/make_runs.sh`):

{timing_section(runs_out)}

This experiment's own commands:

{timing_section(out)}

## Commands

{commands_section(runs_out, limit=8)}

{commands_section(out)}
"""
    (HERE / "RESULTS.md").write_text(text)
    print(f"wrote {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
