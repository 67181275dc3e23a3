"""Figures of eval-metrics and show-cuboid (matplotlib, Agg): heat maps per z layer, the
metric distributions over U_occ (thesis Fig. 4.4), the correlation matrix (Fig. 4.5), one
cuboid's gt / rec / thresholded slices (Fig. 3.2), and the coloured PLY of cuboid centres.

Imported only by the commands (matplotlib loads inside the functions).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual_cli.plots import _style


def _plt():
    return _style.pyplot()


def _save(fig, path: Path, producer: str, close: bool = True) -> Path:
    return _style.save(fig, path, producer, footer=producer, close=close)


def _layout(n: int, max_cols: int = 4) -> tuple[int, int]:
    """(rows, cols) for n panels: at most ``max_cols`` columns, rows as full as possible."""
    rows = -(-n // max_cols)
    cols = -(-n // rows)
    return rows, cols


def heatmaps(
    table: dict,
    index: np.ndarray,
    columns: list[str],
    folder: Path,
    producer: str,
    cuboid: float | None = None,
    z_offset: float = 0.0,
) -> list[Path]:
    """One PNG per column: top-down (x right, y up) maps of the value, one panel per z layer
    (x, y in metres and each panel titled with its height range when ``cuboid`` is given,
    else cuboid indices), one colourbar labelled with the metric's unit.

    One figure serves every column: the panels are laid out once and only the images, the
    colour range and the labels change between the PNGs."""
    plt = _plt()
    out = []
    lo = index.min(axis=0)
    hi = index.max(axis=0)
    nx, ny = int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)
    layers = np.arange(lo[2], hi[2] + 1)
    rows, cols = _layout(len(layers))
    scale = 1.0 if cuboid is None else float(cuboid)
    extent = (lo[0] * scale, (hi[0] + 1) * scale, lo[1] * scale, (hi[1] + 1) * scale)
    if cuboid is None:
        extent = (lo[0] - 0.5, hi[0] + 0.5, lo[1] - 0.5, hi[1] + 0.5)
    left, right, bottom, top, hgap, vgap = 0.9, 1.9, 0.75, 1.0, 0.3, 0.45
    pw = (_style.FULL_WIDTH - left - right - hgap * (cols - 1)) / cols
    ph = min(pw * ny / max(nx, 1), 7.0)
    fig = plt.figure(
        figsize=(_style.FULL_WIDTH, bottom + top + rows * ph + (rows - 1) * vgap), dpi=_style.DPI
    )
    grid = _style.grid_axes(fig, rows, cols, left, right, bottom, top, hgap, vgap)
    axes = [ax for row in grid for ax in row]
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
    images = []
    cells = [(index[:, 2] == iz) for iz in layers]
    for k, (ax, iz) in enumerate(zip(axes, layers)):
        r, c = divmod(k, cols)
        images.append(
            ax.imshow(
                np.full((ny, nx), np.nan), origin="lower", cmap=cmap, interpolation="nearest", extent=extent
            )
        )
        ax.set_title(
            f"layer iz = {iz}"
            if cuboid is None
            else f"z {iz * cuboid + z_offset:g} to {(iz + 1) * cuboid + z_offset:g} m"
        )
        last_in_column = k + cols >= len(layers)
        if last_in_column:
            ax.set_xlabel("ix" if cuboid is None else "x (m)")
        else:
            ax.set_xticks([])
        if c == 0:
            ax.set_ylabel("iy" if cuboid is None else "y (m)")
        else:
            ax.set_yticks([])
    for ax in axes[len(layers) :]:
        ax.set_visible(False)
    cax = fig.add_axes(
        (
            (_style.FULL_WIDTH - right + 0.25) / _style.FULL_WIDTH,
            bottom / fig.get_figheight(),
            0.22 / _style.FULL_WIDTH,
            (fig.get_figheight() - bottom - top) / fig.get_figheight(),
        )
    )
    cbar = fig.colorbar(images[0], cax=cax)
    title = fig.suptitle("", y=1 - 0.25 / fig.get_figheight(), va="top")
    fig.text(0.995, 0.004, producer, ha="right", va="bottom", fontsize=8, color="0.4")
    for column in columns:
        v = np.asarray(table[column], dtype=np.float64)
        fin = v[np.isfinite(v)]
        if not fin.size:
            continue
        vmin, vmax = float(fin.min()), float(fin.max())
        if vmax <= vmin:
            vmin, vmax = vmin - 0.5 * max(abs(vmin), 1e-9), vmax + 0.5 * max(abs(vmax), 1e-9)
        for im, sel in zip(images, cells):
            img = np.full((ny, nx), np.nan)
            img[index[sel, 1] - lo[1], index[sel, 0] - lo[0]] = v[sel]
            im.set_data(img)
            im.set_clim(vmin, vmax)
        cbar.set_label(_style.with_unit(_style.metric_label(column), column))
        title.set_text(
            f"{_style.metric_label(column)} per cuboid, one panel per height (grey: not applicable)"
        )
        safe = column.replace("@", "_at_")
        out.append(_style.save(fig, folder / f"heatmap_{safe}.png", producer, close=False))
    plt.close(fig)
    return out


def _hist_label(name: str) -> str:
    return _style.with_unit(name if name in ("n_rec", "n_gt") else _style.metric_label(name), name)


def distributions(
    table: dict,
    sel: np.ndarray,
    columns: list[str],
    n_rec: np.ndarray,
    n_gt: np.ndarray,
    path: Path,
    producer: str,
) -> Path:
    """Histograms over the selected (observed U_occ) cuboids; n_rec = 0 in blue (Fig. 4.4),
    stacked under n_rec > 0 in orange."""
    plt = _plt()
    from matplotlib.patches import Patch

    items = [(c, np.asarray(table[c], dtype=np.float64)) for c in columns] + [
        ("n_rec", np.asarray(n_rec, dtype=np.float64)),
        ("n_gt", np.asarray(n_gt, dtype=np.float64)),
    ]
    rows, cols = _layout(len(items))
    fig = plt.figure(figsize=(_style.FULL_WIDTH, 1.5 + 3.0 * rows), dpi=_style.DPI)
    grid = _style.grid_axes(fig, rows, cols, 0.8, 0.3, 0.6, 0.9, 0.55, 0.85)
    axes = [ax for row in grid for ax in row]
    zero = sel & (n_rec == 0)
    rest = sel & (n_rec > 0)
    for ax, (name, v) in zip(axes, items):
        a, b = v[zero], v[rest]
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        both = np.concatenate([a, b])
        if both.size:
            lo, hi = float(both.min()), float(both.max())
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 21)
            ha = np.histogram(a, bins)[0]
            hb = np.histogram(b, bins)[0]
            ax.stairs(ha, bins, fill=True, color="tab:blue")
            ax.stairs(ha + hb, bins, baseline=ha, fill=True, color="tab:orange")
            ax.set_xlim(bins[0], bins[-1])
            ax.set_ylim(0, max(int((ha + hb).max()), 1) * 1.05)
        ax.set_xlabel(_hist_label(name))
    for row in grid:
        row[0].set_ylabel("cuboids")
    for ax in axes[len(items) :]:
        ax.set_visible(False)
    fig.legend(
        handles=[Patch(color="tab:blue", label="n_rec = 0"), Patch(color="tab:orange", label="n_rec > 0")],
        loc="upper right",
        ncols=2,
        frameon=False,
        bbox_to_anchor=(0.995, 0.995),
    )
    fig.suptitle(
        f"metric distributions over observed U_occ cuboids ({int(sel.sum())})",
        x=0.01,
        ha="left",
        y=1 - 0.15 / fig.get_figheight(),
        va="top",
    )
    return _save(fig, path, producer)


def comparison(
    tables: dict[str, dict],
    selections: dict[str, dict[str, np.ndarray]],
    columns: list[str],
    path: Path,
    producer: str,
) -> Path:
    """Several maps on one cuboid set (eval-metrics with several --map): per column one panel,
    a box plot per map over the cuboids ``selections[map][column]`` (its observed cuboids of the
    column's set), the median marked."""
    plt = _plt()
    names = list(tables)
    rows, cols = _layout(len(columns))
    fig, axes = plt.subplots(
        rows, cols, figsize=(max(3.3, 0.9 * len(names) + 1.5) * cols, 3.0 * rows), squeeze=False
    )
    flat = list(axes.ravel())
    for ax, c in zip(flat, columns):
        data = []
        for n in names:
            v = np.asarray(tables[n][c], dtype=np.float64)[selections[n][c]]
            data.append(v[np.isfinite(v)])
        ax.boxplot(
            [d if d.size else np.array([np.nan]) for d in data], showfliers=False, medianprops={"color": "k"}
        )
        tilt = len(names) > 2
        ax.set_xticks(
            range(1, len(names) + 1), names, rotation=30 if tilt else 0, ha="right" if tilt else "center"
        )
        ax.set_title(c)
    for ax in flat[len(columns) :]:
        ax.set_visible(False)
    fig.suptitle("maps on one cuboid set: each over its observed cuboids (box: 25-75 %, line: median)")
    fig.tight_layout(rect=(0, 0.03, 1, 0.94))
    return _save(fig, path, producer)


def correlation(table: dict, sel: np.ndarray, columns: list[str], path: Path, producer: str) -> dict:
    """Pearson correlation of the metrics over the selected cuboids (Fig. 4.5); returns it."""
    plt = _plt()
    X = (
        np.column_stack([np.asarray(table[c], dtype=np.float64)[sel] for c in columns])
        if columns
        else np.empty((0, 0))
    )
    ok = np.isfinite(X).all(axis=1) if X.size else np.zeros(0, bool)
    X = X[ok]
    with np.errstate(invalid="ignore", divide="ignore"):
        C = np.corrcoef(X, rowvar=False) if X.shape[0] >= 2 else np.full((len(columns), len(columns)), np.nan)
    C = np.atleast_2d(C)
    k = max(len(columns), 1)
    side = min(max(0.85 * k, 3.0), 9.0)  # the matrix, inches
    fig = plt.figure(figsize=(side + 4.0, side + 2.4), dpi=_style.DPI)
    w, h = fig.get_size_inches()
    ax = fig.add_axes((2.3 / w, 1.7 / h, side / w, side / h))
    cax = fig.add_axes(((2.3 + side + 0.3) / w, 1.7 / h, 0.22 / w, side / h))
    im = ax.imshow(C, vmin=-1, vmax=1, cmap="coolwarm")
    labels = [_style.metric_label(c) for c in columns]
    ax.set_xticks(range(len(columns)), labels, rotation=40, ha="right")
    ax.set_yticks(range(len(columns)), labels)
    for i in range(len(columns)):
        for j in range(len(columns)):
            if np.isfinite(C[i, j]):
                ax.text(j, i, f"{C[i, j]:.2f}", ha="center", va="center", fontsize=10)
    fig.colorbar(im, cax=cax, label="Pearson r (dimensionless)")
    fig.suptitle(
        f"correlation over {X.shape[0]} observed U_occ cuboids with n_rec > 0", y=1 - 0.2 / h, va="top"
    )
    _save(fig, path, producer)
    return {
        "columns": columns,
        "cuboids": int(X.shape[0]),
        "pearson": np.where(np.isfinite(C), C, np.nan).tolist(),
    }


def cuboid_slices(
    gt: np.ndarray, rec: np.ndarray, p_hat: float, path: Path, title: str, producer: str
) -> Path:
    """Rows gt / rec / rec > p̂, the z slices side by side (thesis Fig. 3.2); black free, white
    occupied, grey unknown. Each row is one image of the n slices (white gaps between them)."""
    plt = _plt()
    n = gt.shape[0]
    rows = [("C_gt", gt), ("C_rec", rec), (f"rec > {p_hat:g}", (rec > np.float64(p_hat)).astype(np.float32))]
    wide = n * n + (n - 1)
    left, right, top, bottom, gap = 1.3, 1.9, 1.0, 0.45, 0.2
    pw = _style.FULL_WIDTH - left - right
    ph = pw * n / wide
    fig = plt.figure(figsize=(_style.FULL_WIDTH, top + bottom + 3 * ph + 2 * gap), dpi=_style.DPI)
    axes = [row[0] for row in _style.grid_axes(fig, 3, 1, left, right, bottom, top, 0.0, gap)]
    cmap = plt.get_cmap("gray").with_extremes(bad="white")
    centres = [k * (n + 1) + (n - 1) / 2 for k in range(n)]
    im = None
    for ax, (name, arr) in zip(axes, rows):
        mosaic = np.full((n, wide), np.nan, dtype=np.float64)
        for k in range(n):
            mosaic[:, k * (n + 1) : k * (n + 1) + n] = arr[:, :, k].T
        im = ax.imshow(mosaic, origin="lower", cmap=cmap, vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_yticks([])
        ax.set_ylabel(name)
        ax.set_xticks(centres, [f"z{k}" for k in range(n)] if ax is axes[0] else [])
        ax.tick_params(length=0, labeltop=ax is axes[0], labelbottom=False)
        for s in ax.spines.values():
            s.set_visible(False)
    cax = fig.add_axes(
        (
            (_style.FULL_WIDTH - right + 0.3) / _style.FULL_WIDTH,
            bottom / fig.get_figheight(),
            0.22 / _style.FULL_WIDTH,
            3 * ph / fig.get_figheight(),
        )
    )
    fig.colorbar(im, cax=cax, label="occupancy probability (dimensionless)")
    fig.suptitle(title, y=1 - 0.15 / fig.get_figheight(), va="top")
    return _save(fig, path, producer)


def write_metric_ply(path: Path, centers: np.ndarray, values: np.ndarray, metric: str, prov: dict) -> int:
    """Cuboid centres with a finite value, coloured by it (viridis), plus the raw value."""
    import matplotlib

    from mapqual.formats.clouds.ply import write_ply
    from mapqual.formats.clouds.reader import provenance_line

    v = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(v)
    c, v = centers[keep], v[keep]
    span = (v.max() - v.min()) if v.size else 0.0
    t = (v - v.min()) / span if span > 0 else np.zeros_like(v)
    rgb = (
        (matplotlib.colormaps["viridis"](t)[:, :3] * 255).round().astype(np.uint8)
        if v.size
        else np.zeros((0, 3), np.uint8)
    )
    vertex = {
        "x": c[:, 0].astype(np.float32),
        "y": c[:, 1].astype(np.float32),
        "z": c[:, 2].astype(np.float32),
        "red": rgb[:, 0],
        "green": rgb[:, 1],
        "blue": rgb[:, 2],
        "value": v.astype(np.float32),
    }
    comments = [
        f"mapqual cuboid centres coloured by {metric} (viridis, min {v.min() if v.size else 0:g} max "
        f"{v.max() if v.size else 0:g})",
        "mapqual " + provenance_line(prov),
    ]
    write_ply(path, {"vertex": vertex}, comments=comments)
    return int(keep.sum())
