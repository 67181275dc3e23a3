"""Survey exports through their reference libraries: LAS/LAZ (laspy + lazrs) and E57 (pye57).

LAS stores integer coordinates; laspy's ``x, y, z`` apply ``scale`` and ``offset``, so the
points come out in metres. Every other dimension becomes a field (``intensity``,
``classification``, ``gps_time``, ``red``/``green``/``blue``, extra bytes...). Writing uses
LAS 1.4 point format 6 (7 with colour), millimetre scale and an offset at the floor of the
minimum, and stores provenance in a ``mapqual`` VLR.

E57 holds several scans, each with a pose (rotation quaternion w x y z + translation) that
maps its local coordinates into the file's common frame. Each scan becomes a `Station`
whose points are transformed into the common frame; invalid points
(``cartesianInvalidState != 0``) are dropped and counted. pye57 writes coordinates as
float32 (E57 single precision), so written local coordinates are rounded to float32.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.core.base.transforms import make_pose, matrix_to_quat, transform_points
from mapqual.formats.clouds.las_header import check_las_header
from mapqual.formats.clouds.station import Station, make_station, merge_stations, provenance_line
from mapqual.formats.error_detail import error_detail
from mapqual.formats.files.atomic import atomic_path

_LAS_SKIP = {"X", "Y", "Z", "x", "y", "z"}
_E57_FIELDS = {
    "intensity": "intensity",
    "colorRed": "red",
    "colorGreen": "green",
    "colorBlue": "blue",
    "rowIndex": "row",
    "columnIndex": "column",
}


def read_las(path: Path) -> list[Station]:
    import laspy

    check_las_header(path)  # before laspy, which believes the header's counts (las_header.py)
    what = "the header and variable length records"
    try:
        with laspy.open(str(path)) as reader:
            what = f"the {reader.header.point_count} point records"
            las = reader.read()
    except BaseException as err:  # laspy raises several unrelated types, lazrs a Rust PanicException
        if not isinstance(err, Exception) and type(err).__name__ != "PanicException":
            raise  # Ctrl-C, exit
        raise FormatError(f"{path}: cannot read LAS/LAZ file: {error_detail(err)} (reading {what})") from err
    xyz = np.stack(
        [
            np.asarray(las.x, dtype=np.float64),
            np.asarray(las.y, dtype=np.float64),
            np.asarray(las.z, dtype=np.float64),
        ],
        axis=1,
    )
    fields = {}
    for name in las.point_format.dimension_names:
        if name in _LAS_SKIP:
            continue
        fields[name] = np.asarray(las[name])
    return [make_station(xyz, fields, None, Path(path).stem)]


def write_las(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    import laspy

    st = merge_stations(stations)
    colour = all(c in st.fields for c in ("red", "green", "blue"))
    header = laspy.LasHeader(point_format=7 if colour else 6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(st.points.min(axis=0)) if len(st) else np.zeros(3)
    header.generating_software = "mapqual"
    standard = set(header.point_format.dimension_names)
    extra = [name for name in st.fields if name not in standard]
    for name in extra:
        val = np.asarray(st.fields[name])
        if val.ndim != 1 or val.dtype.kind not in "fiub":
            raise FormatError(
                f"{path}: field {name!r} ({val.dtype}, {val.ndim}-D) cannot be stored as a LAS extra "
                "dimension"
            )
        header.add_extra_dim(
            laspy.ExtraBytesParams(name=name, type=val.dtype if val.dtype != bool else np.uint8)
        )
    header.vlrs.append(
        laspy.VLR(
            user_id="mapqual",
            record_id=1,
            description="provenance",
            record_data=provenance_line(prov).encode(),
        )
    )
    las = laspy.LasData(header)
    try:
        las.x, las.y, las.z = st.points[:, 0], st.points[:, 1], st.points[:, 2]
        for name, val in st.fields.items():
            las[name] = np.asarray(val)
    except (ValueError, TypeError, OverflowError) as err:
        raise FormatError(f"{path}: cannot store the cloud in LAS ({err})") from err
    with atomic_path(path) as tmp:
        las.write(str(tmp))


def _first_line(err: Exception) -> str:
    """pye57's exception text appends libE57's multi-line debug report; keep the message."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _e57_pose(node) -> np.ndarray:
    if not node.isDefined("pose"):
        return np.eye(4)
    pose = node["pose"]
    q = [1.0, 0.0, 0.0, 0.0]
    t = [0.0, 0.0, 0.0]
    if pose.isDefined("rotation"):
        rot = pose["rotation"]
        q = [float(rot[k].value()) for k in ("w", "x", "y", "z")]
    if pose.isDefined("translation"):
        tr = pose["translation"]
        t = [float(tr[k].value()) for k in ("x", "y", "z")]
    return make_pose(t, [q[1], q[2], q[3], q[0]])


