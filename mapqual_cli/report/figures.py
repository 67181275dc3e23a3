"""The few figures `mapqual report` draws itself, when a folder holds the data but no picture.

Each function returns PNG bytes (matplotlib, Agg backend), embedded in the page directly:
the report never writes anything into the run folders it reads.
"""

from __future__ import annotations

import io

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig, plt) -> bytes:
    buf = io.BytesIO()
    fig.text(0.01, 0.01, "mapqual report", fontsize=6, color="grey")
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def metric_histograms(
    series: dict[str, np.ndarray], max_panels: int = 12, units: dict | None = None
) -> bytes:
    """One histogram per metric column (values over the cuboids the caller selected), three
    panels a row, so that the figure stays readable at the page's full width."""
    plt = _plt()
    units = units or {}
    names = list(series)[:max_panels]
    cols = min(3, max(len(names), 1))
    rows = max(1, -(-len(names) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.8 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.ravel()[len(names) :]:
        ax.axis("off")
    for ax, name in zip(axes.ravel(), names):
        v = np.asarray(series[name], dtype=float)
        v = v[np.isfinite(v)]
        ax.hist(v, bins=30, color="#3b6ea8")
        unit = units.get(name, "")
        ax.set_title(f"{name} (n = {v.size})", fontsize=10)
        ax.set_xlabel(name + (f" ({unit})" if unit else ""), fontsize=9)
        ax.set_ylabel("cuboids", fontsize=9)
        ax.tick_params(labelsize=8.5)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return _png(fig, plt)


def q_curve(discovered: np.ndarray, q: np.ndarray) -> bytes:
    """Map quality Q against the discovered ratio of the ground plane (thesis Fig. 6.2, one run)."""
    plt = _plt()
    d = np.asarray(discovered, dtype=float)
    v = np.asarray(q, dtype=float)
    keep = np.isfinite(d) & np.isfinite(v)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(d[keep], v[keep], marker="o", ms=3)
    ax.set_xlabel("discovered ratio of the ground plane")
    ax.set_ylabel("Q")
    ax.grid(alpha=0.3)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return _png(fig, plt)
