"""Scan sources: every input that yields `Scan`s, chosen from the path by the kinds table.

Every command that consumes scans calls ``open_scan_source(path, options)``. A source is
an iterable of `Scan` (points already in the fixed frame, float32, no-returns dropped)
that also fills an `IngestSummary` as it goes (scans/points read, kept, dropped and why).

Kinds (``detect_kind``): ``scanlog`` (mapqual's MCAP scan log), ``bag`` (ROS1 .bag, ROS2
bag folder, bare .mcap), ``graph`` (OctoMap .graph / .log scan graph), ``folder`` (a
folder of per-scan clouds plus a trajectory file, or of cloud files with their own poses),
``cloud`` (one PCD/PLY/LAS/LAZ/E57/PTS/PTX/XYZ/KITTI file, a scan per station:
`mapqual.formats.sources.cloud_source`). Each kind's opener is named in
`mapqual.formats.kinds` (``FileKind.opener``) and imported only when a source of that kind
is opened; the shared types live in `mapqual.formats.sources.base` (re-exported here), so
no source module imports this registry back.
"""

from __future__ import annotations

from pathlib import Path

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.formats.kinds import KINDS, SCAN_SOURCE_KINDS, detect, load
from mapqual.formats.sources.base import IngestOptions, IngestSummary, Opener, ScanSource

__all__ = [
    "OPENERS",
    "IngestOptions",
    "IngestSummary",
    "Opener",
    "ScanSource",
    "detect_kind",
    "open_scan_source",
]

# kind -> "module:function" of its opener(path, IngestOptions) -> ScanSource, from the kinds table
OPENERS: dict[str, str] = {name: str(KINDS[name].opener) for name in SCAN_SOURCE_KINDS}


def detect_kind(path: Path) -> str:
    """Which kind of scan source a path is (by suffix and content, never by guessing)."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such file or folder")
    kind = detect(path, (*SCAN_SOURCE_KINDS, "mesh"))
    if kind == "mesh":
        raise FormatError(
            f"{path}: is a mesh (it declares faces), not a scan; build-reference and eval-metrics "
            "--reference take meshes"
        )
    if kind is None:
        raise FormatError(
            f"{path}: unknown scan source type {path.suffix.lower()!r}; expected a scan log or bag (.mcap), "
            "a ROS1 .bag, a ROS2 bag folder, an OctoMap .graph/.log, a point-cloud file "
            "(.pcd/.ply/.las/.laz/.e57/.ptx/.xyz/.bin ...) or a folder of clouds"
        )
    return kind


def open_scan_source(
    path: str | Path, options: IngestOptions | None = None, res: float | None = None
) -> ScanSource:
    """Open any scan source; raises `FormatError` naming the file when it cannot.

    The source gets its ``recentring`` (``--recentre``, `mapqual.formats.clouds.georef`;
    ``res``: the map's resolution, for auto's key-range rule), applied by its `ScanPipeline`;
    ``src.recentring.record()`` is the ``georef`` record of what it yielded."""
    path = Path(path)
    kind = detect_kind(path)
    options = options or IngestOptions()
    if options.origin is not None and kind not in ("cloud", "folder"):
        raise ConfigError(
            f"{path}: --origin applies to point-cloud files and folders; a {kind} brings its sensor poses "
            "(choose them with --pose)"
        )
    if options.deskew == "on" and kind != "bag":
        raise ConfigError(
            f"{path}: --deskew on applies to bags (clouds with per-point times and a moving pose); a {kind} "
            "holds sweeps already placed or taken at rest: use --deskew auto or off"
        )
    opener = load(OPENERS[kind])
    if opener is None:
        raise FormatError(f"{path}: no reader available for scan sources of kind {kind!r}")
    src = opener(path, options)
    src.recentring = _recentring(src, kind, options, res, path)
    return src


def _recentring(src, kind: str, options: IngestOptions, res: float | None, path: Path):
    """The source's `Recentring`: what its files' headers say (LAS offset and box, CRS) and
    the shift a scan log already carries."""
    from mapqual.formats.clouds.georef import Recentring, source_hint, stored_georef

    hint: dict = {}
    files = getattr(src, "files", None)
    if kind in ("cloud", "folder") and files:
        hint = source_hint(files)
        if options.transform or str(options.pose or "tf") not in ("tf", "static"):
            hint = {"crs": hint["crs"]} if "crs" in hint else {}  # the header box is not the map frame
    if kind == "scanlog":
        hint["stored"] = stored_georef(getattr(src, "meta", None))
    return Recentring(getattr(options, "recentre", "auto"), res=res, hint=hint, name=str(path))
