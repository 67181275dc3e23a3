"""The point-cloud formats and mesh suffixes mapqual reads: one row per format, nothing else.

`CLOUD_FORMATS` names, per format, its suffixes and the ``"module:function"`` that reads
(``reader(path) -> list[Station]``) and writes (``writer(path, stations, encoding, prov)``)
it. `mapqual.formats.clouds.reader` dispatches on these rows and `mapqual.formats.kinds`
builds its ``cloud`` and ``mesh`` kinds from them, so a new cloud format is one row here
plus its module (see CONTRIBUTING.md).

A leaf on purpose: plain data, no import of any reader, so the reader and the kinds table
both import it without a cycle (the rows name the format modules, which import only
`mapqual.formats.clouds.station`).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CloudFormat:
    """One point-cloud format: its suffixes (lower case) and the functions that read and write it."""

    name: str
    suffixes: tuple[str, ...]
    reader: str  # "module:function"(path) -> list[Station]
    writer: str | None = None  # "module:function"(path, stations, encoding, prov); None: read only
    # "module:function"(path) -> the 4x4 pose the file states, or None, without reading its points
    # (as a scan source, a file without one needs --origin); None: the format never states a pose
    pose: str | None = None


# the module strings are spelled out: tests/test_layers.py follows them as imports
CLOUD_FORMATS: dict[str, CloudFormat] = {
    f.name: f
    for f in (
        CloudFormat(
            "pcd",
            (".pcd",),
            "mapqual.formats.clouds.pcd:read_pcd",
            "mapqual.formats.clouds.pcd:write_pcd",
            "mapqual.formats.clouds.pcd:read_pcd_viewpoint",
        ),
        CloudFormat(
            "ply",
            (".ply",),
            "mapqual.formats.clouds.ply:read_ply_cloud",
            "mapqual.formats.clouds.ply:write_ply_cloud",
        ),
        CloudFormat(
            "las",
            (".las", ".laz"),
            "mapqual.formats.clouds.survey:read_las",
            "mapqual.formats.clouds.survey:write_las",
        ),
        CloudFormat(
            "e57",
            (".e57",),
            "mapqual.formats.clouds.survey:read_e57",
            "mapqual.formats.clouds.survey:write_e57",
            "mapqual.formats.clouds.station:station_poses",
        ),
        CloudFormat(
            "pts",
            (".pts",),
            "mapqual.formats.clouds.text:read_pts",
            "mapqual.formats.clouds.text:write_pts",
        ),
        CloudFormat(
            "ptx",
            (".ptx",),
            "mapqual.formats.clouds.text:read_ptx",
            "mapqual.formats.clouds.text:write_ptx",
            "mapqual.formats.clouds.station:station_poses",
        ),
        CloudFormat(
            "xyz",
            (".xyz", ".txt", ".csv", ".asc"),
            "mapqual.formats.clouds.text:read_xyz",
            "mapqual.formats.clouds.text:write_xyz",
        ),
        CloudFormat(
            "kitti",
            (".bin",),
            "mapqual.formats.clouds.station:read_kitti_bin",
            "mapqual.formats.clouds.station:write_kitti_bin",
        ),
    )
}
# suffix -> format name, in the rows' order (messages list the suffixes in this order)
CLOUD_SUFFIX_FORMATS: dict[str, str] = {s: f.name for f in CLOUD_FORMATS.values() for s in f.suffixes}
CLOUD_SUFFIXES: tuple[str, ...] = tuple(CLOUD_SUFFIX_FORMATS)

# Meshes (`mapqual.formats.clouds.meshes`); .ply is a mesh only when it declares faces.
MESH_SUFFIXES: tuple[str, ...] = (".stl", ".obj", ".ply", ".off")
