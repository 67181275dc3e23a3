"""Figures of a degradation study: metric curves (thesis Fig. 4.2 / A.1) and precision–recall
curves (Fig. 4.3 / A.2), one panel per (metric row, model column). Matplotlib, Agg backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual.core.degradation.analysis import HIGHLIGHT_MARKERS, DegradeAnalysis, highlight_indices
from mapqual.core.degradation.degrade import MODEL_LABELS
from mapqual.formats.files.pictures import save_figure
from mapqual_cli.plots._style import unit_of


def metric_label(column: str) -> str:
    """``cov@0.8@0.05`` → ``COV p̂=0.8 d_r=0.05``, ``wd_occ`` → ``WD_occ``."""
    head, *params = column.split("@")
    base, *rest = head.split("_")
    name = base.upper() + ("_" + "_".join(rest) if rest else "")
    if len(params) >= 1:
        name += f" p̂={params[0]}"
    if len(params) >= 2:
        name += f" d_r={params[1]}"
    return name


def _figure(analysis: DegradeAnalysis, xlim, ylims, y_of=None):
    """Grid of panels with the given limits (no shared axes: sharing 36 panels is slow),
    tick labels on the left column and the bottom row only."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    rows, cols = len(analysis.metrics), len(analysis.models)
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols + 1.0, 1.9 * rows + 1.8), squeeze=False)
    for i in range(rows):
        for j in range(cols):
            ax = axes[i, j]
            ax.set_xlim(*xlim)
            ax.set_ylim(*ylims[i])
            ax.set_autoscale_on(False)
            # ticks on the outer panels only: the panels of a row (column) share their limits,
            # and tick artists are most of the drawing time of 36 panels
            if j == 0:
                ax.yaxis.set_major_locator(MaxNLocator(4))
            else:
                ax.set_yticks([])
            if i == rows - 1:
                ax.xaxis.set_major_locator(MaxNLocator(4))
            else:
                ax.set_xticks([])
            ax.tick_params(labelsize=9)
    for j, d in enumerate(analysis.models):
        axes[0, j].set_title(MODEL_LABELS.get(d, d), fontsize=11)
    for i, m in enumerate(analysis.metrics):
        axes[i, 0].set_ylabel(y_of(m) if y_of else metric_label(m), fontsize=10)
    return fig, axes, plt


def _metric_axis(column: str) -> str:
    """``AHD p̂=0.8`` over ``(m)``: the metric and its unit on two lines (rows are short)."""
    unit = unit_of(column)
    return metric_label(column) + (f"\n({unit})" if unit else "")


def _padded(lo: float, hi: float) -> tuple[float, float]:
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return (0.0, 1.0)
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.05
    return (lo - pad, hi + pad)


def _colours(worlds):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return {w: cmap(k % 10) for k, w in enumerate(worlds)}


def _save(fig, plt, path: Path, footer: str) -> Path:
    fig.text(0.005, 0.003, footer, fontsize=8, color="0.4", ha="left", va="bottom")
    # fixed margins: tight_layout costs seconds on 36 panels
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=1.0 / w, right=1 - 0.15 / w, bottom=1.05 / h, top=1 - 0.75 / h, wspace=0.1, hspace=0.15
    )
    if Path(path).suffix.lower() == ".png":
        save_figure(fig, path, "mapqual degrade-study", dpi=90, pil_kwargs={"compress_level": 3})
    else:
        save_figure(fig, path, "mapqual degrade-study", dpi=90)
    plt.close(fig)
    return Path(path)


def plot_curves(
    analysis: DegradeAnalysis, path: str | Path, worlds: list[str], title: str, footer: str = ""
) -> Path:
    """Median and 10–90 % band vs n; several worlds are overlaid, one colour each."""
    n = analysis.n
    ylims = []
    for m in analysis.metrics:  # one scale per metric (row), as θ̂
        qs = np.array([analysis.curves[(m, d, w)] for d in analysis.models for w in worlds])
        with np.errstate(all="ignore"):
            ylims.append(_padded(float(np.nanmin(qs)), float(np.nanmax(qs))))
    fig, axes, plt = _figure(analysis, (float(n.min()), float(n.max())), ylims, _metric_axis)
    colours = _colours(worlds)
    for i, m in enumerate(analysis.metrics):
        for j, d in enumerate(analysis.models):
            ax = axes[i, j]
            for w in worlds:
                lo, med, hi = analysis.curves[(m, d, w)]
                c = colours[w]
                ax.fill_between(n, lo, hi, color=c, alpha=0.25, linewidth=0)
                ax.plot(n, med, color=c, linewidth=1.2, label=w)
            sym = analysis.sensitivity[(m, d, "all" if len(worlds) > 1 else worlds[0])][0]
            ax.text(0.97, 0.93, sym, transform=ax.transAxes, ha="right", va="top", fontsize=9, color="0.3")
            if i == len(analysis.metrics) - 1:
                ax.set_xlabel("n (edited voxels)", fontsize=9)
            ax.axvline(analysis.n_hat, color="0.6", linewidth=0.6, linestyle=":")
    if len(worlds) > 1:
        axes[0, -1].legend(fontsize=9, loc="lower right")
    fig.suptitle(title, fontsize=11)
    return _save(fig, plt, Path(path), footer)


def plot_precision_recall(
    analysis: DegradeAnalysis, path: str | Path, worlds: list[str], title: str, footer: str = ""
) -> Path:
    """Precision vs recall over the θ̂ grid; circle/diamond/star mark three thresholds; undefined
    points (division by zero) are drawn as grey crosses at (0, 0)."""
    fig, axes, plt = _figure(
        analysis,
        (-0.03, 1.03),
        [(-0.03, 1.05)] * len(analysis.metrics),
        lambda m: f"{metric_label(m)}\nprecision",
    )
    colours = _colours(worlds)
    hl = highlight_indices(len(next(iter(analysis.thresholds.values()))))
    for i, m in enumerate(analysis.metrics):
        for j, d in enumerate(analysis.models):
            ax = axes[i, j]
            for w in worlds:
                res = analysis.pr[(m, d, w)]
                p, r = np.asarray(res["precision"]), np.asarray(res["recall"])
                ok = np.isfinite(p) & np.isfinite(r)
                c = colours[w]
                ax.plot(r[ok], p[ok], color=c, linewidth=1.0, marker=".", markersize=3, label=w)
                for k, mk in zip(hl, HIGHLIGHT_MARKERS):
                    if ok[k]:
                        ax.plot(
                            r[k],
                            p[k],
                            marker=mk,
                            color=c,
                            markersize=6,
                            markerfacecolor="none",
                            linestyle="none",
                        )
                if (~ok).any():
                    ax.plot([0.0], [0.0], marker="x", color="0.5", markersize=5, linestyle="none")
            if i == len(analysis.metrics) - 1:
                ax.set_xlabel("recall", fontsize=9)
    if len(worlds) > 1:
        axes[0, -1].legend(fontsize=9, loc="lower left")
    th = analysis.thresholds
    parts = [
        f"{metric_label(m)}: " + ", ".join(f"{mk} {th[m][k]:.3g}" for k, mk in zip(hl, HIGHLIGHT_MARKERS))
        for m in analysis.metrics
    ]
    marks = "\n".join("; ".join(parts[i : i + 3]) for i in range(0, len(parts), 3))
    fig.suptitle(f"{title}  (precision vs recall; good: n ≤ n̂ = {analysis.n_hat})", fontsize=11)
    return _save(
        fig, plt, Path(path), "θ̂ at the markers (o, D, *) — " + marks + ("\n" + footer if footer else "")
    )
