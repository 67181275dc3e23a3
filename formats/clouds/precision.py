"""How finely a cloud file stores its coordinates, and the warning when that is coarser than the voxels.

float32 has 24 significant bits: at |x| ≈ 551 152 m (a UTM easting) consecutive values are
6.25 cm apart (``np.spacing(np.float32(551152))``), so a float32 PCD, PLY or KITTI ``.bin``
exported in map coordinates has already snapped its points to a 6 cm lattice; no transform
applied after reading brings the digits back. `coordinate_dtype` reads the stored type from
the header (KITTI is always float32; LAS/LAZ, E57, text files are treated as exact), and
`quantisation_warning` says so when the step at the cloud's largest |coordinate| exceeds
``res / 4`` (docs/real-data.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError

_HEAD = 1 << 20  # bytes read for a header (PCD and PLY headers are a few hundred)


def coordinate_dtype(path: str | Path, fmt: str) -> np.dtype | None:
    """The narrowest type of the file's x, y, z when the format stores floats of a fixed width
    (PCD, PLY: their header; KITTI ``.bin``: float32); None for the other formats."""
    if fmt == "kitti":
        return np.dtype(np.float32)
    if fmt not in ("pcd", "ply"):
        return None
    with open(path, "rb") as fh:
        head = fh.read(_HEAD)
    try:
        if fmt == "pcd":
            from mapqual.formats.clouds.pcd import _layout, _parse_header

            names, dtypes, _, _ = _layout(_parse_header(head, Path(path))[0], Path(path))
            types = [dt for n, dt in zip(names, dtypes) if n in ("x", "y", "z")]
        else:
            from mapqual.formats.clouds.ply import _parse_header as _ply_header

            _, elements, _, _ = _ply_header(head, Path(path))
            props: list = next((props for name, _, props in elements if name == "vertex"), [])
            types = [np.dtype(p[1]) for p in props if p[0] in ("x", "y", "z") and p[2] is None]
    except FormatError:  # the reader refuses such a file itself
        return None
    if not types:
        return None
    return min(types, key=lambda dt: (dt.kind != "f", dt.itemsize))


def coordinate_step(points: np.ndarray, dtype: np.dtype | None) -> float | None:
    """The spacing of ``dtype`` floats at the cloud's largest |coordinate| (None: not a float32/16 file)."""
    if dtype is None or dtype.kind != "f" or dtype.itemsize >= 8 or len(points) == 0:
        return None
    max_abs = float(np.max(np.abs(points)))
    return float(np.spacing(dtype.type(max_abs)))


def quantisation_warning(
    name: str, points: np.ndarray, dtype: np.dtype | None, res: float, more: int = 0
) -> str | None:
    """A warning when the file's coordinate step exceeds ``res / 4``, else None (``more``:
    how many other files of the same source have the same problem)."""
    step = coordinate_step(points, dtype)
    if step is None or step <= res / 4:
        return None
    max_abs = float(np.max(np.abs(points)))
    name = name if not more else f"{name} (and {more} more file{'s' if more > 1 else ''})"
    return (
        f"{name}: coordinates stored as {dtype} reach |{max_abs:.0f}| m, where {dtype} values are "
        f"{step * 100:.3g} cm apart, coarser than res/4 = {res / 4 * 100:.3g} cm: the points were snapped "
        "to that lattice when the file was written, and shifting them after reading cannot restore the "
        "digits. Re-export the cloud recentred (relative to a local origin) or as float64 / LAS, and give "
        "the origin back as a translation (build-reference --frame-transform, build-map --transform; "
        "float64) with --recentre auto or the reference's FILE, so the grid records the survey's shift"
    )


class CoordinateSteps:
    """What a scan source collects while it reads cloud files: per file, the largest
    |coordinate| and the stored type; `warning` then says once, for the coarsest file, when the
    step exceeds ``res / 4`` (build-map knows the resolution only after the source is read)."""

    def __init__(self) -> None:
        self.files: list[tuple[str, np.ndarray, np.dtype]] = []  # name, (1, 3) largest |x|,|y|,|z|, dtype

    def add(self, path: str | Path, fmt: str, points: np.ndarray) -> None:
        dtype = coordinate_dtype(path, fmt)
        if dtype is not None and len(points):
            self.files.append((str(path), np.abs(points).max(axis=0, keepdims=True), dtype))

    def warning(self, res: float) -> str | None:
        coarse = [
            (step, name, pts, dt)
            for name, pts, dt in self.files
            if (step := coordinate_step(pts, dt)) is not None and step > res / 4
        ]
        if not coarse:
            return None
        _, name, pts, dt = max(coarse, key=lambda c: c[0])
        return quantisation_warning(name, pts, dt, res, more=len({c[1] for c in coarse}) - 1)
