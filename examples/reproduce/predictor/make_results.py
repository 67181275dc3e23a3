#!/usr/bin/env python3
"""Write predictor/RESULTS.md from out/ (mapqual train-predictor) beside thesis §5.3.4.

R², importances and correlations are read from the train-predictor outputs; the thesis'
numbers and claims are the constants below, transcribed from the thesis text (Fig. 5.4-5.6
are bar charts without printed values: only the claims of the text are compared).
"""

from __future__ import annotations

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

FEATURES = ["n_obs", "r_min", "n_omega", "sigma_theta"]
LABEL = {"n_obs": "n_obs", "r_min": "r_min", "n_omega": "n_Ω", "sigma_theta": "σ_θ"}
# Thesis §5.3.4 "Model evaluation": U_occ model, z = 0 layer, 90/10 split.
THESIS_R2_OCC = {"train": 0.92, "test": 0.42}
THESIS_DATASET = {"occ": 6819, "empty": 39620}  # D_occ, D_empty examples (z = 0 layer)


def r2_rows(folder: Path) -> list[dict]:
    return read_csv(folder / "r2.csv")


def importances(folder: Path) -> dict:
    """{(group, set): {feature: mean}}."""
    out: dict = {}
    for r in read_csv(folder / "importance.csv"):
        out.setdefault((r["group"], r["set"]), {})[r["feature"]] = num(r["importance_mean"])
    return out


def spearman(folder: Path) -> dict:
    """{(group, set): {(f1, f2): rho}}."""
    out: dict = {}
    for r in read_csv(folder / "spearman.csv"):
        for f in FEATURES:
            if f in r:
                out.setdefault((r["group"], r["set"]), {})[(r["feature"], f)] = num(r[f])
    return out


def ranking(imp: dict) -> str:
    return " > ".join(f"{LABEL[f]} {imp[f]:.2f}" for f in sorted(imp, key=imp.get, reverse=True))


def holds(flag: bool) -> str:
    return "holds here" if flag else "does **not** hold here"


