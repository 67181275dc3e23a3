"""What wrote an existing file: an output replaces only a file of the same kind that mapqual wrote.

Commands that write single files (build-map, convert, build-reference, stats, ingest,
extract-cuboids, simulate, the pictures) call `check_replaceable` before their work: a file
already at the output path is replaced only when mapqual wrote it, as that kind of output
(a stats grid does not replace a map, a scan log does not replace someone's recording, a
preview does not replace a photograph). The kinds are read cheaply from the file itself:

* ``.npz``: the ``format`` its ``meta`` names (``mapqual-grid``, ``mapqual-stats``,
  ``mapqual-cuboids``);
* ``.ot``/``.bt``: the ``# mapqual-provenance`` header comment (``mapqual-octomap``);
* ``.mcap``: a scan log's MCAP header (``mapqual-scanlog``); a simulated bag (``.mcap``,
  ``.bag`` or a ROS 2 bag folder) by the provenance in its ``BAG.json`` sidecar
  (``mapqual-bag``);
* ``.csv``/``.parquet`` tables: the ``NAME.csv.json`` sidecar naming the CSV's header row
  (or an older CSV's ``# mapqual:`` first line) / the footer metadata (``mapqual-table``);
  a table output also replaces a sidecar only when it is a mapqual table's;
* pictures: ``mapqual`` in their metadata (``mapqual-picture``);
* point clouds (``.ply``, ``.pcd``, ``.las``, ``.laz``; convert's occupied-voxel export):
  ``mapqual`` in the header (the PLY/PCD provenance comment, LAS's generating software)
  (``mapqual-cloud``);
* reports (``.html``): the ``mapqual-provenance`` block (``mapqual-report``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from mapqual.core.base.errors import ConfigError

_PROBE = 1 << 16


def _head(path: Path) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(_PROBE)
    except OSError:
        return b""


def _head_tail(path: Path) -> bytes:
    try:
        with open(path, "rb") as fh:
            head = fh.read(_PROBE)
            size = os.fstat(fh.fileno()).st_size
            if size > 2 * _PROBE:
                fh.seek(size - _PROBE)
            return head + fh.read(_PROBE)
    except OSError:
        return b""


def _parquet_footer(path: Path) -> bytes:
    """A Parquet file's footer (its schema and key/value metadata): its length is in the 4
    bytes before the closing ``PAR1``."""
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size < 12:
                return b""
            fh.seek(size - 8)
            tail = fh.read(8)
            if tail[4:] != b"PAR1":
                return b""
            n = int.from_bytes(tail[:4], "little")
            fh.seek(max(0, size - 8 - n))
            return fh.read(min(n, size - 8))
    except OSError:
        return b""


def _bag_sidecar(path: Path) -> str | None:
    side = Path(str(path) + ".json")
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict):
        return None
    prov = meta.get("provenance")
    producer = prov.get("producer") if isinstance(prov, dict) else meta.get("producer")
    return "mapqual-bag" if isinstance(producer, str) and producer.startswith("mapqual") else None


def file_kind(path: str | os.PathLike) -> str | None:
    """The kind of mapqual output at ``path`` (see the module docstring); None when mapqual
    did not write it (or it cannot be read)."""
    p = Path(path)
    if p.is_dir():
        return _bag_sidecar(p) if (p / "metadata.yaml").is_file() else None
    sfx = p.suffix.lower()
    if sfx == ".npz":
        from mapqual.formats.files.text_file import npz_format

        fmt = npz_format(p)
        return fmt if isinstance(fmt, str) and fmt.startswith("mapqual-") else None
    if sfx in (".ot", ".bt"):
        from mapqual.formats.octomap.tree_files import PROVENANCE_TAG

        return "mapqual-octomap" if PROVENANCE_TAG.encode() in _head(p) else None
    if sfx == ".mcap":
        from mapqual.formats.recordings.scanlog import is_scanlog

        return "mapqual-scanlog" if is_scanlog(p) else _bag_sidecar(p)
    if sfx == ".bag":
        return _bag_sidecar(p)
    if sfx == ".csv":
        from mapqual.formats.products.study_table import is_table_csv

        return "mapqual-table" if is_table_csv(p) else None
    if sfx == ".parquet":
        return "mapqual-table" if b"mapqual" in _parquet_footer(p) else None
    if sfx in CLOUD_OUTPUT_SUFFIXES:  # PLY/PCD/XYZ provenance comment, LAS software: in the header
        return "mapqual-cloud" if b"mapqual" in _head(p)[:4096] else None
    from mapqual.formats.files.pictures import PICTURE_SUFFIXES

    if sfx in PICTURE_SUFFIXES:
        return "mapqual-picture" if b"mapqual" in _head_tail(p) else None
    if sfx in (".html", ".htm"):  # `mapqual report`: its provenance block closes the page
        return "mapqual-report" if b'id="mapqual-provenance"' in _head_tail(p) else None
    return None


def check_replaceable(path: str | os.PathLike, option: str, kinds: str | tuple[str, ...]) -> None:
    """ConfigError unless nothing is at ``path`` or mapqual wrote it as one of ``kinds``."""
    p = Path(path)
    kinds = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    if "mapqual-table" in kinds and p.suffix.lower() == ".csv":
        _check_table_sidecar(p, option)
    if not p.exists() and not p.is_symlink():
        return
    found = file_kind(p)
    if found in kinds:
        return
    what = "was not written by mapqual" if found is None else f"is a {found} file"
    raise ConfigError(
        f"{option} {p}: exists and {what}; refusing to replace it with a {kinds[0]} file "
        "(delete it first or choose another name)"
    )


def _check_table_sidecar(path: Path, option: str) -> None:
    """A CSV table output writes ``NAME.csv.json`` too: refuse when one is there that is not
    a mapqual table's sidecar."""
    from mapqual.core.base.errors import FormatError
    from mapqual.formats.products.study_table import read_table_sidecar, table_sidecar

    side = table_sidecar(path)
    if not side.exists() and not side.is_symlink():
        return
    try:
        ok = side.is_file() and read_table_sidecar(path) is not None
    except FormatError:
        ok = False
    if not ok:
        raise ConfigError(
            f"{option} {path}: its sidecar {side} exists and was not written by mapqual for a table; "
            "refusing to replace it (delete it first or choose another name)"
        )


MAP_KINDS = {".npz": "mapqual-grid", ".ot": "mapqual-octomap", ".bt": "mapqual-octomap"}
CLOUD_OUTPUT_SUFFIXES = (".ply", ".pcd", ".las", ".laz", ".xyz")  # the clouds convert exports


def check_replaceable_map(path: str | os.PathLike, option: str) -> None:
    """`check_replaceable` for a map or grid output (kind by suffix: .npz grid, .ot/.bt OctoMap)."""
    check_replaceable(path, option, MAP_KINDS.get(Path(path).suffix.lower(), "mapqual-grid"))
