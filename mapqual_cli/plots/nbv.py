"""Pictures of the NBV commands: thesis Fig. 6.1 (one decision), Q against discovered space, Fig. 6.2.

Matplotlib with the Agg backend, imported inside the functions; every figure names what
produced it and is written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, producer: str) -> None:
    from mapqual.formats.files.pictures import save_figure

    fig.text(0.01, 0.005, producer, fontsize=6, color="gray")
    save_figure(fig, path, producer, dpi=120)
    _plt().close(fig)


def plot_decision(path, ground, step, title: str = "", producer: str = "mapqual plan-nbv") -> None:
    """Thesis Fig. 6.1: the costmap (grey unknown, pink obstacles, blue→red path cost), the
    candidates (green squares, opacity = gain), the robot (red square), the goal (yellow)."""
    import numpy as np
    from matplotlib.colors import to_rgba

    from mapqual.core.nbv.grids import OBSTACLE, UNKNOWN

    plt = _plt()
    cm = step.costmap
    cost = cm.cost
    reach = np.isfinite(cost) & (cost >= 0)
    img = np.ones(cost.shape + (4,))
    img[:] = to_rgba("#f4f4f4")  # free but unreachable
    if reach.any():
        cmap = plt.get_cmap("coolwarm")
        top = max(float(cost[reach].max()), 1e-9)
        img[reach] = cmap(cost[reach] / top)
    img[ground.state == UNKNOWN] = to_rgba("#9e9e9e")
    img[ground.state == OBSTACLE] = to_rgba("#ff77cc")
    x0, x1, y0, y1 = ground.extent()
    fig, ax = plt.subplots(figsize=(7.2, 6.4))
    ax.imshow(img.transpose(1, 0, 2), origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest")
    t = step.candidates
    gain = np.asarray(t["gain"], dtype=float)
    if np.isfinite(gain).any():
        g = np.nan_to_num(gain, nan=0.0)
        lo, hi = float(g.min()), float(g.max())
        alpha = 0.08 + 0.92 * ((g - lo) / (hi - lo) if hi > lo else np.ones_like(g))
    else:
        alpha = np.full(len(gain), 0.5)
    colours = np.tile(np.array(to_rgba("#00a000")), (len(gain), 1))
    colours[:, 3] = alpha
    ax.scatter(
        t["x"], t["y"], marker="s", s=18, c=colours, edgecolors="none", label="candidates (opacity = gain)"
    )
    ax.scatter([step.start[0]], [step.start[1]], marker="s", s=60, c="red", label="robot")
    ax.scatter(
        [step.goal[0]],
        [step.goal[1]],
        marker="o",
        s=110,
        c="yellow",
        edgecolors="black",
        linewidths=0.8,
        label="goal",
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    info = (
        f"gain {step.gain:.3g}, cost {step.cost:.3g}, utility {step.utility:.3g}"
        if math.isfinite(step.gain)
        else step.reason
    )
    ax.set_title(f"{title}\nstep {step.step}: {info}", fontsize=9)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    _save(fig, Path(path), producer)


def plot_q_vs_discovered(path, table: dict, title: str = "", producer: str = "mapqual explore") -> None:
    import numpy as np

    plt = _plt()
    d = np.asarray(table["discovered"], dtype=float)
    q = np.asarray(table["Q"], dtype=float)
    ok = np.isfinite(q)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(d[ok], q[ok], "-o", ms=3, label="Q (all cuboids)")
    for key, style, label in (
        ("Q_occ", ":", "Q_occ"),
        ("Q_empty", "-.", "Q_empty"),
        ("Q_observed", "--", "Q over observed cuboids"),
    ):
        if key in table:
            v = np.asarray(table[key], dtype=float)
            ax.plot(d[ok], v[ok], style, lw=1.2, label=label)
    ax.set_xlabel("discovered ratio of the ground plane")
    ax.set_ylabel("map quality Q")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    _save(fig, Path(path), producer)


def plot_policy_bands(path, bands: dict, grid, producer: str = "mapqual compare-policies") -> None:
    """Thesis Fig. 6.2: one panel per world type, mean line and min–max band per policy."""
    import numpy as np

    plt = _plt()
    types = sorted({t for t, _ in bands})
    n = max(len(types), 1)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.8), squeeze=False, sharey=True)
    policies = sorted({p for _, p in bands})
    colours = {p: plt.get_cmap("tab10")(i % 10) for i, p in enumerate(policies)}
    for ax, t in zip(axes[0], types):
        for p in policies:
            if (t, p) not in bands:
                continue
            mean, lo, hi, count = bands[(t, p)]
            ok = np.isfinite(mean)
            ax.plot(grid[ok], mean[ok], color=colours[p], label=f"{p} ({count})", lw=1.4)
            ax.fill_between(grid[ok], lo[ok], hi[ok], color=colours[p], alpha=0.15, lw=0)
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("discovered ratio")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("map quality Q")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    _save(fig, Path(path), producer)


def plot_alpha_sweep(path, summary: list[dict], producer: str = "mapqual compare-policies") -> None:
    from mapqual.core.nbv.policies import ALPHA_POLICIES

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 4.0))
    for p in ALPHA_POLICIES:
        rs = sorted((r for r in summary if r["type"] == "all" and r["policy"] == p), key=lambda r: r["alpha"])
        if rs:
            ax.plot([r["alpha"] for r in rs], [r["auc"] for r in rs], "-o", label=p)
    ax.set_xlabel("alpha (weight of the normalised path cost)")
    ax.set_ylabel("mean Q over 30-70 % discovered (AUC / 0.4)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, Path(path), producer)
