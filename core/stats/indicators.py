"""Viewpoint statistics as indicators of map quality: one-sided Mann–Whitney U tests (thesis §5.2.2).

Per experiment, per set (``occ`` = U_occ judged by AHD, ``empty`` = U_empty judged by L1;
both distances, lower is better) and per statistic ``s``, the cuboids are split at the
threshold ``s* = median(s)`` and the quality ``M`` of the two halves is compared with
``scipy.stats.mannwhitneyu`` (thesis §5.2.2, Table 5.1):

* ``n_obs``, ``n_omega``, ``sigma_theta``: H1 ``M[s >= s*] < M[s < s*]``;
* ``r_min``: H1 ``M[s < s*] < M[s >= s*]``.

A small p-value says the half expected to be better is significantly better. Across
experiments, `ratio_table` gives the share of experiments with ``p < alpha`` (thesis
Table 5.3: rows = statistics, columns = sets). A test is *undefined* (p = NaN) when one half
is empty (e.g. every cuboid has the median value); undefined tests are reported as such
and excluded from the ratio's denominator (the count of defined tests is reported beside it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mapqual.core.base.errors import StatsError

STATISTICS = ("n_obs", "r_min", "n_omega", "sigma_theta")
SETS = ("occ", "empty")
# statistic -> True when a LARGE value is expected to mean better quality
HIGHER_IS_BETTER = {"n_obs": True, "n_omega": True, "sigma_theta": True, "r_min": False}


@dataclass
class IndicatorTest:
    """One Mann–Whitney U test: statistic ``U`` of the 'expected better' half, p-value."""

    experiment: str
    set: str
    statistic: str
    threshold: float
    n_better: int  # size of the half expected to be better (s >= s*, or s < s* for r_min)
    n_worse: int
    median_quality_better: float
    median_quality_worse: float
    u_statistic: float
    p_value: float
    alternative: str  # human-readable H1

    @property
    def defined(self) -> bool:
        return bool(np.isfinite(self.p_value))

    def significant(self, alpha: float = 0.05) -> bool:
        return self.defined and self.p_value < alpha

    def as_dict(self) -> dict:
        return asdict(self)


def split_at_median(values: np.ndarray, statistic: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Boolean masks (expected-better, expected-worse) and the threshold s* = median."""
    if statistic not in HIGHER_IS_BETTER:
        raise StatsError(f"unknown viewpoint statistic {statistic!r}; expected one of {STATISTICS}")
    s = np.asarray(values, dtype=np.float64)
    threshold = float(np.median(s)) if s.size else float("nan")
    above = s >= threshold
    if HIGHER_IS_BETTER[statistic]:
        return above, ~above, threshold
    return ~above, above, threshold


def indicator_test(
    statistic_values: np.ndarray,
    quality: np.ndarray,
    statistic: str,
    set_name: str = "occ",
    experiment: str = "",
) -> IndicatorTest:
    """The one-sided test of thesis Table 5.1 for one statistic on one population of cuboids."""
    from scipy.stats import mannwhitneyu

    s = np.asarray(statistic_values, dtype=np.float64)
    m = np.asarray(quality, dtype=np.float64)
    if s.shape != m.shape or s.ndim != 1:
        raise StatsError(
            f"{experiment or 'experiment'}: statistic {statistic!r} and quality must be 1-D arrays of equal "
            f"length; got shapes {s.shape} and {m.shape}"
        )
    keep = np.isfinite(s) & np.isfinite(m)
    s, m = s[keep], m[keep]
    better, worse, threshold = split_at_median(s, statistic)
    mb, mw = m[better], m[worse]
    op = ">=" if HIGHER_IS_BETTER[statistic] else "<"
    alt = f"M[{statistic} {op} s*] < M[{statistic} {'<' if op == '>=' else '>='} s*]"
    if mb.size == 0 or mw.size == 0:
        u, p = float("nan"), float("nan")
    else:
        res = mannwhitneyu(mb, mw, alternative="less")
        u, p = float(res.statistic), float(res.pvalue)
    return IndicatorTest(
        experiment=experiment,
        set=set_name,
        statistic=statistic,
        threshold=threshold,
        n_better=int(mb.size),
        n_worse=int(mw.size),
        median_quality_better=float(np.median(mb)) if mb.size else float("nan"),
        median_quality_worse=float(np.median(mw)) if mw.size else float("nan"),
        u_statistic=u,
        p_value=p,
        alternative=alt,
    )


def experiment_tests(
    columns: dict[str, np.ndarray],
    experiment: str = "",
    statistics: tuple[str, ...] = STATISTICS,
    sets: tuple[str, ...] = SETS,
) -> list[IndicatorTest]:
    """All tests of one experiment from a joined table (columns ``set``, ``quality``, statistics)."""
    missing = [c for c in ("set", "quality", *statistics) if c not in columns]
    if missing:
        raise StatsError(f"{experiment or 'experiment'}: joined table lacks columns {missing}")
    set_col = np.asarray(columns["set"]).astype(str)
    out = []
    for set_name in sets:
        sel = set_col == set_name
        for stat in statistics:
            out.append(
                indicator_test(
                    np.asarray(columns[stat])[sel],
                    np.asarray(columns["quality"])[sel],
                    stat,
                    set_name,
                    experiment,
                )
            )
    return out


def ratio_table(
    tests: list[IndicatorTest],
    alpha: float = 0.05,
    statistics: tuple[str, ...] = STATISTICS,
    sets: tuple[str, ...] = SETS,
) -> dict[str, dict[str, dict]]:
    """Table 5.3: ``table[statistic][set] = {"ratio", "significant", "defined", "experiments"}``."""
    if not (0.0 < alpha < 1.0):
        raise StatsError(f"--alpha must lie in (0, 1); got {alpha!r}")
    table: dict[str, dict[str, dict]] = {}
    for stat in statistics:
        row = {}
        for set_name in sets:
            sel = [t for t in tests if t.statistic == stat and t.set == set_name]
            defined = [t for t in sel if t.defined]
            sig = sum(t.significant(alpha) for t in defined)
            row[set_name] = {
                "ratio": (sig / len(defined)) if defined else float("nan"),
                "significant": int(sig),
                "defined": len(defined),
                "experiments": len(sel),
            }
        table[stat] = row
    return table


SYMBOLS = {"n_obs": "n_obs", "r_min": "r_min", "n_omega": "n_Ω", "sigma_theta": "σ_θ"}
SET_TITLES = {"occ": "U_occ", "empty": "U_empty"}


def ratio_table_markdown(table: dict[str, dict[str, dict]], alpha: float = 0.05) -> str:
    """The ratio table as Markdown, laid out like thesis Table 5.3."""
    sets = list(next(iter(table.values())).keys()) if table else []
    lines = [
        f"Ratio of experiments with p < {alpha:g} (significant / defined tests)",
        "",
        "| statistic | " + " | ".join(SET_TITLES.get(s, s) for s in sets) + " |",
        "|---|" + "---|" * len(sets),
    ]
    for stat, row in table.items():
        cells = []
        for s in sets:
            c = row[s]
            r = "undefined" if not np.isfinite(c["ratio"]) else f"{c['ratio']:.2f}"
            cells.append(f"{r} ({c['significant']}/{c['defined']})")
        lines.append(f"| {SYMBOLS.get(stat, stat)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
