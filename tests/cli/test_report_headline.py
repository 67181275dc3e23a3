"""`mapqual report`'s first section, "What this shows", and its flags, on hand-made result folders.

Each folder is written here with the values that must (or must not) raise a flag: a
predictor with one test R² below 0.3 and one above, a metrics table whose Sinkhorn
iteration counts pass 1000 under POT (capped) and under ``--wd-solver converged`` (not
capped: that solver's only cap is its safety cap), a map with no voxel above p̂, two metric
folders over different U_occ cuboid sets, and a Markdown table with its provenance comment.
References: the counts and medians computed here with numpy from the tables written here.
"""

from __future__ import annotations

import json
import re
from html import unescape
from pathlib import Path

import numpy as np
import pytest

from mapqual_cli.main import main


def mapqual(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(["-q", *args])
    out = capsys.readouterr()
    return e.value.code, out.err


def _prov(command: str, **parameters) -> dict:
    return {
        "producer": "mapqual",
        "command": command,
        "created": "2000-01-01T00:00:00+00:00",
        "parameters": parameters,
    }


def _metrics(
    folder: Path, seed: int, solver: str, k: int = 60, drop: int = 0, summary: dict | None = None
) -> dict:
    from mapqual.formats.products.study_table import write_table_csv

    folder.mkdir(parents=True)
    g = np.random.default_rng(seed)
    ix, iy = np.divmod(np.arange(k), 8)
    sets = np.where(np.arange(k) % 2 == 0, "occ", "empty")
    sets[:drop] = "empty"  # a map evaluated on another reference: fewer U_occ cuboids
    table = {
        "ix": ix.astype(float),
        "iy": iy.astype(float),
        "iz": np.zeros(k),
        "set": sets,
        "observed": np.ones(k, bool),
        "ahd@0.8": g.uniform(0, 1.7, k),
        "l1": g.uniform(0, 500, k),
        "wd_occ": g.uniform(0, 50, k),
        "wd_occ_iter": np.where(np.arange(k) % 4 == 0, 1500, 300),
    }
    prov = _prov(f"mapqual eval-metrics --wd-solver {solver} -o {folder.name}", wd_solver=solver, cuboid=1.0)
    write_table_csv(table, folder / "cuboids.csv", {"provenance": prov})
    (folder / "summary.json").write_text(json.dumps({"provenance": prov, **(summary or {})}))
    return table


def _page(run: Path, tmp_path: Path, capsys) -> tuple[str, str]:
    out = tmp_path / "report.html"
    code, err = mapqual(["report", str(run), "-o", str(out)], capsys)
    assert code == 0, err
    text = out.read_text(encoding="utf-8")
    head = re.search(r'<section class="card headline" id="headline">(.*?)</section>', text, re.S).group(1)
    return text, unescape(re.sub(r"<[^>]+>", "", head))


def _flags(text: str) -> list[str]:
    return [unescape(f) for f in re.findall(r'<div class="flag">(.*?)</div>', text, re.S)]


def test_capped_sinkhorn_solves_flagged_only_under_pot(tmp_path, capsys):
    run = tmp_path / "run"
    pot = _metrics(run / "pot", 1, "pot")
    _metrics(run / "converged", 1, "converged")  # the same iteration counts
    text, head = _page(run, tmp_path, capsys)
    occ = pot["set"] == "occ"
    capped = int((occ & (pot["wd_occ_iter"] >= 1000)).sum())
    assert capped > 0
    flags = [f for f in _flags(text) if "Sinkhorn" in f]
    assert flags == [
        f"wd_occ: {capped:,} of {int(occ.sum()):,} observed U_occ Sinkhorn solves stopped unconverged "
        "at POT's 1000-iteration cap (as ot.sinkhorn2); --wd-solver converged solves them to the tolerance"
    ]
    # the converged run's facts count its own cap (never reached here), not POT's
    assert f"<td>wd_occ at the 1000-iteration cap</td><td class=\"num\">{capped:,}</td>" in text
    assert (
        "<td>wd_occ at the converged solver&#39;s 100,000-iteration safety cap</td><td class=\"num\">0</td>"
        in text
    )
    assert text.count("1000-iteration cap</td>") == 1
    # the medians of the headline are the tables' (observed U_occ; L1 on U_empty)
    med = np.median(pot["ahd@0.8"][occ])
    assert f"ahd@0.8 {med:.3g} m" in head and f"l1 {np.median(pot['l1'][~occ]):.3g}" in head


def test_low_r2_and_empty_threshold_flagged(tmp_path, capsys):
    run = tmp_path / "run"
    pred = run / "predictor"
    pred.mkdir(parents=True)
    (pred / "model.skops").write_bytes(b"")
    reports = [
        {
            "group": "all",
            "set": "occ",
            "target": "ahd@0.8",
            "n_train": 90,
            "n_test": 10,
            "r2_train": 0.9,
            "r2_test": 0.14,
        },
        {
            "group": "all",
            "set": "empty",
            "target": "l1",
            "n_train": 90,
            "n_test": 10,
            "r2_train": 0.95,
            "r2_test": 0.81,
        },
    ]
    prov = _prov("mapqual train-predictor -o predictor", split="block", test_size=0.1, repeats=3)
    (pred / "report.json").write_text(json.dumps({"provenance": prov, "reports": reports}))
    check = {"occ_threshold": 0.8, "voxels_above": 0, "max_probability": 0.7, "warning": True}
    _metrics(run / "metrics", 2, "pot", summary={"occ_threshold_check": [check]})
    text, head = _page(run, tmp_path, capsys)
    flags = _flags(text)
    assert [f for f in flags if "R²" in f] == [
        "low test R² 0.14 for ahd@0.8 on U_occ (below 0.3): the forest explains little of the quality there; "
        "its predictions are not to be relied on"
    ]
    assert "block split, 10 % held out, 3 repeats" in head and "l1 on U_empty 0.81 (train 0.95" in head
    assert any(
        f.startswith("no voxel of the map is above p̂ = 0.8 (highest occupancy probability 0.7)")
        for f in flags
    )
    assert "Nothing was flagged" not in text


def test_different_cuboid_sets_flagged(tmp_path, capsys):
    run = tmp_path / "run"
    a = _metrics(run / "a", 3, "pot")
    b = _metrics(run / "b", 4, "pot", drop=10)
    keys = lambda t: {(x, y) for x, y, s in zip(t["ix"], t["iy"], t["set"]) if s == "occ"}
    ka, kb = keys(a), keys(b)
    text, _ = _page(run, tmp_path, capsys)
    assert (
        f"a and b evaluate different U_occ cuboid sets ({len(ka):,} and {len(kb):,} cuboids, "
        f"{len(ka & kb):,} in common)" in " ".join(_flags(text))
    )
    # the same sets twice: no such flag
    run2 = tmp_path / "run2"
    _metrics(run2 / "a", 3, "pot")
    _metrics(run2 / "b", 5, "pot")
    text2, _ = _page(run2, tmp_path, capsys)
    assert "cuboid sets" not in " ".join(_flags(text2))


def test_markdown_tables_rendered_and_comments_read_not_shown(tmp_path, capsys):
    run = tmp_path / "run"
    folder = run / "indicators"
    folder.mkdir(parents=True)
    prov = _prov("mapqual test-indicators --alpha 0.05 -o indicators", alpha=0.05)
    ratios = {"n_obs": {"occ": {"ratio": 1.0, "significant": 2, "defined": 2}}}
    (folder / "report.json").write_text(json.dumps({"provenance": prov, "ratios": ratios}))
    (folder / "ratios.csv").write_text("statistic,set,ratio\nn_obs,occ,1.0\n")
    (folder / "ratios.md").write_text(
        "Ratio of experiments with p < 0.05\n\n| statistic | U_occ |\n|---|---|\n| n_obs | 1.00 (2/2) |\n\n"
        f"<!-- mapqual: {json.dumps(prov)} -->\n"
    )
    text, head = _page(run, tmp_path, capsys)
    assert "<!--" not in text and "mapqual: {" not in text
    assert "<p>Ratio of experiments with p &lt; 0.05</p>" in text  # markdown-it, escaped
    assert "<td>n_obs</td><td>1.00 (2/2)</td>" in re.sub(r">\s+<", "><", text)
    assert "<h3>ratios.csv</h3>" not in text  # the same numbers once, as ratios.md shows them
    assert "mapqual test-indicators --alpha 0.05 -o indicators" in text  # the comment, read as provenance
    assert "on U_occ significant in every experiment: n_obs" in head


def test_policy_comparison_and_degradation_study_summarised(tmp_path, capsys):
    run = tmp_path / "run"
    pol, deg = run / "policies", run / "degrade"
    pol.mkdir(parents=True)
    deg.mkdir()
    rows = [
        {"type": "trees", "policy": "nobs", "auc": 0.9},  # one world type: the "all" rows decide
        {"type": "all", "policy": "nobs", "auc": 0.25},
        {"type": "all", "policy": "closest-frontier", "auc": 0.31},
        {"type": "all", "policy": "random", "auc": 0.12},
    ]
    prov = _prov("mapqual compare-policies --world w -o policies")
    (pol / "study.json").write_text(json.dumps({"provenance": prov}))
    (pol / "summary.json").write_text(json.dumps({"runs": 3, "table": rows, "provenance": prov}))
    prov = _prov("mapqual degrade-study a.npz b.npz -o degrade")
    (deg / "study.json").write_text(json.dumps({"provenance": prov}))
    agree = {"equal": 30, "cells": 36, "differences": {"dkl/free": {"mapqual": "X", "thesis": "?"}}}
    summary = {"cuboids": {"sampled": {"a": 3, "b": 4}, "n": 10}, "thesis_table_4_5_agreement": agree}
    (deg / "summary.json").write_text(json.dumps({**summary, "provenance": prov}))
    text, head = _page(run, tmp_path, capsys)
    assert "nobs 0.25, closest-frontier 0.31, random 0.12; best: closest-frontier (3 runs)" in head
    assert "7 U_occ cuboids sampled over 2 world(s) (a: 3, b: 4)" in head
    assert "agrees with the thesis's Table 4.5 in 30 of 36 cells (dkl/free X (thesis ?))" in head
    assert "only 7 cuboids sampled" in " ".join(_flags(text))
