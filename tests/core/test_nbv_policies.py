"""The NBV policy registry: the policies the planner knows, their declared needs, and a new
policy class is all the planner needs (no string switch to extend)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.nbv.grids import FREE, GroundGrid
from mapqual.core.nbv.planner import NBVPlanner, PlannerConfig
from mapqual.core.nbv.policies import (
    ALPHA_POLICIES,
    BASELINES,
    POLICIES,
    STAT_POLICIES,
    Decision,
    Policy,
)
from mapqual.core.nbv.visibility import SensorGeometry
from mapqual.core.stats.grid import StatsGrid, add_observation


def _scene():
    """A 12 x 8 m open field (every ground cell free), the map otherwise unknown."""
    s = np.full((12, 8), FREE, np.uint8)
    ground = GroundGrid(1.0, np.zeros(2, np.int64), s, np.ones(s.shape, np.float32))
    grid = VoxelGrid(
        np.full((120, 80, 40), np.nan, np.float32),
        0.1,
        np.array([KEY_OFFSET] * 2 + [KEY_OFFSET - 2]),
        kind="logodds",
    )
    stats = StatsGrid.empty(1.0, (0, 0, 0), (12, 8, 3))
    cfg = PlannerConfig(
        bbox=(0, 0, 0, 12, 8, 3),
        search_range=4.0,
        sensor=SensorGeometry(sensor_range=4.0, vfov=(-30.0, 30.0), mount_height=0.6),
    )
    return ground, grid, stats, cfg


def test_registry_lists_the_thesis_policies_in_table_order():
    assert list(POLICIES) == [
        "nobs",
        "rmin",
        "nomega",
        "sigma",
        "quality",
        "random-frontier",
        "closest-frontier",
        "random-free",
    ]
    assert STAT_POLICIES == {"nobs": "n_obs", "rmin": "r_min", "nomega": "n_omega", "sigma": "sigma_theta"}
    assert ALPHA_POLICIES == ("nobs", "rmin", "nomega", "sigma")
    assert BASELINES == ("random-frontier", "closest-frontier", "random-free")
    needs = {n: (p.goals, p.needs_stats, p.needs_predictor, p.swept_sectors) for n, p in POLICIES.items()}
    assert needs["quality"] == ("candidate", True, True, True)
    assert needs["nomega"] == ("candidate", True, False, True)
    assert needs["closest-frontier"] == ("frontier", False, False, False)
    assert needs["random-free"] == ("candidate", False, False, False)
    for p in POLICIES.values():
        assert isinstance(p.name, str) and callable(p.choose) and callable(p.score)


def test_cli_policy_help_comes_from_the_registry():
    from mapqual_cli.commands.nbv import POLICY_HELP

    assert POLICY_HELP == " | ".join(POLICIES) + "."


class _FarthestFree:
    """A made-up baseline: the candidate of largest path cost (first on ties)."""

    name: ClassVar[str] = "farthest-free"
    goals = "candidate"
    needs_stats = needs_predictor = needs_occupied = swept_sectors = sweeps_alpha = False

    def score(self, visible, n_candidates, ctx):  # pragma: no cover - no statistics
        raise AssertionError

    def choose(self, decision: Decision):
        return int(np.argmax(decision.path_cost)), False, "farthest"


class _CountVisible(_FarthestFree):
    """A made-up gain policy: gain = how many cuboids the candidate sees; argmax utility."""

    name: ClassVar[str] = "count-visible"
    needs_stats = True

    def score(self, visible, n_candidates, ctx):
        gains = np.zeros(n_candidates)
        for v in visible:
            gains[v.k] = len(v.target)
        return gains

    def choose(self, decision: Decision):
        return int(np.argmax(decision.utility)), False, "most visible"


@pytest.mark.parametrize("cls", [_FarthestFree, _CountVisible])
def test_a_new_policy_class_is_enough(monkeypatch, cls):
    policy: Policy = cls()
    monkeypatch.setitem(POLICIES, cls.name, policy)
    ground, grid, stats, cfg = _scene()
    add_observation(stats, np.argwhere(np.ones(stats.shape, bool))[::3], np.array([2.0, 2.0, 0.6]))
    cfg.policy = cls.name
    st = NBVPlanner(cfg).plan(grid, stats, (6.5, 4.5, 0.0), ground=ground).steps[0]
    c = st.candidates
    if cls is _FarthestFree:
        assert st.reason == "farthest" and np.all(np.isnan(c["gain"]))
        assert st.path_cost == c["path_cost"].max() and c["chosen"][np.argmax(c["path_cost"])]
    else:
        np.testing.assert_array_equal(c["gain"], c["n_visible"])  # the score reached the table
        assert st.reason == "most visible" and st.n_visible == c["n_visible"].max() > 0


def test_unknown_policy_and_missing_model_messages():
    with pytest.raises(
        ConfigError, match="expected one of nobs, rmin, nomega, sigma, quality, random-frontier"
    ):
        PlannerConfig(policy="bogus").check()
    with pytest.raises(ConfigError, match="--policy quality needs --model"):
        NBVPlanner(PlannerConfig(policy="quality"))


def test_decision_random_is_the_seeded_draw():
    d = Decision(np.zeros(5), np.zeros(5), np.arange(5.0), np.arange(5.0), np.random.default_rng(4))
    assert d.random() == (int(np.random.default_rng(4).integers(5)), True, "random")
