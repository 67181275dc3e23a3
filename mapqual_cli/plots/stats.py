"""Figures of the stats / indicators / predictor commands (matplotlib, Agg, atomic PNGs).

* `plot_layers`: top-down maps of one per-cell value, one panel per z layer;
* `plot_quality_vs_statistic`: median and IQR of quality against each statistic (thesis Fig. 5.2);
* `plot_quality_by_height`: quality distribution per cuboid height (Fig. 5.3);
* `plot_r2`, `plot_importance`, `plot_spearman`, `plot_confusion`: the predictor report (Figs. 5.4–5.7).

Every figure carries a grey footer naming the command that produced it.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mapqual.core.stats.indicators import SET_TITLES, SYMBOLS
from mapqual.formats.files.pictures import save_figure

MAX_LAYERS = 12
SET_COLOURS = {"occ": "tab:blue", "empty": "tab:orange"}


def _save(fig, path: Path, footer: str) -> Path:
    fig.text(0.005, 0.005, footer, fontsize=7, color="grey")
    save_figure(fig, path, "mapqual", dpi=110)
    plt.close(fig)
    return Path(path)


def plot_layers(
    cols: dict,
    value: np.ndarray,
    label: str,
    path: Path,
    cuboid: float,
    footer: str,
    title: str = "",
    cmap: str = "viridis",
) -> Path | None:
    """Top-down maps of ``value`` per cell (rows of ``cols`` with ix, iy, iz, z), one panel per layer."""
    ix, iy, iz = (np.asarray(cols[k], dtype=np.int64) for k in ("ix", "iy", "iz"))
    v = np.asarray(value, dtype=np.float64)
    if ix.size == 0:
        return None
    layers, counts = np.unique(iz, return_counts=True)
    if layers.size > MAX_LAYERS:  # the most populated layers, in height order
        layers = np.sort(layers[np.argsort(-counts)[:MAX_LAYERS]])
    x0, x1, y0, y1 = ix.min(), ix.max() + 1, iy.min(), iy.max() + 1
    finite = v[np.isfinite(v)]
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    n = layers.size
    ncol = min(n, 4)
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol + 0.8, 3.2 * nrow + 0.6), squeeze=False)
    im = None
    for a, layer in zip(axes.flat, layers):
        img = np.full((x1 - x0, y1 - y0), np.nan)
        sel = iz == layer
        img[ix[sel] - x0, iy[sel] - y0] = v[sel]
        im = a.imshow(
            img.T,
            origin="lower",
            extent=(x0 * cuboid, x1 * cuboid, y0 * cuboid, y1 * cuboid),
            cmap=cmap,
            vmin=vmin,
            vmax=vmax,
            interpolation="nearest",
        )
        z = np.asarray(cols["z"])[sel][0]
        a.set_title(f"z = {z:g} m", fontsize=9)
        a.tick_params(labelsize=7)
    for a in list(axes.flat)[n:]:
        a.axis("off")
    if im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), label=label, shrink=0.8)
    fig.suptitle(title or label, fontsize=10)
    return _save(fig, path, footer)


def _binned(s: np.ndarray, q: np.ndarray, bins: int = 20):
    """Bins of the statistic (its distinct values when few, else quantiles): centre, median, q25, q75."""
    u = np.unique(s)
    edges = (
        np.append(u, u[-1] + 1) if u.size <= bins else np.unique(np.quantile(s, np.linspace(0, 1, bins + 1)))
    )
    idx = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, len(edges) - 2)
    out = []
    for b in range(len(edges) - 1):
        m = idx == b
        if m.sum() >= 3:
            out.append((np.median(s[m]), *np.percentile(q[m], [50, 25, 75])))
    return np.array(out).reshape(-1, 4)


def plot_quality_vs_statistic(
    data: dict,
    path: Path,
    footer: str,
    statistics=("sigma_theta", "n_obs", "n_omega", "r_min"),
    metric_names: dict | None = None,
) -> Path:
    """Thesis Fig. 5.2: rows U_occ / U_empty, one column per statistic; median line and IQR band."""
    metric_names = metric_names or {"occ": "AHD (m)", "empty": "L1"}
    sets = [s for s in ("occ", "empty") if np.any(data["set"] == s)]
    fig, axes = plt.subplots(
        max(len(sets), 1),
        len(statistics),
        figsize=(3.3 * len(statistics), 2.9 * max(len(sets), 1)),
        squeeze=False,
    )
    for r, set_name in enumerate(sets):
        sel = data["set"] == set_name
        for c, stat in enumerate(statistics):
            a = axes[r, c]
            b = _binned(np.asarray(data[stat], float)[sel], np.asarray(data["quality"], float)[sel])
            if b.size:
                a.plot(b[:, 0], b[:, 1], color=SET_COLOURS[set_name])
                a.fill_between(b[:, 0], b[:, 2], b[:, 3], color=SET_COLOURS[set_name], alpha=0.3, lw=0)
            a.set_xlabel(SYMBOLS.get(stat, stat))
            if c == 0:
                a.set_ylabel(f"{SET_TITLES[set_name]}: {metric_names[set_name]}")
            a.tick_params(labelsize=7)
    fig.suptitle("quality against viewpoint statistics (median and IQR)", fontsize=10)
    fig.tight_layout(rect=(0, 0.02, 1, 0.96))
    return _save(fig, path, footer)


def plot_quality_by_height(data: dict, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.3: distribution of quality per cuboid height, one row per set."""
    sets = [s for s in ("occ", "empty") if np.any(data["set"] == s)]
    fig, axes = plt.subplots(max(len(sets), 1), 1, figsize=(8, 2.8 * max(len(sets), 1)), squeeze=False)
    for r, set_name in enumerate(sets):
        sel = data["set"] == set_name
        z = np.round(np.asarray(data["z"], float)[sel], 6)
        q = np.asarray(data["quality"], float)[sel]
        layers = np.unique(z)
        a = axes[r, 0]
        bp = a.boxplot([q[z == zl] for zl in layers], showfliers=False, patch_artist=True)
        a.set_xticks(range(1, len(layers) + 1), [f"{zl:g}" for zl in layers])
        for patch in bp["boxes"]:
            patch.set_facecolor(SET_COLOURS[set_name])
            patch.set_alpha(0.5)
        a.set_ylabel(f"{SET_TITLES[set_name]} quality")
        a.set_xlabel("cuboid height z (min corner, m)")
    fig.suptitle("quality per cuboid height", fontsize=10)
    fig.tight_layout(rect=(0, 0.02, 1, 0.96))
    return _save(fig, path, footer)


