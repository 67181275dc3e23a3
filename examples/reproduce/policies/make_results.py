#!/usr/bin/env python3
"""Write policies/RESULTS.md from out/study (mapqual compare-policies) beside thesis Fig. 6.2.

Fig. 6.2 is a plot without printed values: the thesis' two claims are compared with
numbers read from the study's runs.csv, curves.csv and policy_table.csv.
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

STAT_POLICIES = ["nobs", "rmin", "nomega", "sigma"]
BASELINES = ["random-frontier", "closest-frontier", "random-free"]
ORDER = STAT_POLICIES + BASELINES
DIFFICULTY = ["rect", "cross", "helicoid", "trees"]  # the thesis' order of increasing difficulty
THESIS_CLAIMS = (
    "\"our methods consistently exhibit higher curves compared to the others\"",
    "\"This difference becomes more pronounced as the difficulty in the assets increase\"",
)


def mean(v) -> float:
    v = [x for x in v if not math.isnan(x)]
    return sum(v) / len(v) if v else math.nan


def main() -> int:
    out = HERE / "out"
    study = out / "study"
    runs = read_csv(study / "runs.csv")
    curves: dict = {}
    for r in read_csv(study / "curves.csv"):
        curves.setdefault(r["task"], []).append((num(r["discovered"]), num(r["Q"])))
    types = sorted(
        {r["type"] for r in runs}, key=lambda t: (DIFFICULTY.index(t) if t in DIFFICULTY else 99, t)
    )

    # Q at equal discovered space, per world type and discovered ratio d (0.01 grid):
    # S(d) = mean Q of the statistics policies that reached d, B(d) = the same for the baselines
    equal_rows, gaps, verdict_rows = [], {}, []
    for t in types:
        rs = [r for r in runs if r["type"] == t]
        at: dict = {}  # d -> policy -> [Q]
        for r in rs:
            for d, q in curves[r["task"]]:
                if not math.isnan(q):
                    at.setdefault(round(d, 2), {}).setdefault(r["policy"], []).append(q)
        diffs, wins, per_policy = [], 0, {p: [] for p in ORDER}
        for d in sorted(at):
            sq = [mean(at[d][p]) for p in STAT_POLICIES if p in at[d]]
            bq = [mean(at[d][p]) for p in BASELINES if p in at[d]]
            if sq and bq:
                diffs.append(mean(sq) - mean(bq))
                wins += mean(sq) > mean(bq)
                for p in ORDER:
                    if p in at[d]:
                        per_policy[p].append(mean(at[d][p]))
        both = [
            d
            for d in sorted(at)
            if any(p in at[d] for p in STAT_POLICIES) and any(p in at[d] for p in BASELINES)
        ]
        gaps[t] = mean(diffs)
        # the stricter comparison: only the d that every run of the world reached
        lo = max(min(d for d, q in curves[r["task"]] if not math.isnan(q)) for r in rs)
        hi = min(num(r["final_discovered"]) for r in rs)
        strict = [
            mean([mean(at[d][p]) for p in STAT_POLICIES if p in at[d]])
            - mean([mean(at[d][p]) for p in BASELINES if p in at[d]])
            for d in sorted(at)
            if lo - 1e-9 <= d <= hi + 1e-9 and all(p in at[d] for p in {r["policy"] for r in rs})
        ]
        rng = f"{both[0]:.2f}–{both[-1]:.2f}" if both else "—"
        equal_rows.append([t, rng, len(diffs)] + [fmt(mean(per_policy[p]), 4) for p in ORDER])
        verdict_rows.append(
            [
                t,
                rng,
                f"{gaps[t]:+.4f}" if diffs else "—",
                f"{wins}/{len(diffs)}",
                "yes" if diffs and gaps[t] > 0 else "no",
                f"{lo:.2f}–{hi:.2f}: {mean(strict):+.4f}" if strict else f"{lo:.2f}–{hi:.2f}: —",
            ]
        )

    table = read_csv(study / "policy_table.csv")
    pol_rows = []
    table = sorted(
        table,
        key=lambda r: (
            types.index(r["type"]) if r["type"] in types else 99,
            ORDER.index(r["policy"]) if r["policy"] in ORDER else 99,
        ),
    )
    for r in table:
        if r["type"] == "all" and len(types) > 1:
            continue
        pol_rows.append(
            [
                r["type"],
                r["policy"],
                r["runs"],
                fmt(r["Q@30"], 4),
                fmt(r["Q@50"], 4),
                fmt(r["Q@70"], 4),
                fmt(r["auc"], 4),
                fmt(r["goals"], 1),
                fmt(r["path_length"], 0),
                fmt(r["final_discovered"], 2),
                fmt(r["decision_seconds"], 2),
            ]
        )
    stop_rows = [
        [r["type"], r["policy"], r["goals"], fmt(r["final_discovered"], 2), r["stop_reason"]]
        for r in sorted(
            runs,
            key=lambda r: (types.index(r["type"]), ORDER.index(r["policy"]) if r["policy"] in ORDER else 99),
        )
    ]

    # run-to-run spread: mean over d of (max - min) Q between the runs of one (world, policy)
    spreads = []
    for t in types:
        for p in ORDER:
            tasks = [r["task"] for r in runs if r["type"] == t and r["policy"] == p]
            if len(tasks) < 2:
                continue
            by_d: dict = {}
            for task in tasks:
                for d, q in curves[task]:
                    if not math.isnan(q):
                        by_d.setdefault(round(d, 2), []).append(q)
            spreads += [max(v) - min(v) for v in by_d.values() if len(v) == len(tasks)]
    gap_abs = [abs(g) for g in gaps.values() if not math.isnan(g)]
    spread_txt = (
        f"the min–max band between the runs of one policy is {mean(spreads):.4f} wide on average, "
        f"larger than {sum(g < mean(spreads) for g in gap_abs)} of the {len(gap_abs)} mean gaps S − B above: "
        f"with so few runs these gaps are not evidence either way."
        if spreads
        else "with one run per policy there is no band and no estimate of the run-to-run spread, so a small "
        "difference between policies is not evidence."
    )
    claim1 = all(g > 0 for g in gaps.values())
    ordered = [gaps[t] for t in types if t in DIFFICULTY]
    claim2 = len(ordered) >= 2 and all(b > a for a, b in zip(ordered, ordered[1:]))

    figures = []
    got = copy_figure(study / "q_vs_discovered.png", HERE / "fig_q_vs_discovered.png")
    if got:
        figures.append(
            f"![Q against discovered space]({got})\n\n"
            "*Q against the discovered ratio, mean and min–max band per policy (cf. thesis Fig. 6.2)*"
        )

    s = read_json(study / "summary.json")
    params = s["provenance"]["parameters"]
    ex = params["explore"]
    verdict_header = ["world", "d range", "mean S(d) − B(d)", "d where S > B", "statistics policies higher"]
    verdict_header.append("only the d every run reached: range, mean S − B")
    policy_header = ["world", "policy", "runs", "Q@30", "Q@50", "Q@70", "AUC", "goals", "path (m)"]
    policy_header += ["final discovered", "decision (s)"]
    text = f"""# Next-best-view policies: map quality against discovered space — thesis Fig. 6.2