def read_e57(path: Path) -> list[Station]:
    import pye57

    try:
        e57 = pye57.E57(str(path))
    except Exception as err:
        raise FormatError(f"{path}: cannot open E57 file: {_first_line(err)}") from err
    stations = []
    try:
        for i in range(e57.scan_count):
            header = e57.get_header(i)
            node = header.node
            name = node["name"].value() if node.isDefined("name") else f"scan{i}"
            try:
                raw = e57.read_scan_raw(i, ignore_unsupported_fields=True)
            except Exception as err:
                raise FormatError(f"{path}: scan {i} ({name!r}) cannot be read: {_first_line(err)}") from err
            if all(k in raw for k in ("cartesianX", "cartesianY", "cartesianZ")):
                local = np.stack([raw["cartesianX"], raw["cartesianY"], raw["cartesianZ"]], axis=1).astype(
                    np.float64
                )
                invalid = raw.get("cartesianInvalidState")
            elif all(k in raw for k in ("sphericalRange", "sphericalAzimuth", "sphericalElevation")):
                r, az, el = (
                    raw[k].astype(np.float64)
                    for k in ("sphericalRange", "sphericalAzimuth", "sphericalElevation")
                )
                local = np.stack(
                    [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], axis=1
                )
                invalid = raw.get("sphericalInvalidState")
            else:
                raise FormatError(
                    f"{path}: scan {i} ({name!r}) has neither cartesian nor spherical coordinates; fields "
                    f"{sorted(raw)}"
                )
            fields = {_E57_FIELDS[k]: v for k, v in raw.items() if k in _E57_FIELDS}
            dropped = {}
            if invalid is not None:
                ok = np.asarray(invalid) == 0
                if not ok.all():
                    dropped["invalid"] = int(ok.size - np.count_nonzero(ok))
                    local = local[ok]
                    fields = {k: v[ok] for k, v in fields.items()}
            pose = _e57_pose(node)
            stations.append(make_station(transform_points(pose, local), fields, pose, name, dropped))
    finally:
        e57.close()
    return stations


def write_e57(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    """Write each station as one E57 scan: local coordinates + its pose."""
    import pye57
    from pye57 import libe57

    from mapqual.core.base.transforms import invert_pose

    with atomic_path(path) as tmp:
        e57 = pye57.E57(str(tmp), mode="w")
        try:
            imf = e57.image_file
            imf.extensionsAdd("mapqual", "urn:mapqual:provenance")
            e57.root.set("mapqual:provenance", libe57.StringNode(imf, provenance_line(prov)))
            for i, st in enumerate(stations):
                local = transform_points(invert_pose(st.transform), st.points)
                data = {"cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2]}
                if "intensity" in st.fields:
                    data["intensity"] = np.asarray(st.fields["intensity"], dtype=np.float32)
                if all(c in st.fields for c in ("red", "green", "blue")):
                    for src, dst in (("red", "colorRed"), ("green", "colorGreen"), ("blue", "colorBlue")):
                        data[dst] = np.asarray(st.fields[src], dtype=np.uint8)
                q = matrix_to_quat(st.transform[:3, :3])
                e57.write_scan_raw(
                    data,
                    name=st.name or f"scan{i}",
                    rotation=np.array([q[3], q[0], q[1], q[2]]),
                    translation=st.transform[:3, 3].copy(),
                )
        finally:
            e57.close()


def e57_provenance(path: Path) -> str | None:
    """The provenance string mapqual embedded in an E57 file, if any."""
    import pye57

    e57 = pye57.E57(str(path))
    try:
        root = e57.root
        return root["mapqual:provenance"].value() if root.isDefined("mapqual:provenance") else None
    finally:
        e57.close()


__all__ = ["read_las", "write_las", "read_e57", "write_e57", "e57_provenance", "provenance_line"]
