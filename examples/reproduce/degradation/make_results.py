#!/usr/bin/env python3
"""Write degradation/RESULTS.md from out/study (mapqual degrade-study) beside thesis Table 4.5.

Every number and symbol of "ours" is read from the study's files; the thesis' values are
the constants below, transcribed from the thesis text.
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

MODELS = ["occ", "free", "unknown", "random", "shift", "flip"]
MODEL_LABEL = {
    "occ": "N_occ",
    "free": "N_free",
    "unknown": "N_unknown",
    "random": "N_random",
    "shift": "N_shift",
    "flip": "N_flip",
}
METRICS = ["dkl", "wd_occ", "cov", "acc", "ahd", "kap"]
METRIC_LABEL = {"dkl": "DKL", "wd_occ": "WD_occ", "cov": "COV", "acc": "ACC", "ahd": "AHD", "kap": "KAP"}

# Thesis Table 4.5, "Metrics apparent sensitivity to the degradation types.
# -: not sensitive, x: sensitive, ?: unconclusive" (all world types; columns as MODELS).
THESIS_TABLE_4_5 = {
    "dkl": ["X", "?", "X", "X", "?", "X"],
    "wd_occ": ["X", "-", "-", "X", "-", "X"],
    "cov": ["-", "X", "X", "X", "X", "X"],
    "acc": ["X", "-", "-", "X", "X", "X"],
    "ahd": ["X", "?", "?", "X", "?", "X"],
    "kap": ["X", "?", "?", "X", "?", "X"],
}
THESIS_SCALE = "1500 cuboids from 12 worlds (3 distributions x 4 assets), 6 models, 200 iterations"


def base_metric(column: str) -> str:
    return column.split("@")[0]


def load_sensitivity(study: Path) -> dict:
    """{world: {metric: {model: symbol}}} from sensitivity.csv."""
    table: dict = {}
    for r in read_csv(study / "sensitivity.csv"):
        table.setdefault(r["world"], {})[base_metric(r["metric"])] = {m: r[m] for m in MODELS}
    return table


def band_widths(study: Path, metrics=("acc", "ahd"), model: str = "occ") -> dict:
    """{(metric, world): mean over n of the 10-90 % band width} from curves.csv."""
    acc: dict = {}
    for r in read_csv(study / "curves.csv"):
        m = base_metric(r["metric"])
        if m in metrics and r["model"] == model and r["world"] != "all":
            acc.setdefault((m, r["world"]), []).append(num(r["q90"]) - num(r["q10"]))
    return {k: sum(v) / len(v) for k, v in acc.items() if v}


def best_f1(study: Path) -> dict:
    """{(metric, model): (f1, precision, recall, theta)} at the best threshold, all worlds."""
    best: dict = {}
    for r in read_csv(study / "precision_recall.csv"):
        if r["world"] != "all":
            continue
        p, rc = num(r["precision"]), num(r["recall"])
        if math.isnan(p) or math.isnan(rc) or p + rc == 0:
            continue
        f1 = 2 * p * rc / (p + rc)
        key = (base_metric(r["metric"]), r["model"])
        if key not in best or f1 > best[key][0]:
            best[key] = (f1, p, rc, num(r["theta"]))
    return best


def main() -> int:
    out = HERE / "out"
    study = out / "study"
    summary = read_json(study / "summary.json")
    params = summary["parameters"]
    sens = load_sensitivity(study)
    ours = sens["all"]
    worlds = sorted(w for w in sens if w != "all")

    rows, same, decided_same, decided, diffs = [], 0, 0, 0, []
    for m in METRICS:
        cells = []
        for j, d in enumerate(MODELS):
            o, t = ours[m][d], THESIS_TABLE_4_5[m][j]
            cells.append(f"{o} / {t}" + (" ✓" if o == t else ""))
            same += o == t
            if t != "?":
                decided += 1
                decided_same += o == t
            if o != t:
                diffs.append(f"{METRIC_LABEL[m]} × {MODEL_LABEL[d]}: ours {o}, thesis {t}")
        rows.append([METRIC_LABEL[m]] + cells)
    n_cells = len(METRICS) * len(MODELS)
    # cells where the thesis was sure (X or -) and we say the opposite: the real disagreements
    contradictions = [
        s for s in diffs if ("thesis X" in s and "ours -" in s) or ("thesis -" in s and "ours X" in s)
    ]

    per_world = []
    for w in worlds:
        per_world.append(
            f"**{w}**\n\n"
            + md_table(
                ["metric"] + [MODEL_LABEL[d] for d in MODELS],
                [[METRIC_LABEL[m]] + [sens[w][m][d] for d in MODELS] for m in METRICS],
            )
        )

    bands = band_widths(study)
    band_rows, widest = [], {}
    for m in ("acc", "ahd"):
        vals = {w: bands.get((m, w), math.nan) for w in worlds}
        band_rows.append([METRIC_LABEL[m]] + [fmt(vals[w], 3) for w in worlds])
        finite = {w: v for w, v in vals.items() if not math.isnan(v)}
        widest[m] = max(finite, key=finite.get) if finite else "—"

    f1 = best_f1(study)
    f1_rows = [
        [METRIC_LABEL[m]]
        + [
            (
                f"{f1[(m, d)][0]:.2f} ({f1[(m, d)][1]:.2f}/{f1[(m, d)][2]:.2f})"
                if (m, d) in f1
                else "undefined"
            )
            for d in MODELS
        ]
        for m in METRICS
    ]

    figures = []
    for src, name, caption in [
        (
            study / "curves_cross.png",
            "fig_curves_cross.png",
            "metric vs n, CROSS worlds (cf. thesis Fig. 4.2 top)",
        ),
        (study / "curves_all_worlds.png", "fig_curves_all_worlds.png", "metric vs n, every world type"),
        (
            study / "pr_cross.png",
            "fig_pr_cross.png",
            "precision-recall, CROSS worlds (cf. thesis Fig. 4.3 left)",
        ),
    ]:
        got = copy_figure(src, HERE / name)
        if got:
            figures.append(f"![{caption}]({got})\n\n*{caption}*")

    cub = summary.get("cuboids", {})
    n_cuboids = sum(cub.get("sampled", {}).values())
    rule_line = next(
        (ln for ln in (study / "sensitivity.md").read_text().splitlines() if ln.startswith("X:")), ""
    )
    text = f"""# Metric sensitivity to degradation — thesis Table 4.5, Fig. 4.2–4.3

