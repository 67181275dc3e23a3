"""The next-best-view policies (thesis §6.2–6.3): one class per policy, registered in
`POLICIES` (name → instance, in the order the tables list them).

`mapqual.core.nbv.planner.NBVPlanner.plan` asks the policy of its config three things at
every decision:

* ``goals``: which cells are goals: ``"candidate"`` (the reachable free cells within
  ``search_range`` with all 8 neighbours free, inside the margin) or ``"frontier"`` (the
  reachable frontier cells inside the margin). No goal of the policy's kind: the planner
  picks a random candidate instead;
* `Policy.score`: the gain ``E[I]`` of each candidate, from the cuboids it is predicted to
  see (`Visible`: current and predicted statistics) — asked only when ``needs_stats``;
* `Policy.choose`: the index of the goal among the candidates, whether it was a random
  choice, and the reason recorded with the decision (`Decision`: gains, utilities
  ``E[I] − α·cost``, path costs, distances, the seeded generator).

A policy also says whether it needs a trained quality predictor (``needs_predictor``:
``--model``), the map's occupied cuboids (``needs_occupied``), the sectors swept by the
move in the predicted ``n_Ω`` (``swept_sectors``) and whether compare-policies sweeps α for
it (``sweeps_alpha``).

Adding a policy: one class here with `register`, subclassing `BasePolicy` (a baseline:
write ``choose``), `GainPolicy` (argmax utility with the 5 % rule: write ``score``) or
`StatisticPolicy` (the surprisal of one statistic: set ``stat``). The planner, the
``--policy``/``--policies`` checks and texts, and compare-policies' α sweep read `POLICIES`.

numpy is imported inside the methods: the CLI reads `POLICIES` for its option texts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from mapqual.core.base.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from mapqual.core.stats.grid import StatsGrid

S0_FLOOR = 1e-3  # s0 of unobserved (and zero-valued) n_obs, n_Omega, sigma_theta (reference code's clamp)
UNIFORM_TOLERANCE = 0.05
GAIN_STATISTICS = ("n_obs", "r_min", "n_omega", "sigma_theta")


def surprisal_gain(
    stat: str, s0: np.ndarray, s_hat: np.ndarray, observed: np.ndarray, sensor_range: float
) -> np.ndarray:
    """Eq. 6.1 per cuboid: ``log ŝ − log s₀`` where ŝ > s₀ (``|log ŝ − log s₀|`` where ŝ < s₀ for r_min).

    Unobserved cuboids use ``s₀ = 1e−3`` (``n_obs, n_omega, sigma_theta``, also the floor of
    any zero value) or ``s₀ = sensor_range`` (``r_min``).
    """
    import numpy as np

    s0 = np.asarray(s0, dtype=np.float64)
    s_hat = np.asarray(s_hat, dtype=np.float64)
    observed = np.asarray(observed, dtype=bool)
    if stat == "r_min":
        base = np.where(observed, s0, float(sensor_range))
        sh = np.maximum(s_hat, S0_FLOOR)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.abs(np.log(sh) - np.log(base))
        return np.where(sh < base, g, 0.0)
    if stat not in ("n_obs", "n_omega", "sigma_theta"):
        raise ConfigError(f"no surprisal gain for statistic {stat!r}")
    base = np.maximum(np.where(observed, s0, S0_FLOOR), S0_FLOOR)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.log(np.maximum(s_hat, S0_FLOOR)) - np.log(base)
    return np.where(s_hat > base, g, 0.0)


# ------------------------------------------------------------------------- what a policy sees
@dataclass
class Visible:
    """The cuboids candidate ``k`` is predicted to see (non-empty): global cells ``target``
    (M, 3), their flat index in ``G`` (``flat``, valid where inside), ``observed`` (inside G
    and ``n_obs > 0``) and ``pred``, the statistics after one more view from the candidate
    (`mapqual.core.stats.grid.predicted_statistics`)."""

    k: int
    target: np.ndarray
    flat: np.ndarray
    observed: np.ndarray
    pred: dict


@dataclass
class ScoreContext:
    """The statistics around the robot at one decision: ``G`` (reframed, with the expected
    observations of earlier steps), the sensor range, the flat mask of cuboids holding an
    occupied map voxel (``needs_occupied``) and the quality model (``needs_predictor``)."""

    G: StatsGrid
    sensor_range: float
    occupied: np.ndarray | None = None
    model: Any = None
    model_group: str | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    def current(self, stat: str) -> np.ndarray:
        """The current value of statistic ``stat`` of every cuboid of ``G`` (flat)."""
        if stat not in self._cache:
            import numpy as np

            from mapqual.core.stats.grid import RECORD

            rec = self.G.acc.reshape(-1, RECORD)
            self._cache[stat] = {
                "n_obs": lambda: rec[:, 0],
                "r_min": lambda: rec[:, 1],
                "n_omega": lambda: self.G.n_omega.reshape(-1).astype(np.float64),
                "sigma_theta": lambda: self.G.sigma_theta.reshape(-1),
            }[stat]()
        return self._cache[stat]


@dataclass
class Decision:
    """The candidates of one decision: ``gain`` and ``utility`` (NaN when the policy has no
    gain), ``path_cost`` (BFS), ``distance`` (Euclidean, from the robot) and the generator."""

    gain: np.ndarray
    utility: np.ndarray
    path_cost: np.ndarray
    distance: np.ndarray
    rng: np.random.Generator

    def __len__(self) -> int:
        return len(self.path_cost)

    def random(self, reason: str = "random") -> tuple[int, bool, str]:
        return int(self.rng.integers(len(self))), True, reason


class Policy(Protocol):
    """What `NBVPlanner.plan` needs of a policy (see the module docstring)."""

    name: ClassVar[str]
    goals: ClassVar[str]  # "candidate" or "frontier"
    needs_stats: ClassVar[bool]
    needs_predictor: ClassVar[bool]
    needs_occupied: ClassVar[bool]
    swept_sectors: ClassVar[bool]
    sweeps_alpha: ClassVar[bool]

    def score(self, visible: list[Visible], n_candidates: int, ctx: ScoreContext) -> np.ndarray:
        """Gain ``E[I]`` per candidate (0 for a candidate that sees nothing)."""
        ...

    def choose(self, decision: Decision) -> tuple[int, bool, str]:
        """(index of the goal, random choice?, reason)."""
        ...


POLICIES: dict[str, Policy] = {}


def register(cls):
    """Class decorator: add an instance of the policy ``cls`` to `POLICIES`."""
    if cls.name in POLICIES:
        raise ConfigError(f"policy {cls.name!r} registered twice")
    POLICIES[cls.name] = cls()
    return cls


class BasePolicy:
    """Defaults: candidate goals, no statistics, no predictor."""

    name: ClassVar[str]
    goals = "candidate"
    needs_stats = needs_predictor = needs_occupied = swept_sectors = sweeps_alpha = False

    def score(self, visible, n_candidates, ctx):  # pragma: no cover - only for needs_stats policies
        raise NotImplementedError(f"policy {self.name!r} has no gain")


class GainPolicy(BasePolicy):
    """Eq. 6.3–6.4: the argmax of ``E[I] − α·cost``, or a random candidate when every gain
    lies within 5 % of the largest (``max − min ≤ 0.05·max``, all-zero included)."""

    needs_stats = True

    def choose(self, decision: Decision) -> tuple[int, bool, str]:
        import numpy as np

        gmax, gmin = float(np.max(decision.gain)), float(np.min(decision.gain))
        if gmax - gmin <= UNIFORM_TOLERANCE * abs(gmax):
            return decision.random("gains within 5 %: random")
        return int(np.argmax(decision.utility)), False, "argmax utility"


class StatisticPolicy(GainPolicy):
    """Gain = mean over the visible cuboids of the surprisal (eq. 6.1–6.2) of one statistic."""

    stat: ClassVar[str]
    sweeps_alpha = True

    def score(self, visible: list[Visible], n_candidates: int, ctx: ScoreContext) -> np.ndarray:
        import numpy as np

        gains = np.zeros(n_candidates)
        now = ctx.current(self.stat)
        for v in visible:
            s0 = now[v.flat]
            gains[v.k] = float(
                np.mean(surprisal_gain(self.stat, s0, v.pred[self.stat], v.observed, ctx.sensor_range))
            )
        return gains


@register
class NObsPolicy(StatisticPolicy):
    name, stat = "nobs", "n_obs"


@register
class RMinPolicy(StatisticPolicy):
    name, stat = "rmin", "r_min"


@register
class NOmegaPolicy(StatisticPolicy):
    name, stat = "nomega", "n_omega"
    swept_sectors = True  # the move R → T sweeps sectors too (shorter arc)


@register
class SigmaPolicy(StatisticPolicy):
    name, stat = "sigma", "sigma_theta"


@register
class QualityPolicy(GainPolicy):
    """Gain = mean over the visible cuboids of (normalised quality now − predicted after the
    view), from a trained `QualityPredictor` bundle on its features; an unobserved cuboid
    counts as the worst quality 1; a cuboid uses the ``occ`` model when the current map holds
    an occupied voxel in it, else ``empty``."""

    name = "quality"
    needs_predictor = needs_occupied = swept_sectors = True

    def score(self, visible: list[Visible], n_candidates: int, ctx: ScoreContext) -> np.ndarray:
        import numpy as np

        gains = np.zeros(n_candidates)
        if not visible:
            return gains
        G = ctx.G
        owner = np.concatenate([np.full(len(v.flat), v.k) for v in visible])
        flat = np.concatenate([v.flat for v in visible])
        observed = np.concatenate([v.observed for v in visible])
        z = np.concatenate([G.min_corner(v.target)[:, 2] for v in visible])
        feats_new = {f: np.concatenate([v.pred[f] for v in visible]) for f in GAIN_STATISTICS}
        feats_new["z"] = z
        feats_now = {f: ctx.current(f)[flat] for f in GAIN_STATISTICS}
        feats_now["z"] = z
        is_occ = ctx.occupied[flat] if ctx.occupied is not None else np.zeros(len(flat), bool)
        delta = np.zeros(len(flat))
        for set_name, sel in (("occ", is_occ), ("empty", ~is_occ)):
            if not sel.any():
                continue
            model = ctx.model.predictor(ctx.model_group, set_name)
            try:
                X1 = np.column_stack([feats_new[f][sel] for f in model.features])
                X0 = np.column_stack([feats_now[f][sel] for f in model.features])
            except KeyError as err:
                raise ConfigError(
                    f"the quality model uses feature {err.args[0]!r}; the planner knows {sorted(feats_new)}"
                ) from None
            q0 = np.ones(int(sel.sum()))  # unobserved: the worst normalised quality
            obs = observed[sel]
            if obs.any():
                q0[obs] = model.predict_normalized(X0[obs])
            delta[sel] = q0 - model.predict_normalized(X1)
        sums = np.bincount(owner, weights=delta, minlength=n_candidates)
        counts = np.bincount(owner, minlength=n_candidates)
        ks = np.unique(owner)
        gains[ks] = sums[ks] / counts[ks]
        return gains


@register
class RandomFrontierPolicy(BasePolicy):
    """Baseline: a uniformly random reachable frontier cell."""

    name, goals = "random-frontier", "frontier"

    def choose(self, decision: Decision) -> tuple[int, bool, str]:
        return decision.random()


@register
class ClosestFrontierPolicy(BasePolicy):
    """Baseline: the frontier cell of smallest path cost; ties by Euclidean distance, then cell order."""

    name, goals = "closest-frontier", "frontier"

    def choose(self, decision: Decision) -> tuple[int, bool, str]:
        import numpy as np

        order = np.lexsort((np.arange(len(decision)), decision.distance, decision.path_cost))
        return int(order[0]), False, "closest by path cost"


@register
class RandomFreePolicy(BasePolicy):
    """Baseline: a uniformly random candidate (reachable free cell within the search range)."""

    name = "random-free"

    def choose(self, decision: Decision) -> tuple[int, bool, str]:
        return decision.random()


STAT_POLICIES = {n: p.stat for n, p in POLICIES.items() if isinstance(p, StatisticPolicy)}  # name → statistic
ALPHA_POLICIES = tuple(
    n for n, p in POLICIES.items() if p.sweeps_alpha
)  # compare-policies sweeps α for these
BASELINES = tuple(n for n, p in POLICIES.items() if not p.needs_stats)