def _labels(reports) -> list[str]:
    return [f"{r.group}" for r in reports]


def plot_r2(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.4: R² on the training and test sets, per set and group."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for a, split in zip(axes, ("train", "test")):
        for k, set_name in enumerate(("occ", "empty")):
            rs = [r for r in reports if r.set == set_name]
            xs = np.arange(len(rs)) + (k - 0.5) * 0.38
            a.bar(
                xs,
                [getattr(r, f"r2_{split}") for r in rs],
                width=0.36,
                color=SET_COLOURS[set_name],
                label=SET_TITLES[set_name],
            )
        groups = sorted({r.group for r in reports})
        a.set_xticks(range(len(groups)), groups)
        a.set_title(f"R² ({split})", fontsize=10)
        a.axhline(0, color="k", lw=0.5)
    axes[0].legend(fontsize=8)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _save(fig, path, footer)


def plot_importance(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.5: permutation importance on the test set (mean ± std)."""
    fig, axes = plt.subplots(1, len(reports), figsize=(3.3 * len(reports) + 0.5, 3.2), squeeze=False)
    for a, r in zip(axes[0], reports):
        a.bar(
            range(len(r.features)),
            r.importance_mean,
            yerr=r.importance_std,
            color=SET_COLOURS.get(r.set, "grey"),
        )
        a.set_xticks(range(len(r.features)), [SYMBOLS.get(f, f) for f in r.features], fontsize=8)
        a.set_title(f"{r.group} · {SET_TITLES.get(r.set, r.set)}", fontsize=9)
    axes[0, 0].set_ylabel("decrease of R² when permuted")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _save(fig, path, footer)


def _matrix(a, m, labels_x, labels_y, fmt, cmap, vmin=None, vmax=None):
    im = a.imshow(m, cmap=cmap, vmin=vmin, vmax=vmax)
    a.set_xticks(range(len(labels_x)), labels_x, fontsize=7)
    a.set_yticks(range(len(labels_y)), labels_y, fontsize=7)
    for (i, j), v in np.ndenumerate(np.asarray(m)):
        if np.isfinite(v):
            a.text(j, i, format(v, fmt), ha="center", va="center", fontsize=6)
    return im


def plot_spearman(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.6: Spearman correlation matrix of the features."""
    fig, axes = plt.subplots(1, len(reports), figsize=(3.6 * len(reports) + 0.5, 3.4), squeeze=False)
    for a, r in zip(axes[0], reports):
        names = [SYMBOLS.get(f, f) for f in r.features]
        im = _matrix(a, np.array(r.spearman), names, names, ".2f", "coolwarm", -1, 1)
        a.set_title(f"{r.group} · {SET_TITLES.get(r.set, r.set)}", fontsize=9)
    fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label="Spearman ρ")
    return _save(fig, path, footer)


def plot_confusion(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.7: 10-class confusion matrix on the test set (rows true, columns predicted)."""
    fig, axes = plt.subplots(1, len(reports), figsize=(3.8 * len(reports) + 0.5, 3.6), squeeze=False)
    for a, r in zip(axes[0], reports):
        cm = np.array(r.confusion)
        labels = [str(i) for i in range(cm.shape[0])]
        _matrix(a, cm, labels, labels, "d", "Blues")
        a.set_xlabel("predicted class", fontsize=8)
        a.set_ylabel("true class", fontsize=8)
        a.set_title(f"{r.group} · {SET_TITLES.get(r.set, r.set)}", fontsize=9)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _save(fig, path, footer)
