"""Figures of the stats / indicators / predictor commands (matplotlib, Agg, atomic PNGs).

* `plot_layers`: top-down maps of one per-cell value, one panel per z layer;
* `plot_quality_vs_statistic`: median and IQR of quality against each statistic (thesis Fig. 5.2);
* `plot_quality_by_height`: quality distribution per cuboid height (Fig. 5.3);
* `plot_r2`, `plot_importance`, `plot_spearman`, `plot_confusion`: the predictor report (Figs. 5.4–5.7).

Every figure carries a grey footer naming the command that produced it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual.core.stats.indicators import SET_TITLES, SYMBOLS
from mapqual_cli.plots import _style

plt = _style.pyplot()

MAX_LAYERS = 12
SET_COLOURS = {"occ": "tab:blue", "empty": "tab:orange"}


def _save(fig, path: Path, footer: str) -> Path:
    return _style.save(fig, path, "mapqual", footer=footer)


def _symbol(stat: str) -> str:
    """σ_θ (dimensionless), r_min (m), ...: the statistic's symbol with its unit."""
    return _style.with_unit(SYMBOLS.get(stat, stat), stat)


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
    """Top-down maps of ``value`` per cell (rows of ``cols`` with ix, iy, iz, z), one panel per
    layer (at most `MAX_LAYERS`, the most populated), one colourbar labelled ``label`` with
    its unit (when ``label`` names a statistic or metric column and gives none)."""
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
    if vmax <= vmin:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    z_all = np.asarray(cols["z"], dtype=np.float64)
    cells = [iz == layer for layer in layers]
    heights = tuple(float(z_all[sel][0]) for sel in cells)
    key = (heights, int(x0), int(x1), int(y0), int(y1), float(cuboid), cmap)
    sheet = _LAYER_SHEET.get(key) or _layer_sheet(key)
    for im, sel in zip(sheet["images"], cells):
        img = np.full((x1 - x0, y1 - y0), np.nan)
        img[ix[sel] - x0, iy[sel] - y0] = v[sel]
        im.set_data(img.T)
        im.set_clim(vmin, vmax)
    sheet["cbar"].set_label(_style.with_unit(label, label.replace(" ", "_")))
    sheet["title"].set_text(title or label)
    sheet["footer"].set_text(footer)
    return _style.save(sheet["fig"], path, "mapqual", close=False)


# The sheet of the last layer layout drawn (`plot_layers`): a command drawing several values
# on the same cells (stats: seven statistics; predict-quality: one per target) lays the panels
# out once and only swaps the images and labels.
_LAYER_SHEET: dict = {}