def main() -> int:
    out = HERE / "out"
    runs_out = HERE.parent / "runs" / "out"
    wp, world, alls = out / "waypoints", out / "waypoints_world", out / "all"

    def r2_table(folder: Path, thesis: bool) -> str:
        rows = []
        for r in r2_rows(folder):
            t = (
                f"{THESIS_R2_OCC['train']:.2f} / {THESIS_R2_OCC['test']:.2f}"
                if r["set"] == "occ" and r["group"] == "all"
                else "—"
            )
            rows.append(
                [
                    r["group"],
                    r["set"],
                    r["target"],
                    r["n_train"],
                    r["n_test"],
                    fmt(r["r2_train"]),
                    fmt(r["r2_test"]),
                ]
                + ([t] if thesis else [])
            )
        return md_table(
            ["group", "set", "target", "train", "test", "R² train", "R² test"]
            + (["thesis R² train / test"] if thesis else []),
            rows,
        )

    # --- Fig. 5.4 claim: better generalisation in RECT than TREES, in both sets
    r2w = {(r["group"], r["set"]): (num(r["r2_train"]), num(r["r2_test"])) for r in r2_rows(world)}
    claims = []
    for st in ("occ", "empty"):
        if ("rect", st) in r2w and ("trees", st) in r2w:
            ok = r2w[("rect", st)][1] > r2w[("trees", st)][1]
            claims.append(
                f"- Fig. 5.4, U_{st}: \"generalises better in RECT than in TREES\" — test R² RECT "
                f"{r2w[('rect', st)][1]:.2f} vs TREES {r2w[('trees', st)][1]:.2f}: {holds(ok)}."
            )
    # --- Fig. 5.5 claims
    imp = importances(world)
    if ("rect", "occ") in imp:
        top = max(imp[("rect", "occ")], key=imp[("rect", "occ")].get)
        claims.append(
            "- Fig. 5.5, U_occ RECT: \"n_obs is by far the most important\" — "
            f"most important here: {LABEL[top]}: {holds(top == 'n_obs')}."
        )
    if ("trees", "occ") in imp:
        v = imp[("trees", "occ")]
        spread = min(v.values()) / max(v.values()) if max(v.values()) > 0 else 0.0
        claims.append(
            f"- Fig. 5.5, U_occ TREES: \"all viewpoint statistics are important\" — here {ranking(v)}; "
            f"least/most important ratio {spread:.2f} (1 = all equal)."
        )
    for w in ("rect", "trees"):
        if (w, "empty") in imp:
            top = max(imp[(w, "empty")], key=imp[(w, "empty")].get)
            claims.append(
                f"- Fig. 5.5, U_empty {w.upper()}: \"r_min remains the most important\" — "
                f"most important here: {LABEL[top]}: {holds(top == 'r_min')}."
            )
    # --- Fig. 5.6 claim: n_Ω and σ_θ positively correlated with n_obs, r_min negatively with the others
    sp = spearman(wp)
    for st in ("occ", "empty"):
        m = sp.get(("all", st))
        if not m:
            continue
        pos = m[("n_omega", "n_obs")] > 0 and m[("sigma_theta", "n_obs")] > 0
        neg = all(m[("r_min", f)] < 0 for f in ("n_obs", "n_omega", "sigma_theta"))
        r_min_rho = ", ".join(f"{m[('r_min', f)]:.2f}" for f in ("n_obs", "n_omega", "sigma_theta"))
        claims.append(
            f"- Fig. 5.6, U_{st}: \"n_Ω and σ_θ positively correlated with n_obs, "
            "r_min negatively with the others\" — "
            f"ρ(n_Ω, n_obs) {m[('n_omega', 'n_obs')]:.2f}, ρ(σ_θ, n_obs) {m[('sigma_theta', 'n_obs')]:.2f}, "
            f"ρ(r_min, n_obs / n_Ω / σ_θ) {r_min_rho}: {holds(pos and neg)}."
        )

    imp_rows = []
    for folder in (wp, world, alls):
        for (g, st), v in sorted(importances(folder).items()):
            imp_rows.append([folder.name, g, st, ranking(v)])

    figures = []
    for src, name, caption in [
        (world / "r2.png", "fig_r2_by_world.png", "R² train/test per world type (cf. thesis Fig. 5.4)"),
        (
            world / "importance.png",
            "fig_importance_by_world.png",
            "permutation importance on the test sets (cf. thesis Fig. 5.5)",
        ),
        (
            wp / "spearman.png",
            "fig_spearman.png",
            "Spearman correlation of the statistics (cf. thesis Fig. 5.6)",
        ),
        (
            wp / "confusion.png",
            "fig_confusion.png",
            "10-class confusion matrix on the test set (cf. thesis Fig. 5.7)",
        ),
    ]:
        got = copy_figure(src, HERE / name)
        if got:
            figures.append(f"![{caption}]({got})\n\n*{caption}*")

    # --- beyond the thesis: the same models tested on held-out places / runs
    split_rows = []
    for folder, label in (
        (wp, "random 10 % of the cuboids (thesis)"),
        (out / "waypoints_block", "5 m squares of the plane, held out in every run (`--split block`)"),
        (out / "waypoints_experiment", "whole runs, 25 % of them (`--split experiment`)"),
    ):
        if (folder / "r2.csv").is_file():
            for r in r2_rows(folder):
                split_rows.append(
                    [label, r["set"], r["n_train"], r["n_test"], fmt(r["r2_train"]), fmt(r["r2_test"])]
                )
    split_table = (
        md_table(["test part", "set", "train", "test", "R² train", "R² test"], split_rows)
        if split_rows
        else "(not run)"
    )
    r2_test = {}
    for folder in (wp, out / "waypoints_block", out / "waypoints_experiment"):
        if (folder / "r2.csv").is_file():
            r2_test.update({(folder.name, r["set"]): num(r["r2_test"]) for r in r2_rows(folder)})
    split_note = ""
    if all((f, "occ") in r2_test for f in ("waypoints", "waypoints_block", "waypoints_experiment")):
        a, b, c = (r2_test[(f, "occ")] for f in ("waypoints", "waypoints_block", "waypoints_experiment"))
        split_note = (
            f"U_occ test R²: random {a:.2f}, held-out squares {b:.2f}, held-out runs {c:.2f}. "
            + (
                "Unseen places score lower than the random split: part of its R² is near-duplicates "
                "(one split each; test R² on a few hundred cuboids varies with `--seed`). "
                if b < a
                else "Unseen places score no lower than the random split here (one split each). "
            )
            + (
                "Held-out runs score no lower: their tour's other noise levels stay in training."
                if c >= a
                else "Held-out runs score lower than the random split."
            )
        )

    occ_wp = next((r for r in r2_rows(wp) if r["set"] == "occ"), None)
    headline = (
        (
            f"U_occ R² train {fmt(occ_wp['r2_train'])} / test {fmt(occ_wp['r2_test'])} here vs "
            f"{THESIS_R2_OCC['train']:.2f} / {THESIS_R2_OCC['test']:.2f} in the thesis"
        )
        if occ_wp
        else "no U_occ model"
    )
    smallest = min(r2_rows(world), key=lambda r: num(r["n_test"]), default=None)
    small_note = (
        (
            f"The smallest test set here is {smallest['group']} U_{smallest['set']} "
            f"with {smallest['n_test']} cuboids (test R² {fmt(smallest['r2_test'])})."
        )
        if smallest
        else ""
    )
    report = read_json(wp / "report.json")
    hp = report["reports"][0].get("hyperparameters", {}) if report.get("reports") else {}

    cfg = read_json(runs_out / "config.json")
    n_wp_runs = sum(
        1
        for ln in (runs_out / "pairs_waypoints.txt").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    )
    runs_txt = (
        f"WAYPOINTS in {' and '.join(t.upper() for t in cfg['assets'].split())} "
        f"({len(cfg['world_seeds'].split())} world(s) each, {cfg['world_size']:g} m) "
        f"× noise {'/'.join(cfg['noise_levels'].split())}: {n_wp_runs} runs; "
        "`out/all` adds RANDOM, FRONT, LAT"
    )
    text = f"""# Predicting map quality from viewpoint statistics — thesis Fig. 5.4–5.7

Reproduced with `mapqual train-predictor` by `run.sh` on the simulated runs of
`../runs/make_runs.sh` (this file is written by `make_results.py` from the files in `out/`).

**Headline: {headline}.**

## Set-up

| | this run | thesis |
|---|---|---|
| runs | {runs_txt} | 18 WAYPOINTS runs |
| cuboids | the layer at the lidar's height (min corner z = 0.1 m, lidar at 0.6 m) \
| the z = 0 layer: D_occ {THESIS_DATASET['occ']}, D_empty {THESIS_DATASET['empty']} examples |
| model | random forest {', '.join(f'{k}={v}' for k, v in hp.items())} \
| n_estimators=200, max_depth=None, max_features=3, min_samples_leaf=1, min_samples_split=2 |
| split | 90/10 random, min–max normalisation fitted on the training set | the same |

## R² (thesis §5.3.4 and Fig. 5.4)

WAYPOINTS runs, one model per set:

{r2_table(wp, True)}

WAYPOINTS runs, one model per world type (Fig. 5.4):

{r2_table(world, False)}

All runs (WAYPOINTS + RANDOM + FRONT + LAT):

{r2_table(alls, True)}

### Beyond the thesis: how much of the test R² is near-duplicates

The WAYPOINTS models of the first table, trained and tested again with the test part held
out by place or by run instead of at random (`train-predictor --split`). The three noise
levels of a tour map the same cuboids, and neighbouring cuboids share viewpoints: a random
split tests on near-copies of training examples; held-out squares are places no run showed
the forest; a held-out run still has its tour's other noise levels in training.

{split_table}

{split_note}

## Permutation importance on the test sets (Fig. 5.5), mean over repeats

{md_table(["runs", "group", "set", "ranking (importance)"], imp_rows)}

## The thesis' claims, checked on these numbers

{chr(10).join(claims)}

## Figures

{(chr(10) * 2).join(figures) if figures else '(no figure found)'}

## What was reproduced, what was not

- Reproduced: the learning set-up of §5.3.4 (features, targets, layer, split, normalisation,
  hyper-parameters, R², permutation importance, Spearman matrix, confusion matrix) on far
  fewer examples (see the train/test counts) from smaller worlds.
- Test R² on a few hundred cuboids varies strongly with the split (`--seed`); a single
  split is shown, as in the thesis. {small_note}
- The three noise levels of one WAYPOINTS tour map the same cuboids from the same
  viewpoints, so near-duplicate examples fall on both sides of the random 90/10 split and
  the test R² is optimistic; the thesis' 18 runs (6 tours × 3 noise levels) share this design
  (the table "how much of the test R² is near-duplicates" measures it).
- Not reproduced: the thesis' grid search (its best parameters are used directly).

## Cost

This experiment's own commands (the shared runs are timed in ../indicators/RESULTS.md):

{timing_section(out)}

## Commands

{commands_section(out)}
"""
    (HERE / "RESULTS.md").write_text(text)
    print(f"wrote {HERE / 'RESULTS.md'}: {headline}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