Reproduced with `mapqual degrade-study` by `run.sh` (this file is written by `make_results.py`
from the files in `out/`; rerun `./run.sh` to regenerate it).

## Set-up

| | this run | thesis |
|---|---|---|
| cuboids | {n_cuboids} ({', '.join(f'{k}: {v}' for k, v in sorted(cub.get('sampled', {}).items()))}) | 1500 |
| worlds | {len(worlds)} ({', '.join(worlds)}), poisson-cluster, one per asset type \
| 12 (3 distributions × 4 assets) |
| iterations (states n = 0..I) | {params['iterations']} | 200 |
| models | {', '.join(params['models'])} | the same six |
| p̂ / d_r | {params['occ_thresholds']} / {params['reg_dists']} m | 0.8 / 0.05 m (bold values of §4.3.2) |
| n̂ ("good" when n ≤ n̂) | {summary['provenance'].get('analysis', {}).get('n_hat', '?')} | 20 % |

Cuboids come from the reference grids of the worlds cropped 1 m inside the walls and
above the ground voxel layer (cuboid tiling from z = 0.1 m), so they hold asset surfaces only.

## Table 4.5 side by side (ours / thesis, all world types)

Sensitivity rule of `degrade-study` (decided on the median curves): {rule_line}
The thesis judged its curves by eye (flat / gentle slope / large variation).

{md_table(["metric"] + [MODEL_LABEL[d] for d in MODELS], rows)}

**{same} of {n_cells} cells equal** the thesis'; of the {decided} cells the thesis decided
(X or -), **{decided_same} agree**. Contradictions (thesis sure, ours the opposite):
{len(contradictions)}{(': ' + '; '.join(contradictions)) if contradictions else ''}.

Cells that differ: {'; '.join(diffs) if diffs else 'none'}.

### Per world type (ours)

{(chr(10) * 2).join(per_world) if per_world else '(one world type only)'}

## World dependence (thesis Fig. 4.2 bottom: ACC and AHD under N_occ)

The thesis observes wider 10–90 % bands in TREES worlds. Mean band width over n here:

{md_table(["metric"] + worlds, band_rows)}

Widest band: ACC → {widest.get('acc')}, AHD → {widest.get('ahd')}.

## Precision–recall (thesis Fig. 4.3; no numbers in the thesis text)

Best F1 over the {summary['provenance'].get('analysis', {}).get('thresholds', 10)} thresholds θ̂ \
per metric and model, all worlds: F1 (precision/recall).

{md_table(["metric"] + [MODEL_LABEL[d] for d in MODELS], f1_rows)}

## Figures

{(chr(10) * 2).join(figures) if figures else '(no figure found)'}

## What was reproduced, what was not

- Reproduced at reduced scale ({n_cuboids} cuboids instead of 1500, {params['iterations']}
  iterations instead of 200): the study design (shared permutation per cuboid, six models,
  every metric at every state including n = 0), the curves, precision–recall and the
  sensitivity table.
- The thesis classified its curves by eye; `degrade-study` applies a fixed numeric rule,
  so '?' cells in particular can come out as X or - (differences above).
- Not reproduced: the 3 spatial distributions (one here), the p̂ = 0.7 and d_r = 0.1/0.15
  variants, Table 4.6/Fig. 4.4–4.5 (metrics on experimental maps, not part of this study).
- Thesis scale: `SAMPLES=1500 ITERATIONS=200 WORLD_SIZE=60 WORLD_COUNT=50 ./run.sh` (hours here).

## Cost

{timing_section(out)}

## Commands

{commands_section(out)}
"""
    (HERE / "RESULTS.md").write_text(text)
    print(f"wrote {HERE / 'RESULTS.md'}: {same}/{n_cells} cells equal to thesis Table 4.5")
    return 0


if __name__ == "__main__":
    sys.exit(main())
