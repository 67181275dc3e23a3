"""Pictures of the NBV commands: thesis Fig. 6.1 (one decision), Q against discovered space, Fig. 6.2.

Matplotlib with the Agg backend, imported inside the functions; every figure names what
produced it and is written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path


def _plt():
    from mapqual_cli.plots import _style

    return _style.pyplot()


def _save(fig, path: Path, producer: str) -> None:
    from mapqual_cli.plots import _style

    _style.save(fig, path, producer, footer=producer)


def plot_decision(path, ground, step, title: str = "", producer: str = "mapqual plan-nbv") -> None:
    """Thesis Fig. 6.1: the costmap (grey unknown, pink obstacles, blue→red path cost with its
    colourbar), the candidates (green squares, opacity = gain), the robot (red square), the
    goal (yellow). The legend sits below the map, outside the data."""
    import numpy as np
    from matplotlib.colors import Normalize, to_rgba
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from mapqual.core.nbv.grids import OBSTACLE, UNKNOWN

    plt = _plt()
    cm = step.costmap
    cost = cm.cost
    reach = np.isfinite(cost) & (cost >= 0)
    img = np.ones(cost.shape + (4,))
    img[:] = to_rgba("#f4f4f4")  # free but unreachable
    cmap = plt.get_cmap("coolwarm")
    top = max(float(cost[reach].max()), 1e-9) if reach.any() else 1.0
    if reach.any():
        img[reach] = cmap(cost[reach] / top)
    img[ground.state == UNKNOWN] = to_rgba("#9e9e9e")
    img[ground.state == OBSTACLE] = to_rgba("#ff77cc")
    x0, x1, y0, y1 = ground.extent()
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    pw = min(8.5, 8.5 / aspect) if aspect > 0 else 8.5
    ph = pw * aspect
    left, right, bottom, top_m = 1.0, 1.9, 1.9, 1.0
    fig = plt.figure(figsize=(left + pw + right, bottom + ph + top_m), dpi=100)
    w, h = fig.get_size_inches()
    ax = fig.add_axes((left / w, bottom / h, pw / w, ph / h))
    cax = fig.add_axes(((left + pw + 0.3) / w, bottom / h, 0.25 / w, ph / h))
    ax.imshow(img.transpose(1, 0, 2), origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest")
    sm = plt.cm.ScalarMappable(norm=Normalize(0.0, top), cmap=cmap)
    fig.colorbar(sm, cax=cax, label="path cost from the robot (cell moves × step cost)")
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
    ax.scatter(t["x"], t["y"], marker="s", s=22, c=colours, edgecolors="none")
    ax.scatter(
        [step.start[0]], [step.start[1]], marker="s", s=80, c="red", edgecolors="black", linewidths=0.6
    )
    ax.scatter(
        [step.goal[0]], [step.goal[1]], marker="o", s=130, c="yellow", edgecolors="black", linewidths=0.8
    )
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    info = (
        f"gain {step.gain:.3g}, cost {step.cost:.3g}, utility {step.utility:.3g}"
        if math.isfinite(step.gain)
        else step.reason
    )
    ax.set_title(f"{title}\nstep {step.step}: {info}" if title else f"step {step.step}: {info}")
    handles = [
        Line2D(
            [],
            [],
            marker="s",
            color="#00a000",
            linestyle="none",
            markersize=7,
            label="candidates (opacity = gain)",
        ),
        Line2D(
            [],
            [],
            marker="s",
            color="red",
            markeredgecolor="black",
            linestyle="none",
            markersize=9,
            label="robot",
        ),
        Line2D(
            [],
            [],
            marker="o",
            color="yellow",
            markeredgecolor="black",
            linestyle="none",
            markersize=10,
            label="goal",
        ),
        Patch(color="#ff77cc", label="obstacle"),
        Patch(facecolor="#9e9e9e", edgecolor="0.6", label="unknown"),
        Patch(facecolor="#f4f4f4", edgecolor="0.6", label="free, unreachable"),
    ]
    fig.legend(
        handles=handles,
        loc="lower center",
        ncols=3,
        bbox_to_anchor=((left + pw / 2) / w, 0.25 / h),
        frameon=False,
    )
    _save(fig, Path(path), producer)


def plot_q_vs_discovered(path, table: dict, title: str = "", producer: str = "mapqual explore") -> None:
    import numpy as np

    plt = _plt()
    d = np.asarray(table["discovered"], dtype=float)
    q = np.asarray(table["Q"], dtype=float)
    ok = np.isfinite(q)
    fig, ax = plt.subplots(figsize=(10.0, 5.6), dpi=100)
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
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title(title)
    from mapqual_cli.plots import _style

    _style.fixed_margins(fig, left=1.0, right=2.6, bottom=0.8, top=0.6)
    ax.grid(alpha=0.3)
    _save(fig, Path(path), producer)


def plot_policy_bands(
    path, bands: dict, grid, producer: str = "mapqual compare-policies", xlabel: str = "discovered ratio"
) -> None:
    """Thesis Fig. 6.2: one panel per world type, mean line and min–max band per policy (against
    ``grid``: the discovered ratio, or the path length with ``xlabel``); baselines dashed."""
    import numpy as np

    from mapqual.core.nbv.policies import BASELINES

    plt = _plt()
    types = sorted({t for t, _ in bands})
    n = max(len(types), 1)
    fig, axes = plt.subplots(
        1, n, figsize=(min(14.0, 4.0 * n + 2.6), 4.8), squeeze=False, sharey=True, dpi=100
    )
    policies = sorted({p for _, p in bands})
    cmap = plt.get_cmap("tab10" if len(policies) <= 10 else "tab20")
    colours = {p: cmap(i % cmap.N) for i, p in enumerate(policies)}
    handles: dict = {}
    for ax, t in zip(axes[0], types):
        for p in policies:
            if (t, p) not in bands:
                continue
            mean, lo, hi, count = bands[(t, p)]
            ok = np.isfinite(mean)
            ls = "--" if p in BASELINES else "-"
            (line,) = ax.plot(grid[ok], mean[ok], color=colours[p], ls=ls, lw=1.4)
            handles.setdefault(p, (line, count))
            ax.fill_between(grid[ok], lo[ok], hi[ok], color=colours[p], alpha=0.15, lw=0)
        ax.set_title(t)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("map quality Q")
    axes[0][-1].legend(
        [h for h, _ in handles.values()],
        [f"{p} ({c} runs)" for p, (_, c) in handles.items()],
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        frameon=False,
    )
    from mapqual_cli.plots import _style

    _style.fixed_margins(fig, left=0.9, right=2.4, bottom=0.8, top=0.5, wspace=0.08)
    _save(fig, Path(path), producer)


def plot_alpha_sweep(path, summary: list[dict], producer: str = "mapqual compare-policies") -> None:
    from mapqual.core.nbv.policies import ALPHA_POLICIES

    plt = _plt()
    fig, ax = plt.subplots(figsize=(9.0, 5.4), dpi=100)
    for p in ALPHA_POLICIES:
        rs = sorted((r for r in summary if r["type"] == "all" and r["policy"] == p), key=lambda r: r["alpha"])
        if rs:
            ax.plot([r["alpha"] for r in rs], [r["auc"] for r in rs], "-o", label=p)
    ax.set_xlabel("alpha (weight of the normalised path cost)")
    ax.set_ylabel("mean Q over 30-70 % discovered (AUC / 0.4)")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, Path(path), producer)
