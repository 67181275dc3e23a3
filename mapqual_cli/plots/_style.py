"""What every figure shares: the Agg backend, sizes for a full-width page (~1400 px), units of
the metrics and statistics for axis and colourbar labels, and the one save routine.

Speed (issue 22): figures are laid out once with fixed margins (no ``tight_layout`` or
constrained layout, which re-measure every text), PNGs are written at 100 dpi with a modest
zlib level (3: about as small as the default 6, in half the time), and sheets drawn for
several columns reuse one figure (`mapqual_cli.plots.metrics.heatmaps`).
"""

from __future__ import annotations

from pathlib import Path

FULL_WIDTH = 14.0  # inches: 1400 px at DPI, the report's full width
DPI = 100
PNG_COMPRESS_LEVEL = 3
_RC = {
    "font.size": 11,
    "axes.titlesize": 11,
    "axes.labelsize": 11,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "legend.fontsize": 10,
    "figure.titlesize": 13,
    "image.interpolation": "nearest",
}

# Units of the metric columns (by head, before the first '@') and of the statistics
METRIC_UNITS = {
    "cov": "dimensionless",
    "acc": "dimensionless",
    "fscore": "dimensionless",
    "kap": "dimensionless",
    "ahd": "m",
    "ahd_dkl": "dimensionless",
    "dkl": "nats",
    "wd_occ": "voxel²",  # the cost is the squared distance of voxel indices (docs/quality.md)
    "wd_free": "voxel²",
    "uwd_occ": "voxel²",
    "uwd_free": "voxel²",
    "l1": "voxels",
    "n_rec": "voxels",
    "n_gt": "voxels",
}
STAT_UNITS = {
    "n_obs": "scans",
    "n_hits": "scans",
    "r_min": "m",
    "r_mean": "m",
    "r_max": "m",
    "n_omega": "sectors",
    "sigma_theta": "dimensionless",
}


def pyplot():
    """matplotlib.pyplot on the Agg backend, with the package's font sizes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.style

    matplotlib.style.use(_RC)  # rcParams.update, typed for a plain dict of settings
    return plt


def unit_of(column: str) -> str | None:
    """The unit of a metric or statistic column (``ahd@0.8`` → ``m``), None when unknown."""
    name = str(column)
    if name.startswith("predicted_"):
        name = name[len("predicted_") :]
    head = name.split("@")[0].lower()
    return METRIC_UNITS.get(head) or STAT_UNITS.get(head)


def with_unit(label: str, column: str | None = None) -> str:
    """``label (unit)`` for the unit of ``column`` (default: the label itself), unless the
    label already names one in brackets."""
    unit = unit_of(column if column is not None else label)
    if unit is None or label.rstrip().endswith(")"):
        return label
    return f"{label} ({unit})"


def figure(width: float, height: float):
    """A figure of the given size (inches) with no automatic layout; returns (fig, plt)."""
    plt = pyplot()
    return plt.figure(figsize=(width, height), dpi=DPI), plt


def save(fig, path, producer: str, footer: str | None = None, close: bool = True, **savefig_kw) -> Path:
    """Write ``fig`` atomically with its provenance (`mapqual_cli.ui.save_picture`), a grey footer
    naming the producer; PNGs at `DPI` with zlib level `PNG_COMPRESS_LEVEL`."""
    from mapqual_cli import ui

    path = Path(path)
    if footer is not None:
        fig.text(0.995, 0.004, footer, ha="right", va="bottom", fontsize=8, color="0.4")
    if path.suffix.lower() == ".png":
        savefig_kw.setdefault("pil_kwargs", {"compress_level": PNG_COMPRESS_LEVEL})
    savefig_kw.setdefault("dpi", DPI)
    description = savefig_kw.pop("description", None)
    ui.save_picture(fig, path, producer, description, **savefig_kw)
    if close:
        pyplot().close(fig)
    return path


def fixed_margins(
    fig,
    left: float = 1.0,
    right: float = 0.3,
    bottom: float = 0.9,
    top: float = 0.8,
    wspace=0.25,
    hspace=0.45,
) -> None:
    """``subplots_adjust`` with margins in inches (fixed: no text measuring, unlike tight_layout)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h, wspace=wspace, hspace=hspace
    )


def grid_axes(
    fig, rows: int, cols: int, left: float, right: float, bottom: float, top: float, hgap: float, vgap: float
):
    """rows × cols axes at fixed positions (margins and gaps in inches), row 0 at the top.
    Returns a list of rows, each a list of axes."""
    w, h = fig.get_size_inches()
    pw = (w - left - right - hgap * (cols - 1)) / cols
    ph = (h - bottom - top - vgap * (rows - 1)) / rows
    return [
        [
            fig.add_axes(
                ((left + c * (pw + hgap)) / w, (bottom + (rows - 1 - r) * (ph + vgap)) / h, pw / w, ph / h)
            )
            for c in range(cols)
        ]
        for r in range(rows)
    ]


def metric_label(column: str) -> str:
    """``cov@0.8@0.05`` → ``COV p̂=0.8 d_r=0.05``, ``wd_occ`` → ``WD_occ``."""
    head, *params = str(column).split("@")
    base, *rest = head.split("_")
    name = base.upper() + ("_" + "_".join(rest) if rest else "")
    if len(params) >= 1:
        name += f" p̂={params[0]}"
    if len(params) >= 2:
        name += f" d_r={params[1]}"
    return name
