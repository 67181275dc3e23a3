"""Figures of eval-metrics and show-cuboid (matplotlib, Agg): heat maps per z layer, the
metric distributions over U_occ (thesis Fig. 4.4), the correlation matrix (Fig. 4.5), one
cuboid's gt / rec / thresholded slices (Fig. 3.2), and the coloured PLY of cuboid centres.

Imported only by the commands (matplotlib loads inside the functions).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, producer: str) -> Path:
    from mapqual_cli import ui

    fig.text(0.995, 0.005, producer, ha="right", va="bottom", fontsize=6, color="0.4")
    ui.save_picture(fig, path, producer, dpi=110)
    _plt().close(fig)
    return path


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
    (titled with its height range in metres when ``cuboid`` is given)."""
    plt = _plt()
    out = []
    lo = index.min(axis=0)
    hi = index.max(axis=0)
    nx, ny = int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)
    layers = np.arange(lo[2], hi[2] + 1)
    cols = min(len(layers), 4)
    rows = -(-len(layers) // cols)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
    for c in columns:
        v = np.asarray(table[c], dtype=np.float64)
        fin = v[np.isfinite(v)]
        if not fin.size:
            continue
        vmin, vmax = float(fin.min()), float(fin.max())
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols + 0.8, 3.0 * rows + 0.6), squeeze=False)
        for ax in axes.ravel()[len(layers) :]:
            ax.axis("off")
        im = None
        for ax, iz in zip(axes.ravel(), layers):
            img = np.full((ny, nx), np.nan)
            sel = index[:, 2] == iz
            img[index[sel, 1] - lo[1], index[sel, 0] - lo[0]] = v[sel]
            im = ax.imshow(
                img,
                origin="lower",
                cmap=cmap,
                vmin=vmin,
                vmax=vmax,
                interpolation="nearest",
                extent=(lo[0] - 0.5, hi[0] + 0.5, lo[1] - 0.5, hi[1] + 0.5),
            )
            height = (
                ""
                if cuboid is None
                else f", z {iz * cuboid + z_offset:g}..{(iz + 1) * cuboid + z_offset:g} m"
            )
            ax.set_title(f"layer iz = {iz}{height}", fontsize=9)
            ax.set_xlabel("ix", fontsize=8)
            ax.set_ylabel("iy", fontsize=8)
            ax.tick_params(labelsize=7)
        fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label=c)
        fig.suptitle(f"{c} per cuboid (grey: not applicable)", fontsize=11)
        safe = c.replace("@", "_at_")
        out.append(_save(fig, folder / f"heatmap_{safe}.png", producer))
    return out


def distributions(
    table: dict,
    sel: np.ndarray,
    columns: list[str],
    n_rec: np.ndarray,
    n_gt: np.ndarray,
    path: Path,
    producer: str,
) -> Path:
    """Histograms over the selected (observed U_occ) cuboids; n_rec = 0 in blue (Fig. 4.4)."""
    plt = _plt()
    items = [(c, np.asarray(table[c], dtype=np.float64)) for c in columns] + [
        ("n_rec", n_rec),
        ("n_gt", n_gt),
    ]
    cols = min(len(items), 4)
    rows = -(-len(items) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.6 * rows), squeeze=False)
    zero = sel & (n_rec == 0)
    rest = sel & (n_rec > 0)
    for ax, (name, v) in zip(axes.ravel(), items):
        a, b = v[zero], v[rest]
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        both = np.concatenate([a, b])
        if both.size:
            lo, hi = float(both.min()), float(both.max())
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 21)
            ax.hist(
                [a, b],
                bins=bins,
                stacked=True,
                color=["tab:blue", "tab:orange"],
                label=["n_rec = 0", "n_rec > 0"],
            )
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(items) :]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=7)
    fig.suptitle(f"metric distributions over observed U_occ cuboids ({int(sel.sum())})", fontsize=11)
    fig.tight_layout(rect=(0, 0.02, 1, 0.95))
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
    fig, ax = plt.subplots(figsize=(1.0 + 0.8 * len(columns), 0.6 + 0.7 * len(columns)))
    im = ax.imshow(C, vmin=-1, vmax=1, cmap="coolwarm")
    ax.set_xticks(range(len(columns)), columns, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(columns)), columns, fontsize=8)
    for i in range(len(columns)):
        for j in range(len(columns)):
            if np.isfinite(C[i, j]):
                ax.text(j, i, f"{C[i, j]:.2f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.set_title(f"correlation over {X.shape[0]} observed U_occ cuboids with n_rec > 0", fontsize=9)
    fig.tight_layout()
    _save(fig, path, producer)
    return {
        "columns": columns,
        "cuboids": int(X.shape[0]),
        "pearson": np.where(np.isfinite(C), C, np.nan).tolist(),
    }


def cuboid_slices(
    gt: np.ndarray, rec: np.ndarray, p_hat: float, path: Path, title: str, producer: str
) -> Path:
    """Rows gt / rec / rec > p̂, one column per z slice (thesis Fig. 3.2); black free, white occupied."""
    plt = _plt()
    n = gt.shape[0]
    fig, axes = plt.subplots(3, n, figsize=(1.2 * n + 1.2, 4.2), squeeze=False)
    rows = [("C_gt", gt), ("C_rec", rec), (f"rec > {p_hat:g}", (rec > np.float64(p_hat)).astype(np.float32))]
    im = None
    for r, (name, arr) in enumerate(rows):
        for k in range(n):
            ax = axes[r, k]
            im = ax.imshow(
                arr[:, :, k].T, origin="lower", cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest"
            )
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"z{k}", fontsize=8)
            if k == 0:
                ax.set_ylabel(name, fontsize=8)
    fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label="occupancy probability (grey = unknown)")
    fig.suptitle(title, fontsize=9)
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