def _layer_sheet(key: tuple) -> dict:
    for old in _LAYER_SHEET.values():
        plt.close(old["fig"])
    _LAYER_SHEET.clear()
    heights, x0, x1, y0, y1, cuboid, cmap = key
    n = len(heights)
    nrow = -(-n // 4)
    ncol = -(-n // nrow)
    left, right, bottom, top, hgap, vgap = 0.9, 1.9, 0.75, 1.0, 0.3, 0.45
    pw = (_style.FULL_WIDTH - left - right - hgap * (ncol - 1)) / ncol
    ph = min(pw * (y1 - y0) / max(x1 - x0, 1), 7.0)
    fig = plt.figure(
        figsize=(_style.FULL_WIDTH, bottom + top + nrow * ph + (nrow - 1) * vgap), dpi=_style.DPI
    )
    axes = [a for row in _style.grid_axes(fig, nrow, ncol, left, right, bottom, top, hgap, vgap) for a in row]
    colours = plt.get_cmap(cmap).with_extremes(bad="0.85")
    images = []
    for k, (a, z) in enumerate(zip(axes, heights)):
        images.append(
            a.imshow(
                np.full((y1 - y0, x1 - x0), np.nan),
                origin="lower",
                extent=(x0 * cuboid, x1 * cuboid, y0 * cuboid, y1 * cuboid),
                cmap=colours,
                interpolation="nearest",
            )
        )
        a.set_title(f"z {z:g} to {z + cuboid:g} m")
        if k + ncol >= n:
            a.set_xlabel("x (m)")
        else:
            a.set_xticks([])
        if k % ncol == 0:
            a.set_ylabel("y (m)")
        else:
            a.set_yticks([])
    for a in axes[n:]:
        a.set_visible(False)
    h = fig.get_figheight()
    cax = fig.add_axes(
        (
            (_style.FULL_WIDTH - right + 0.25) / _style.FULL_WIDTH,
            bottom / h,
            0.22 / _style.FULL_WIDTH,
            (h - bottom - top) / h,
        )
    )
    sheet = {
        "fig": fig,
        "images": images,
        "cbar": fig.colorbar(images[0], cax=cax),
        "title": fig.suptitle("", y=1 - 0.25 / h, va="top"),
        "footer": fig.text(0.995, 0.004, "", ha="right", va="bottom", fontsize=8, color="0.4"),
    }
    _LAYER_SHEET[key] = sheet
    return sheet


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


def _quality_names(metric_names: dict | None) -> dict:
    """Axis labels of the quality per set: a column name (``ahd@0.8``) becomes its label with
    its unit (``AHD p̂=0.8 (m)``); other text is kept."""
    names = {"occ": "ahd@0.8", "empty": "l1", **(metric_names or {})}
    return {
        k: _style.with_unit(_style.metric_label(v), v) if _style.unit_of(v) and " " not in v else v
        for k, v in names.items()
    }


def plot_quality_vs_statistic(
    data: dict,
    path: Path,
    footer: str,
    statistics=("sigma_theta", "n_obs", "n_omega", "r_min"),
    metric_names: dict | None = None,
) -> Path:
    """Thesis Fig. 5.2: rows U_occ / U_empty, one column per statistic; median line and IQR band.
    ``metric_names``: the quality column (or label) per set, default AHD p̂=0.8 and L1."""
    names = _quality_names(metric_names)
    sets = [s for s in ("occ", "empty") if np.any(data["set"] == s)]
    nrow = max(len(sets), 1)
    fig, axes = plt.subplots(
        nrow, len(statistics), figsize=(_style.FULL_WIDTH, 1.7 + 3.3 * nrow), squeeze=False, dpi=_style.DPI
    )
    _style.fixed_margins(fig, left=1.1, bottom=0.9, top=0.8, wspace=0.28, hspace=0.5)
    for r, set_name in enumerate(sets):
        sel = data["set"] == set_name
        for c, stat in enumerate(statistics):
            a = axes[r, c]
            b = _binned(np.asarray(data[stat], float)[sel], np.asarray(data["quality"], float)[sel])
            if b.size:
                a.plot(b[:, 0], b[:, 1], color=SET_COLOURS[set_name])
                a.fill_between(b[:, 0], b[:, 2], b[:, 3], color=SET_COLOURS[set_name], alpha=0.3, lw=0)
            a.set_xlabel(_symbol(stat))
            if c == 0:
                a.set_ylabel(f"{SET_TITLES[set_name]}: {names[set_name]}")
    fig.suptitle("quality against viewpoint statistics (median and interquartile range)")
    return _save(fig, path, footer)


def plot_quality_by_height(data: dict, path: Path, footer: str, metric_names: dict | None = None) -> Path:
    """Thesis Fig. 5.3: distribution of quality per cuboid height, one row per set."""
    names = _quality_names(metric_names)
    sets = [s for s in ("occ", "empty") if np.any(data["set"] == s)]
    nrow = max(len(sets), 1)
    fig, axes = plt.subplots(
        nrow, 1, figsize=(_style.FULL_WIDTH, 1.6 + 3.0 * nrow), squeeze=False, dpi=_style.DPI
    )
    _style.fixed_margins(fig, left=1.3, bottom=0.9, top=0.7, hspace=0.45)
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
        a.set_ylabel(f"{SET_TITLES[set_name]}: {names[set_name]}")
        a.set_xlabel("cuboid height z (min corner, m)")
    fig.suptitle("quality per cuboid height")
    return _save(fig, path, footer)


def _labels(reports) -> list[str]:
    return [f"{r.group}" for r in reports]


def plot_r2(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.4: R² on the training and test sets, per set and group."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6), sharey=True, dpi=_style.DPI)
    _style.fixed_margins(fig, left=1.0, bottom=0.9, top=0.5, wspace=0.08)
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
        a.set_title(f"R² ({split} set)")
        a.axhline(0, color="k", lw=0.5)
    axes[0].set_ylabel("R² (dimensionless)")
    axes[0].legend()
    return _save(fig, path, footer)


def plot_importance(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.5: permutation importance on the test set (mean ± std)."""
    n = max(len(reports), 1)
    fig, axes = plt.subplots(
        1, n, figsize=(min(_style.FULL_WIDTH, 3.6 * n + 1.5), 4.4), squeeze=False, dpi=_style.DPI
    )
    _style.fixed_margins(fig, left=1.0, bottom=0.9, top=0.5, wspace=0.3)
    for a, r in zip(axes[0], reports):
        a.bar(
            range(len(r.features)),
            r.importance_mean,
            yerr=r.importance_std,
            color=SET_COLOURS.get(r.set, "grey"),
        )
        a.set_xticks(range(len(r.features)), [SYMBOLS.get(f, f) for f in r.features])
        a.set_title(f"{r.group} · {SET_TITLES.get(r.set, r.set)}")
    axes[0, 0].set_ylabel("decrease of R² when permuted")
    return _save(fig, path, footer)


def _matrix(a, m, labels_x, labels_y, fmt, cmap, vmin=None, vmax=None):
    im = a.imshow(m, cmap=cmap, vmin=vmin, vmax=vmax)
    a.set_xticks(range(len(labels_x)), labels_x)
    a.set_yticks(range(len(labels_y)), labels_y)
    for (i, j), v in np.ndenumerate(np.asarray(m)):
        if np.isfinite(v):
            a.text(j, i, format(v, fmt), ha="center", va="center", fontsize=8)
    return im


def plot_spearman(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.6: Spearman correlation matrix of the features."""
    n = max(len(reports), 1)
    fig, axes = plt.subplots(
        1, n, figsize=(min(_style.FULL_WIDTH, 4.0 * n + 2.0), 4.6), squeeze=False, dpi=_style.DPI
    )
    _style.fixed_margins(fig, left=0.9, right=1.6, bottom=0.7, top=0.5, wspace=0.35)
    for a, r in zip(axes[0], reports):
        names = [SYMBOLS.get(f, f) for f in r.features]
        im = _matrix(a, np.array(r.spearman), names, names, ".2f", "coolwarm", -1, 1)
        a.set_title(f"{r.group} · {SET_TITLES.get(r.set, r.set)}")
    w, h = fig.get_size_inches()
    cax = fig.add_axes((1 - 1.3 / w, 0.7 / h, 0.22 / w, 1 - 1.2 / h))
    fig.colorbar(im, cax=cax, label="Spearman ρ (dimensionless)")
    return _save(fig, path, footer)


def plot_confusion(reports, path: Path, footer: str) -> Path:
    """Thesis Fig. 5.7: 10-class confusion matrix on the test set (rows true, columns predicted)."""
    n = max(len(reports), 1)
    fig, axes = plt.subplots(
        1, n, figsize=(min(_style.FULL_WIDTH, 4.2 * n + 1.2), 4.8), squeeze=False, dpi=_style.DPI
    )
    _style.fixed_margins(fig, left=0.9, bottom=0.9, top=0.5, wspace=0.35)
    for a, r in zip(axes[0], reports):
        cm = np.array(r.confusion)
        labels = [str(i) for i in range(cm.shape[0])]
        _matrix(a, cm, labels, labels, "d", "Blues")
        a.set_xlabel("predicted class")
        a.set_ylabel("true class")
        a.set_title(f"{r.group} · {SET_TITLES.get(r.set, r.set)} (test cells)")
    return _save(fig, path, footer)
