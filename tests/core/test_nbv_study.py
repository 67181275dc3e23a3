"""Policy-comparison summaries (`core.nbv_study`): Q against discovered, hand-computed cases."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from mapqual.core.nbv.study import D_GRID, _auc, policy_summary, reached_curve, resample_curve, run_rows


def _at(curve, d):
    return curve[int(round(d * 100))]


def test_resample_curve_takes_the_first_stop_that_reached_each_ratio():
    c = resample_curve([0.1, 0.5], [0.2, 0.6])
    assert np.isnan(_at(c, 0.05))  # below the first stop: the plotted curve says nothing
    assert _at(c, 0.1) == 0.2 and _at(c, 0.11) == 0.6 and _at(c, 0.5) == 0.6
    assert np.isnan(_at(c, 0.51))  # never reached
    r = reached_curve(c)
    assert _at(r, 0.0) == 0.2 and _at(r, 0.05) == 0.2 and np.isnan(_at(r, 0.51))


def test_auc_holds_the_first_stop_and_counts_unreached_ratios_zero():
    # first stop already at 50 % discovered: its map had reached 30 %, Q 1 all the way to 80 %
    assert _auc(reached_curve(resample_curve([0.5, 0.8], [1.0, 1.0]))) == pytest.approx(1.0)
    # Q 0.6 on 0.30..0.50, nothing after 0.50: (0.6 * 0.20 + 0.01 * (0.6 + 0) / 2) / 0.4
    assert _auc(reached_curve(resample_curve([0.1, 0.5], [0.2, 0.6]))) == pytest.approx((0.12 + 0.003) / 0.4)
    # a run that stopped at 20 %: none of 0.3..0.7 reached
    assert _auc(reached_curve(resample_curve([0.1, 0.2], [0.5, 0.5]))) == 0.0
    assert math.isnan(_auc(reached_curve(resample_curve([0.1, 0.2], [np.nan, np.nan]))))
    # a Q only every other stop (--q-stride 2): the stops without Q are skipped
    c = reached_curve(resample_curve([0.2, 0.4, 0.6, 0.9], [0.5, np.nan, 0.7, np.nan]))
    assert _at(c, 0.4) == 0.7 and np.isnan(_at(c, 0.61))


def test_run_rows_and_policy_summary():
    tables, meta = {}, {}
    for tid, disc, q, pol in (
        ("a", [0.5, 0.8], [1.0, 1.0], "nobs"),
        ("b", [0.1, 0.5], [0.2, 0.6], "nobs"),
        ("c", [0.1, 0.2], [0.5, 0.5], "closest-frontier"),
    ):
        n = len(disc)
        tables[tid] = {
            "discovered": np.array(disc),
            "Q": np.array(q),
            "travelled": np.arange(n, dtype=float),
            "decision_seconds": np.full(n, 0.1),
        }
        meta[tid] = {
            "world": "w",
            "type": "trees",
            "policy": pol,
            "alpha": 0.5,
            "noise": 0,
            "run": 0,
            "goals": n - 1,
            "stop_reason": "max goals",
        }
    rows = {r["task"]: r for r in run_rows(SimpleNamespace(tables=tables, meta=meta))}
    assert rows["a"]["Q@30"] == 1.0 and rows["a"]["Q@70"] == 1.0 and rows["a"]["auc"] == pytest.approx(1.0)
    assert rows["b"]["Q@30"] == 0.6 and math.isnan(rows["b"]["Q@70"])
    assert rows["c"]["auc"] == 0.0 and math.isnan(rows["c"]["Q@30"])
    assert len(rows["a"]["curve"]) == len(D_GRID)
    nobs = next(
        r for r in policy_summary(list(rows.values())) if r["type"] == "all" and r["policy"] == "nobs"
    )
    assert nobs["runs"] == 2 and nobs["Q@30"] == pytest.approx(0.8)
    assert nobs["Q@70"] == 1.0  # run b never reached 70 %: left out of that mean
    assert nobs["auc"] == pytest.approx((1.0 + 0.3075) / 2)
