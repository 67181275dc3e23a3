"""Maps: one reader for every map file (OctoMap ``.ot``/``.bt``, mapqual's ``.npz`` grid).

``read_map(path)`` returns the map as a dense `VoxelGrid` whatever the file: an OctoMap
``.ot`` (log-odds tree) or ``.bt`` (max-likelihood tree, read as the clamping log-odds), or
mapqual's dense ``.npz`` grid. Every command that takes a map (``eval-metrics``,
``extract-cuboids``, ``plan-nbv``, ``predict-quality``) reads it here, so they accept the
same files and word a wrong one the same way; ``option`` (``"--map"``) names the flag in
messages. The suffixes come from the kinds table (`mapqual.formats.kinds.MAP_SUFFIXES`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.grid import VoxelGrid
from mapqual.formats.kinds import MAP_SUFFIXES


def _where(path: Path, option: str | None) -> str:
    return f"{option} {path}" if option else str(path)


def map_suffix(path: str | Path, option: str | None = None) -> str:
    """The (lower-case) suffix of a map file name: ``.ot``, ``.bt`` or ``.npz``.

    Raises `FormatError` for any other, naming ``option`` (e.g. ``"-o"``) when given.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MAP_SUFFIXES:
        raise FormatError(
            f"{_where(p, option)}: unknown map format {suffix!r}; expected .ot (OctoMap log-odds), "
            ".bt (OctoMap binary) or .npz (dense grid)"
        )
    return suffix


def read_map(
    path: str | Path, option: str | None = None, warn: Callable[[str], None] | None = None
) -> VoxelGrid:
    """A map file as a dense `VoxelGrid` (``.npz`` as stored, ``.ot``/``.bt`` as log-odds).

    ``option`` names the flag the path came from in messages; ``warn`` (e.g. the CLI's
    warning printer) is told about bytes after an OctoMap tree, which are ignored.
    """
    p = Path(path)
    suffix = map_suffix(p, option)
    if suffix == ".npz":
        from mapqual.formats.products.cuboid_file import is_cuboids_file
        from mapqual.formats.products.grid_npz import load_grid_npz

        if is_cuboids_file(p):
            raise ConfigError(
                f"{_where(p, option)}: is a cuboids file, not a map "
                "(eval-metrics and extract-cuboids take it as --reference)"
            )
        return load_grid_npz(p)
    from mapqual.formats.octomap.tree_files import read_octree

    grid = read_octree(p)
    if warn is not None and grid.metadata.get("trailing_bytes"):
        warn(
            f"{_where(p, option)}: {grid.metadata['trailing_bytes']} bytes after the OctoMap tree ignored "
            "(a damaged file, or several trees in one file?)"
        )
    return grid
