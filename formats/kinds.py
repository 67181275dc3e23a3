"""One table of the file kinds mapqual reads: suffix (and content) -> kind, reader, describer.

Every place that decides what a path is asks this table: the scan-source registry
(`mapqual.formats.sources.registry.detect_kind`), ``mapqual info`` (`describe_file`), the
reference sources (`mapqual.formats.clouds.reference_sources.source_kind`) and the map
reader (`mapqual.formats.products.maps.read_map`), and ``mapqual report`` takes its bag and
OctoMap suffixes from it. The ``cloud`` and ``mesh`` kinds take their suffixes from
`mapqual.formats.clouds.cloud_formats` (one row per cloud format: suffixes, reader, writer),
the leaf the cloud and mesh readers share with this table: a new cloud format is one row
there plus its module under ``formats/clouds/``.

A kind names its functions as ``"module:function"`` strings, imported only when called
(`load`), so importing this module stays cheap. The modules it names never import it (that
would close a cycle, tests/test_layers.py follows the strings); the dispatchers that use
the table (registry, reference sources, `read_map`) import it and are named by no kind.

Two suffixes are shared, and the file's content decides (``sniff``, checked in table order,
the kind without a sniff being the fallback):

* ``.mcap``: a mapqual scan log (its MCAP header names ``mapqual-scanlog``) or else a bag;
* ``.ply``: a mesh when the header declares a non-empty ``face`` element, else a cloud.

Folders: a ROS 2 bag folder holds ``metadata.yaml``, a tiled map (``build-map --tile``)
``index.json`` (for scan sources that folder is not a candidate); any other folder is a folder of
clouds: per-scan clouds placed by a trajectory when it holds one (or ``--pose tum:|kitti:``
is given), else cloud files with their own poses (`mapqual.formats.sources.cloud_source`
decides; a world folder, for the reference builder, is decided there).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mapqual.core.base.errors import FormatError
from mapqual.formats.clouds.cloud_formats import (  # noqa: F401  (re-exported)
    CLOUD_FORMATS,
    CLOUD_SUFFIX_FORMATS,
    CLOUD_SUFFIXES,
    MESH_SUFFIXES,
    CloudFormat,
)


@dataclass(frozen=True)
class FileKind:
    """One kind of file: how to recognise it and which functions read and describe it."""

    name: str
    suffixes: tuple[str, ...]  # lower case, with the dot; () for folder-only kinds
    what: str  # for messages: "describing {what} needs ..."
    reader: str | None = None  # "module:function"(path) -> the file's content
    describer: str | None = None  # "module:function"(path) -> JSON-ready dict
    opener: str | None = None  # scan sources: "module:function"(path, IngestOptions) -> ScanSource
    sniff: tuple[str, str] | None = None  # (suffix, "module:function"(path) -> bool) for a shared suffix
    folder: bool = False  # folders can be of this kind
    marker: str | None = None  # ... when they hold this file (None: any folder)
    tagged: bool = True  # describe_file puts "path" and "kind" first (the describer's own kind kept)


_KINDS = (
    FileKind(
        "scanlog",
        (".mcap",),
        "scan logs",
        describer="mapqual.formats.recordings.scanlog:describe_scanlog",
        opener="mapqual.formats.recordings.scanlog:ScanLog",
        sniff=(".mcap", "mapqual.formats.recordings.scanlog:is_scanlog"),
        tagged=False,
    ),
    FileKind(
        "bag",
        (".bag", ".mcap", ".db3"),
        "bags",
        describer="mapqual.formats.recordings.bags:describe_bag",
        opener="mapqual.formats.sources.bag_source:open_bag_source",
        folder=True,
        marker="metadata.yaml",
        tagged=False,
    ),
    FileKind(
        "graph",
        (".graph", ".log"),
        "scan graphs",
        describer="mapqual.formats.octomap.graph:describe_graph",
        opener="mapqual.formats.octomap.graph:open_graph_source",
    ),
    FileKind(
        "tiled-map",  # build-map --tile: index.json + one .ot per tile (mapqual.formats.products.tiled_map)
        (),
        "tiled maps",
        reader="mapqual.formats.products.tiled_map:read_tiled_map",
        describer="mapqual.formats.products.tiled_map:describe_tiled_map",
        folder=True,
        marker="index.json",
        tagged=False,
    ),
    FileKind(
        "folder",
        (),
        "a folder of scans",
        describer="mapqual.formats.sources.cloud_source:describe_folder",
        opener="mapqual.formats.sources.cloud_source:open_folder",
        folder=True,
    ),
    FileKind(
        "octomap",
        (".ot", ".bt"),
        "OctoMap files",
        reader="mapqual.formats.octomap.tree_files:read_octree",
        describer="mapqual.formats.octomap.tree_files:describe_octree",
    ),
    FileKind(
        "grid",  # mapqual's .npz files: occupancy / reference grids, stats grids, cuboids
        (".npz",),
        "grids",
        reader="mapqual.formats.products.grid_npz:load_grid_npz",
        describer="mapqual.formats.products.npz_files:describe_npz",
        tagged=False,
    ),
    FileKind(
        "mesh",
        MESH_SUFFIXES,
        "meshes",
        reader="mapqual.formats.clouds.meshes:read_mesh",
        describer="mapqual.formats.clouds.meshes:describe_mesh",
        sniff=(".ply", "mapqual.formats.kinds:ply_has_faces"),
    ),
    FileKind(
        "cloud",
        CLOUD_SUFFIXES,
        "point clouds",
        reader="mapqual.formats.clouds.reader:read_cloud",
        describer="mapqual.formats.clouds.reader:describe_cloud",
        opener="mapqual.formats.sources.cloud_source:open_cloud_source",
    ),
)
KINDS: dict[str, FileKind] = {k.name: k for k in _KINDS}

SCAN_SOURCE_KINDS = tuple(k.name for k in _KINDS if k.opener)  # scanlog, bag, graph, folder, cloud
MAP_KINDS = ("octomap", "grid", "tiled-map")  # what `read_map` reads
MAP_SUFFIXES = (".ot", ".bt", ".npz")  # the order messages and --help name them in


def ply_has_faces(path: str | Path) -> bool:
    """Read the PLY header: a mesh when it declares a non-empty ``face`` element."""
    with open(path, "rb") as fh:
        head = fh.read(64 * 1024)
    end = head.find(b"end_header")
    for line in head[: end if end >= 0 else len(head)].decode("ascii", "replace").splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] == "element" and parts[1] == "face":
            return parts[2].isdigit() and int(parts[2]) > 0
    return False


def load(spec: str) -> Callable | None:
    """The function a ``"module:function"`` spec names, imported now; None when the module
    itself is not installed (a module failing on a missing dependency of its own raises)."""
    module, _, name = spec.partition(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name == module:
            return None
        raise
    return getattr(mod, name)


def detect(path: str | Path, among: tuple[str, ...] | None = None) -> str | None:
    """The kind of an existing ``path`` (restricted to the kinds ``among``), or None.

    Files by suffix; a suffix several kinds share is settled by content (``sniff``). Folders
    by their marker file. Never by guessing: an unknown suffix is None.
    """
    p = Path(path)
    kinds = [k for k in _KINDS if among is None or k.name in among]
    if p.is_dir():
        for k in kinds:
            if k.folder and (k.marker is None or (p / k.marker).exists()):
                return k.name
        return None
    suffix = p.suffix.lower()
    for k in kinds:
        if suffix not in k.suffixes:
            continue
        if k.sniff is None or k.sniff[0] != suffix:
            return k.name
        sniff = load(k.sniff[1])
        if sniff is not None and sniff(p):
            return k.name
    return None


def _tag(kind: str, path, desc: dict) -> dict:
    """``path`` and ``kind`` first; a reader's own different ``kind`` is kept as ``<kind>_kind``."""
    desc = dict(desc)
    own = desc.pop("kind", kind)
    desc.pop("path", None)
    out = {"path": str(path), "kind": kind}
    if own != kind:
        out[f"{kind}_kind"] = own
    out.update(desc)
    return out


def describe_file(path: str | Path) -> dict:
    """A JSON-serialisable description of any file mapqual reads (``mapqual info``)."""
    p = Path(path)
    if not p.exists():
        raise FormatError(f"{p}: no such file or folder")
    kind = detect(p)
    if kind is None:
        raise FormatError(
            f"{p}: unknown file type {p.suffix.lower()!r}; mapqual describes bags (.bag/.mcap/.db3/ROS 2 "
            "folders), scan logs, clouds, meshes, OctoMap .bt/.ot, grids .npz and scan graphs .graph/.log"
        )
    k = KINDS[kind]
    assert k.describer is not None  # every kind has one (tests/formats/test_kinds.py)
    module = k.describer.partition(":")[0]
    describer = load(k.describer)
    if describer is None:
        raise FormatError(
            f"{p}: describing {k.what} needs {module}, which is not available in this installation"
        )
    desc = describer(p)
    return _tag(kind, p, desc) if k.tagged else desc
