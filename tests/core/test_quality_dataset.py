"""Joining stats tables with eval-metrics tables: keys, filters, set names, metric columns."""

import numpy as np
import pytest

from mapqual.core.base.errors import StatsError
from mapqual.core.quality.cuboids import cuboid_flat_id
from mapqual.core.stats.dataset import concat, join_experiment


def _tables():
    cells = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [0, 1, 1], [-2, -3, 0]])
    stats = {
        "ix": cells[:5, 0],
        "iy": cells[:5, 1],
        "iz": cells[:5, 2],
        "n_obs": np.array([3.0, 1.0, 0.0, 7.0, 2.0]),
        "r_min": np.array([1.0, 2.0, np.nan, 0.5, 4.0]),
        "n_omega": np.array([2.0, 1.0, 0.0, 5.0, 1.0]),
        "sigma_theta": np.array([0.1, 0.0, 0.0, 0.4, 0.05]),
    }
    # metrics rows in another order; cell (3,0,0) unobserved by the map, (-2,-3,0) unknown to stats
    order = [3, 0, 5, 4, 1, 2]
    m = cells[order]
    metrics = {
        "cuboid_id": cuboid_flat_id(m),
        "ix": m[:, 0],
        "iy": m[:, 1],
        "iz": m[:, 2],
        "x": m[:, 0] * 0.5,
        "y": m[:, 1] * 0.5,
        "z": m[:, 2] * 0.5 + 0.2,
        "set": np.array(["U_occ", "occ", "empty", "free", "EMPTY", "occ"]),
        "observed": np.array([False, True, True, True, True, True]),
        "ahd@0.8": np.array([0.9, 0.1, np.nan, np.nan, np.nan, 0.3]),
        "l1": np.array([500.0, np.nan, 10.0, 20.0, 30.0, np.nan]),
    }
    return stats, metrics


@pytest.mark.parametrize("keys", [("ix", "iy", "iz"), ("cuboid_id",), ("x", "y", "z")])
def test_join_by_any_key(keys):
    stats, metrics = _tables()
    drop = {"ix", "iy", "iz", "cuboid_id", "x", "y", "z"} - set(keys)
    metrics = {k: v for k, v in metrics.items() if k not in drop}
    out, counts = join_experiment(stats, metrics, cuboid=0.5, z_offset=0.2, experiment="e", world="W")
    # kept: (0,0,0) occ 0.1; (0,1,1) empty 20; (1,0,0) empty 30 — (2,0,0) has n_obs 0
    got = sorted(
        zip(
            out["ix"].tolist(),
            out["iy"].tolist(),
            out["iz"].tolist(),
            out["set"].tolist(),
            out["quality"].tolist(),
        )
    )
    assert got == [(0, 0, 0, "occ", 0.1), (0, 1, 1, "empty", 20.0), (1, 0, 0, "empty", 30.0)]
    i = out["ix"].tolist().index(1)
    assert out["n_obs"][i] == 1.0 and out["r_min"][i] == 2.0 and out["world"][i] == "W"
    np.testing.assert_allclose(out["z"], out["iz"] * 0.5 + 0.2)
    assert counts["unobserved_by_map"] == 1 and counts["unobserved_by_stats"] == 2 and counts["kept"] == 3
    assert counts["kept_occ"] == 1 and counts["kept_empty"] == 2


def test_metric_columns_and_errors():
    stats, metrics = _tables()
    m2 = dict(metrics)
    m2["ahd@0.7"] = m2.pop("ahd@0.8")
    out, counts = join_experiment(stats, m2, 0.5, 0.2)  # the only AHD column is taken
    assert counts["occ_metric"] == "ahd@0.7"
    m2["ahd@0.9"] = m2["ahd@0.7"]
    with pytest.raises(StatsError, match="candidates"):
        join_experiment(stats, m2, 0.5, 0.2)
    with pytest.raises(StatsError, match="'set'"):
        join_experiment(stats, {k: v for k, v in metrics.items() if k != "set"}, 0.5)
    with pytest.raises(StatsError, match="locate cuboids"):
        join_experiment(
            stats,
            {k: v for k, v in metrics.items() if k not in ("ix", "iy", "iz", "cuboid_id", "x", "y", "z")},
            0.5,
        )
    a, _ = join_experiment(stats, metrics, 0.5, 0.2, experiment="a")
    both = concat([a, a])
    assert len(both["quality"]) == 2 * len(a["quality"])