Reproduced with `mapqual compare-policies` by `run.sh` (this file is written by
`make_results.py` from the files in `out/`).

## Set-up

| | this run | thesis |
|---|---|---|
| worlds | {', '.join(types)}: {len(types)} generated worlds, poisson-cluster, 60 m, 50 assets (see run.sh) \
| 4 worlds of one distribution in Fig. 6.2 (12 in the study) |
| policies | {', '.join(params['policies'])} | the same seven |
| noise levels × runs | {params['noise_levels']} × {params['runs']} \
| Fig. 6.2: perfect localisation × 3 runs |
| stop | discovered ≥ {ex['discovered']} or {ex['max_goals']} goals | 70 % or 100 goals |
| α (cost weight) | {params['default_alpha']} | not stated |
| Q | eq. 6.5 with {ex['q_metric'].upper()} for U_occ, {ex.get('q_norm', 'fixed')} bounds, cuboids from \
z = {"one voxel" if ex.get("z_offset", 0.0) is None else ex.get("z_offset", 0.0)} | eq. 6.5 (COV), min–max |

## Q at equal discovered space

At every discovered ratio d (steps of 0.01) that at least one statistics policy and one
baseline reached, S(d) is the mean Q of the statistics policies there and B(d) that of the
baselines. Mean Q of each policy over those d (a policy counts only where it has a value):

{md_table(["world", "d range", "points"] + ORDER, equal_rows)}

## The thesis' claims, checked on these numbers

{md_table(verdict_header, verdict_rows)}

1. {THESIS_CLAIMS[0]}: {'holds here' if claim1 else 'does **not** hold here'} \
(criterion: mean S(d) − B(d) > 0 in every world).
2. {THESIS_CLAIMS[1]}: {'holds here' if claim2 else 'does **not** hold here'} \
(criterion: mean S(d) − B(d) increases from each world to the next harder one; \
here {', '.join(f'{t} {gaps[t]:+.5f}' for t in types)}, in the thesis' order of difficulty).

The differences are in the third decimal: Q averages over every cuboid of the world box,
most of them empty and far from any goal, so a few goals move it little.

## Per policy (compare-policies' table)

Q@x: Q when the run first reached x of the ground plane discovered (its first stop's Q when
that stop was already beyond x; — if no run ever reached x); AUC: mean Q over 30–70 %
discovered, the part a run never reached counting 0.

{md_table(policy_header, pol_rows)}

Why each run stopped:

{md_table(["world", "policy", "goals", "final discovered", "stop reason"], stop_rows)}

## Figures

{(chr(10) * 2).join(figures) if figures else '(no figure found)'}

## What was reproduced, what was not

- Reproduced: TELEPORT explorations with the four viewpoint-statistics policies and the
  three baselines, Q (eq. 6.5) against the discovered ratio, mean and min–max band.
- Reduced: {len(types)} world(s) (thesis Fig. 6.2: 4, its study: 12), {params['runs']} run(s) \
instead of 3, at most
  {ex['max_goals']} goals instead of 100, so the slow statistics policies often stop before 70 %;
  {spread_txt}
- Not reproduced: the noise levels 1 and 2 (the thesis shows they do not change the trend).

## Cost

{timing_section(out)}

## Commands

{commands_section(out)}
"""
    (HERE / "RESULTS.md").write_text(text)
    print(f"wrote {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
