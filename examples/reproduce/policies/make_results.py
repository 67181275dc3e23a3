#!/usr/bin/env python3
"""Write policies/RESULTS.md from out/study (mapqual compare-policies) beside thesis Fig. 6.2.

Fig. 6.2 is a plot without printed values: the thesis' two claims are checked with the
paired tests of the study's tests.csv (each policy against each baseline, paired over the
seeds, worlds and noise levels of one world type), and the policy table, runs.csv (which
term of Q moves) and the two figures (Q against discovered space and against path length).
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
DIFFICULTY = ["rect", "cross", "helicoid", "trees"]  # the thesis' order of increasing difficulty
THESIS_CLAIMS = (
    "\"our methods consistently exhibit higher curves compared to the others\"",
    "\"This difference becomes more pronounced as the difficulty in the assets increase\"",
)
ALPHA = 0.05  # significance level of the verdicts
TARGET = 0.05  # the issue's target: the best of our policies >= 5 % above the best baseline in trees


def mean(v) -> float:
    v = [x for x in v if not math.isnan(x)]
    return sum(v) / len(v) if v else math.nan


def base(policy: str) -> str:
    return policy.split("+")[0]


def order(policy: str) -> tuple:
    known = STAT_POLICIES + ["quality"] + BASELINES
    return (known.index(base(policy)) if base(policy) in known else 99, policy)


def pct(v) -> str:
    x = num(v)
    return "—" if math.isnan(x) else f"{100 * x:+.1f} %"


def pval(v) -> str:
    x = num(v)
    return "—" if math.isnan(x) else (f"**{x:.3g}**" if x < ALPHA else f"{x:.3g}")


def test_rows(tests: list[dict], types: list[str], by_path: bool) -> list[list]:
    pre = "auc_by_path_" if by_path else ""
    auc = "auc_by_path" if by_path else "auc"
    rows = []
    for t in types + ["all"]:
        for r in sorted(
            (r for r in tests if r["world_type"] == t), key=lambda r: (order(r["policy"]), r["baseline"])
        ):
            rows.append(
                [
                    t,
                    r["policy"],
                    r["baseline"],
                    r[f"{pre}n_pairs"],
                    fmt(r[f"{auc}_policy"], 4),
                    fmt(r[f"{auc}_baseline"], 4),
                    f"{num(r[f'{auc}_diff']):+.4f} ({pct(r[f'{auc}_rel_diff'])})",
                    f"[{num(r[f'{pre}ci_low']):+.4f}, {num(r[f'{pre}ci_high']):+.4f}]",
                    pval(r[f"{pre}p_value"]),
                    pval(r.get(f"{pre}p_holm", "nan")),
                ]
            )
    return rows


def claims(tests: list[dict], types: list[str], by_path: bool) -> tuple[list[list], bool, bool, dict]:
    """Per world type: how many (statistics policy, baseline) rows are above 0 and significant;
    claim 1 (all significant and positive in every type) and claim 2 (the mean difference
    grows with the thesis' difficulty order)."""
    pre = "auc_by_path_" if by_path else ""
    auc = "auc_by_path" if by_path else "auc"
    rows, gaps, all_sig = [], {}, True
    for t in types:
        rs = [
            r
            for r in tests
            if r["world_type"] == t and r["policy"] in STAT_POLICIES and r["baseline"] in BASELINES
        ]
        if not rs:
            continue
        diffs = [num(r[f"{auc}_diff"]) for r in rs]
        rel = [num(r[f"{auc}_rel_diff"]) for r in rs]
        pos = sum(d > 0 for d in diffs)
        sig = sum(num(r[f"{auc}_diff"]) > 0 and num(r[f"{pre}p_value"]) < ALPHA for r in rs)
        all_sig &= sig == len(rs)
        gaps[t] = mean(diffs)
        rows.append([t, len(rs), f"{pos}/{len(rs)}", f"{sig}/{len(rs)}", f"{gaps[t]:+.4f}", pct(mean(rel))])
    ordered = [gaps[t] for t in DIFFICULTY if t in gaps]
    claim2 = len(ordered) >= 2 and all(b > a for a, b in zip(ordered, ordered[1:]))
    return rows, bool(rows) and all_sig, claim2, gaps


def target_rows(tests: list[dict], world: str, by_path: bool) -> tuple[list[list], bool]:
    """Every non-baseline policy in ``world`` against its weakest margin over the baselines."""
    pre = "auc_by_path_" if by_path else ""
    auc = "auc_by_path" if by_path else "auc"
    rs = [r for r in tests if r["world_type"] == world]
    out, met = [], False
    for p in sorted({r["policy"] for r in rs}, key=order):
        mine = [r for r in rs if r["policy"] == p and r["baseline"] in BASELINES]
        if not mine:
            continue
        worst = min(mine, key=lambda r: num(r[f"{auc}_rel_diff"]))
        ok = all(num(r[f"{auc}_rel_diff"]) >= TARGET and num(r[f"{pre}p_value"]) < ALPHA for r in mine)
        met |= ok
        out.append(
            [
                p,
                worst["baseline"],
                pct(worst[f"{auc}_rel_diff"]),
                pval(max(num(r[f"{pre}p_value"]) for r in mine)),
                "yes" if ok else "no",
            ]
        )
    return out, met


def main() -> int:
    out = HERE / "out"
    study = out / "study"
    runs = read_csv(study / "runs.csv")
    tests = read_csv(study / "tests.csv") if (study / "tests.csv").is_file() else []
    types = sorted(
        {r["type"] for r in runs}, key=lambda t: (DIFFICULTY.index(t) if t in DIFFICULTY else 99, t)
    )
    s = read_json(study / "summary.json")
    params = s["provenance"]["parameters"]
    ex = params["explore"]
    p_test = tests[0]["test"] if tests else "—"
    n_pairs = sorted({int(num(r["n_pairs"])) for r in tests if r["world_type"] != "all"})

    c_rows, claim1, claim2, gaps = claims(tests, types, by_path=False)
    cp_rows, claim1_path, claim2_path, gaps_path = claims(tests, types, by_path=True)
    hardest = "trees" if "trees" in types else (types[-1] if types else "")
    t_rows, target = target_rows(tests, hardest, by_path=False)
    tp_rows, target_path = target_rows(tests, hardest, by_path=True)

    # which term of Q moves: the runs' last-stop Q, Q_occ, Q_empty, Q over observed cuboids
    term_rows = []
    labels = sorted(
        {
            (r["type"], r["policy"] + ("" if r.get("gain", "point") == "point" else "+" + r["gain"]))
            for r in runs
        },
        key=lambda k: ((types.index(k[0]) if k[0] in types else 99), order(k[1])),
    )
    for t, lab in labels:
        rs = [
            r
            for r in runs
            if r["type"] == t
            and r["policy"] + ("" if r.get("gain", "point") == "point" else "+" + r["gain"]) == lab
        ]
        term_rows.append(
            [t, lab, len(rs)]
            + [
                fmt(mean([num(r[k]) for r in rs]), 4)
                for k in (
                    "final_Q",
                    "final_Q_occ",
                    "final_Q_empty",
                    "final_Q_observed",
                    "final_observed_fraction",
                    "final_discovered",
                )
            ]
            + [fmt(mean([num(r["path_length"]) for r in rs]), 0), fmt(mean([num(r["goals"]) for r in rs]), 1)]
        )

    table = sorted(
        read_csv(study / "policy_table.csv"),
        key=lambda r: (types.index(r["type"]) if r["type"] in types else 99, order(r["policy"])),
    )
    pol_rows = [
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
        for r in table
        if not (r["type"] == "all" and len(types) == 1)  # "all" = the one type
    ]
    stops: dict = {}
    for r in runs:
        stops.setdefault((r["type"], r["stop_reason"]), 0)
        stops[(r["type"], r["stop_reason"])] += 1
    stop_rows = [[t, reason, n] for (t, reason), n in sorted(stops.items())]

    figures = []
    for src, name, caption in (
        (
            "q_vs_discovered.png",
            "fig_q_vs_discovered.png",
            "Q against the discovered ratio, mean and min–max band per policy (cf. thesis Fig. 6.2)",
        ),
        (
            "q_vs_path.png",
            "fig_q_vs_path.png",
            "Q against the travelled path length, mean and min–max band per policy",
        ),
    ):
        got = copy_figure(study / src, HERE / name)
        if got:
            figures.append(f"![{caption}]({got})\n\n*{caption}*")

    cpu = sum(num(r.get("seconds", "nan")) for r in runs) if runs and "seconds" in runs[0] else math.nan
    policies = sorted(
        {r["policy"] + ("" if r.get("gain", "point") == "point" else "+" + r["gain"]) for r in runs},
        key=order,
    )
    test_header = [
        "world",
        "policy",
        "baseline",
        "pairs",
        "AUC policy",
        "AUC baseline",
        "difference",
        "95 % CI",
        "p",
    ]
    test_header.append("p (Holm)")
    claim_header = [
        "world",
        "rows",
        "difference > 0",
        f"> 0 and p < {ALPHA}",
        "mean difference",
        "mean relative",
    ]
    term_header = ["world", "policy", "runs", "Q", "Q_occ", "Q_empty", "Q observed", "observed", "discovered"]
    term_header += ["path (m)", "goals"]
    policy_header = ["world", "policy", "runs", "Q@30", "Q@50", "Q@70", "AUC", "goals", "path (m)"]
    policy_header += ["final discovered", "decision (s)"]
    run_time = (
        "Wall time of the runs summed (each on one core; an upper bound of their CPU time on a "
        f"shared machine): {cpu / 3600:.2f} h."
        if math.isfinite(cpu)
        else ""
    )
    text = f"""# Next-best-view policies: map quality against discovered space — thesis Fig. 6.2

Reproduced with `mapqual compare-policies` by `run.sh` (this file is written by
`make_results.py` from the files in `out/`).

## Set-up

| | this run | thesis |
|---|---|---|
| worlds | {', '.join(types)}: generated, poisson-cluster, 60 m, 50 assets (see run.sh) \
| 4 worlds of one distribution in Fig. 6.2 (12 in the study) |
| policies | {', '.join(policies)} | the seven without quality and +path |
| noise levels × seeds | {params['noise_levels']} × {params['runs']} \
| Fig. 6.2: perfect localisation × 3 runs |
| stop | discovered ≥ {ex['discovered']} or {ex['max_goals']} goals | 70 % or 100 goals |
| α (cost weight) | {params['default_alpha']} | not stated |
| Q | eq. 6.5 with {ex['q_metric'].upper()} for U_occ, {ex.get('q_norm', 'fixed')} bounds, cuboids from \
z = {"one voxel" if ex.get("z_offset") is None else ex.get("z_offset")} | eq. 6.5 (COV), min–max |

## How to read the tests

A pair is one (world, noise level, seed): both runs start from the same pose with the same
noise streams. Its AUC is the mean Q over the discovered ratios both runs reached (by
discovered) or over the path length both drove (by path: Q of the last stop reached within
ℓ metres). Per world type the table gives the mean AUC of the policy and of the baseline
over the pairs, their mean difference (relative to the baseline in brackets), a 95 %
percentile bootstrap interval of it and the two-sided p-value ({p_test}: the exact
sign-flip permutation test up to 16 pairs, else Wilcoxon's signed-rank test; pairs per row
here: {', '.join(map(str, n_pairs)) or '—'}). With n pairs the smallest exact p is 2/2ⁿ.
**Bold**: p < {ALPHA}. The verdicts use p; p (Holm) is adjusted over the rows of one world type.

## The thesis' claims, checked on these numbers

By discovered space (the thesis' axis):

{md_table(claim_header, c_rows)}

By path length:

{md_table(claim_header, cp_rows)}

1. {THESIS_CLAIMS[0]}: {'holds here' if claim1 else 'does **not** hold here'} by discovered space, \
{'holds' if claim1_path else 'does **not** hold'} by path length (criterion: every statistics policy \
above every baseline with p < {ALPHA} in every world type).
2. {THESIS_CLAIMS[1]}: {'holds here' if claim2 else 'does **not** hold here'} by discovered space, \
{'holds' if claim2_path else 'does **not** hold'} by path length (criterion: the mean difference grows \
from each world type to the next harder one; here {', '.join(f'{t} {gaps[t]:+.4f}' for t in gaps)}; \
by path {', '.join(f'{t} {gaps_path[t]:+.4f}' for t in gaps_path)}).

Target ({hardest}: the best of the statistics, quality and path-gain policies at least
{100 * TARGET:.0f} % above every baseline, p < {ALPHA}): {'**met**' if target else '**not met**'} by \
discovered space, {'**met**' if target_path else '**not met**'} by path length.

{md_table(["policy", "weakest against", "margin", "largest p", "target met"], t_rows)}

By path length:

{md_table(["policy", "weakest against", "margin", "largest p", "target met"], tp_rows)}

## tests.csv: by discovered space

{md_table(test_header, test_rows(tests, types, by_path=False))}

## tests.csv: by path length

{md_table(test_header, test_rows(tests, types, by_path=True))}

## Which term of Q moves

Means over the runs of each policy at their last stop: Q and its two set means (Q_occ over
U_occ, Q_empty over U_empty), Q over the observed cuboids only and the observed fraction.

{md_table(term_header, term_rows)}

## Per policy (compare-policies' table)

Q@x: Q when the run first reached x of the ground plane discovered; AUC: mean Q over
30–70 % discovered, the part a run never reached counting 0 (unpaired; the tests above pair).

{md_table(policy_header, pol_rows)}

Why the runs stopped:

{md_table(["world", "stop reason", "runs"], stop_rows)}

## Figures

{(chr(10) * 2).join(figures) if figures else '(no figure found)'}

## Cost

{timing_section(out)}

{run_time}

## Commands

{commands_section(out)}
"""
    (HERE / "RESULTS.md").write_text(text)
    print(f"wrote {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
