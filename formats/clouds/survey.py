"""Survey exports through their reference libraries: LAS/LAZ (laspy + lazrs) and E57 (pye57).

LAS stores integer coordinates; laspy's ``x, y, z`` apply ``scale`` and ``offset``, so the
points come out in metres. Every other dimension becomes a field (``intensity``,
``classification``, ``gps_time``, ``red``/``green``/``blue``, extra bytes...). Writing uses
LAS 1.4 point format 6 (7 with colour), millimetre scale and an offset at the floor of the
minimum (the shift ``convert`` added back, when it did), and stores provenance in a ``mapqual``
VLR (and the CRS VLR when the provenance's ``georef`` record says the coordinates are as
surveyed, `_add_crs`). A float ``intensity`` field (PCD, KITTI,
PLY clouds) is stored exactly in an extra dimension ``intensity_float`` (its description marks
it as mapqual's) and, for other LAS tools, scaled into the standard uint16 ``intensity``
(``round(v * intensity_scale)``, the largest value at 65535, the scale in the provenance VLR);
reading such a file returns the float values as ``intensity`` again. Integer intensity stays in
the standard field.

Filters (``read_las(path, classes=..., returns=...)``): ``classes`` keeps the points whose
``classification`` is listed, ``returns`` keeps ``first`` (``return_number`` 1), ``last``
(``return_number == number_of_returns``) or ``all`` returns. laspy's dimension names are the
same for point formats 0-5 (5-bit class, 3-bit return fields) and 6-10 (8-bit class, 4-bit
return fields). Writers that leave both return fields 0 make every point a single return
(first and last). The points each filter removes are counted in ``Station.dropped``
(``classes``, ``returns``; classes first); a filter that keeps no point is a `ConfigError`
naming the classes (or return numbers) the file holds.

E57 holds several scans, each with a pose (rotation quaternion w x y z + translation) that
maps its local coordinates into the file's common frame. Each scan becomes a `Station`
whose points are transformed into the common frame; invalid points
(``cartesianInvalidState != 0``) are dropped and counted. pye57 writes coordinates as
float32 (E57 single precision), so written local coordinates are rounded to float32.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError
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


RETURNS = ("all", "first", "last")  # --returns
_FLOAT_INTENSITY = "intensity_float"  # extra dimension holding a float intensity exactly
_FLOAT_INTENSITY_NOTE = "mapqual float intensity"  # its description: written by write_las


def parse_classes(text: str | None) -> tuple[int, ...] | None:
    """``"2,3,4,5"`` -> (2, 3, 4, 5); None or ``""`` -> None (every class)."""
    if text is None or not str(text).strip():
        return None
    try:
        values = tuple(int(v) for v in str(text).replace(" ", "").split(",") if v != "")
    except ValueError:
        raise ConfigError(
            f"{{parameter}} needs LAS class numbers separated by commas (e.g. 2,3,4,5); got {text!r}",
            parameter="classes",
        ) from None
    bad = [v for v in values if not 0 <= v <= 255]
    if bad or not values:
        raise ConfigError(f"{{parameter}} classes must be 0..255; got {text!r}", parameter="classes")
    return values


def _histogram(values: np.ndarray) -> dict[str, int]:
    keys, counts = np.unique(np.asarray(values), return_counts=True)
    return {str(int(k)): int(c) for k, c in zip(keys, counts)}


def _present(hist: dict[str, int]) -> str:
    return ", ".join(f"{k} ({v})" for k, v in hist.items()) or "none"


def _filter_mask(las, path: Path, classes, returns: str, dropped: dict) -> np.ndarray | None:
    """The points ``classes`` and ``returns`` keep (None: every point), the removed ones counted."""
    if returns not in RETURNS:
        raise ConfigError(
            f"{{parameter}} must be one of {', '.join(RETURNS)}; got {returns!r}", parameter="returns"
        )
    if classes is None and returns == "all":
        return None
    n = len(las.points)
    keep = np.ones(n, dtype=bool)
    if classes is not None:
        cls = np.asarray(las.classification, dtype=np.int64)
        keep = np.isin(cls, np.asarray(list(classes), dtype=np.int64))
        dropped["classes"] = int(n - np.count_nonzero(keep))
        if not keep.any():
            raise ConfigError(
                f"{path}: {{parameter}} {','.join(map(str, classes))} keeps none of the {n} points; "
                f"the classes present (points): {_present(_histogram(cls))}",
                parameter="classes",
            )
    if returns != "all":
        rn = np.asarray(las.return_number, dtype=np.int64)
        if returns == "first":
            sel = rn <= 1
        else:
            sel = rn >= np.asarray(las.number_of_returns, dtype=np.int64)
        passed = keep.copy()  # what the class filter kept
        before = int(np.count_nonzero(passed))
        keep &= sel
        dropped["returns"] = before - int(np.count_nonzero(keep))
        if not keep.any():
            of = "" if classes is None else " of the classes kept"
            raise ConfigError(
                f"{path}: {{parameter}} {returns} keeps none of the {before} points{of}; the return "
                f"numbers present (points): {_present(_histogram(rn[passed]))}",
                parameter="returns",
            )
    return keep


def read_las(path: Path, classes=None, returns: str = "all") -> list[Station]:
    """The LAS/LAZ file's points in metres and every dimension as a field.

    ``classes`` (class numbers) and ``returns`` (``all|first|last``) filter the points (see
    the module docstring); the removed points are counted in the station's ``dropped``.
    """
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
    dropped: dict = {}
    keep = _filter_mask(las, Path(path), classes, returns, dropped)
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
    if _FLOAT_INTENSITY in fields and _is_float_intensity(las.point_format):
        fields["intensity"] = fields.pop(_FLOAT_INTENSITY)  # the exact values; the uint16 copy is derived
    if keep is not None:
        xyz = xyz[keep]
        fields = {k: v[keep] for k, v in fields.items()}
    return [make_station(xyz, fields, None, Path(path).stem, dropped)]


def _is_float_intensity(point_format) -> bool:
    try:
        dim = point_format.dimension_by_name(_FLOAT_INTENSITY)
    except (ValueError, KeyError):
        return False
    return (dim.description or "").rstrip("\0") == _FLOAT_INTENSITY_NOTE


def _crs(header) -> dict | None:
    """The CRS the file declares: pyproj's reading when installed, else the WKT / GeoTIFF keys."""
    wkt = header.vlrs.get("WktCoordinateSystemVlr")
    geokeys = header.vlrs.get("GeoKeyDirectoryVlr")
    if not wkt and not geokeys:
        return None
    out: dict = {}
    if wkt:
        text = wkt[0].string
        out["vlr"] = "OGC WKT"
        out["wkt"] = text
        found = re.search(r'(?:AUTHORITY|ID)\[\s*"EPSG"\s*,\s*"?(\d+)"?\s*\]\s*\]\s*$', text.strip())
        if found:
            out["epsg"] = int(found.group(1))
    else:
        out["vlr"] = "GeoTIFF keys"
        keys = {int(k.id): int(k.value_offset) for k in geokeys[0].geo_keys if int(k.tiff_tag_location) == 0}
        out["geokeys"] = {str(k): v for k, v in sorted(keys.items())}
        for key in (3072, 2048):  # ProjectedCSTypeGeoKey, GeographicTypeGeoKey: EPSG codes 1024..32766
            if 1024 <= keys.get(key, 0) <= 32766:
                out["epsg"] = keys[key]
                break
        if 1024 <= keys.get(4096, 0) <= 32766:  # VerticalCSTypeGeoKey
            out["vertical_epsg"] = keys[4096]
    try:
        crs = header.parse_crs()
    except ImportError:  # pyproj is not installed: the above is all
        out["pyproj"] = False
        return out
    except Exception as err:  # a CRS pyproj cannot parse: show the raw record anyway
        out["error"] = error_detail(err)
        return out
    if crs is not None:
        out["name"] = crs.name
        out["epsg"] = crs.to_epsg() or out.get("epsg")
    return out


def describe_las(path: Path, station: Station) -> dict:
    """LAS/LAZ specifics for ``mapqual info`` (top-level keys of its description): point format,
    version, scale/offset, CRS, and the class histogram (``classes``: class -> points) and
    return counts (``returns``: first/last; ``return_numbers``, ``numbers_of_returns``:
    value -> points) of ``station`` (the file's points, read unfiltered)."""
    import laspy

    with laspy.open(str(path)) as reader:
        header = reader.header
        out: dict = {
            "point_format": int(header.point_format.id),
            "las_version": f"{header.version.major}.{header.version.minor}",
            "scale": [float(v) for v in header.scales],
            "offset": [float(v) for v in header.offsets],
            "header_points": int(header.point_count),
            "generating_software": header.generating_software.rstrip("\0"),
            "extra_dimensions": [d.name for d in header.point_format.extra_dimensions],
            "crs": _crs(header),
        }
    f = station.fields
    if "classification" in f:
        out["classes"] = _histogram(f["classification"])
    if "return_number" in f and "number_of_returns" in f:
        rn = np.asarray(f["return_number"], dtype=np.int64)
        out["returns"] = {
            "first": int(np.count_nonzero(rn <= 1)),
            "last": int(np.count_nonzero(rn >= np.asarray(f["number_of_returns"], dtype=np.int64))),
        }
        out["return_numbers"] = _histogram(rn)
        out["numbers_of_returns"] = _histogram(f["number_of_returns"])
    return out


def _add_crs(header, prov: dict) -> None:
    """The CRS VLR of a cloud whose coordinates are as surveyed (a ``georef`` record in ``prov``
    with shift 0 and a CRS, `convert --recentre restore`): the stored WKT as the OGC WKT VLR
    (global-encoding WKT bit set, as LAS 1.4 point format 6/7 asks), else the stored GeoTIFF
    keys as a GeoKeyDirectory VLR (short values only, as `_crs` keeps them; laspy reads it,
    although LAS 1.4 asks for WKT with point formats 6-10 and some readers look for WKT only)."""
    from laspy.vlrs.known import GeoKeyDirectoryVlr, GeoKeyEntryStruct, WktCoordinateSystemVlr

    geo = prov.get("georef")
    crs = geo.get("crs") if isinstance(geo, dict) else None
    if (
        not isinstance(geo, dict)
        or not isinstance(crs, dict)
        or any(float(v) != 0 for v in geo.get("shift") or (0, 0, 0))
    ):
        return  # no CRS, or coordinates still shifted: declaring the CRS would misplace them
    if crs.get("wkt"):
        header.vlrs.append(WktCoordinateSystemVlr(str(crs["wkt"])))
        header.global_encoding.wkt = True
    elif crs.get("geokeys"):
        vlr = GeoKeyDirectoryVlr()
        keys = sorted((int(k), int(v)) for k, v in crs["geokeys"].items())
        vlr.geo_keys_header.key_directory_version = 1
        vlr.geo_keys_header.key_revision = 1
        vlr.geo_keys_header.minor_revision = 0
        vlr.geo_keys_header.number_of_keys = len(keys)
        entries = []
        for key, value in keys:
            entry = GeoKeyEntryStruct()
            entry.id, entry.tiff_tag_location, entry.count, entry.value_offset = key, 0, 1, value
            entries.append(entry)
        vlr.geo_keys = entries
        header.vlrs.append(vlr)


def write_las(path: Path, stations: list[Station], encoding: str | None, prov: dict) -> None:
    import laspy

    st = merge_stations(stations)
    fields = dict(st.fields)
    intensity = np.asarray(fields["intensity"]) if "intensity" in fields else None
    float_intensity = intensity is not None and intensity.dtype.kind == "f"
    if float_intensity:  # exact in an extra dimension, a scaled uint16 copy in the standard one
        assert intensity is not None
        if _FLOAT_INTENSITY in fields:
            raise FormatError(
                f"{path}: both a float 'intensity' and an {_FLOAT_INTENSITY!r} field; rename one to write LAS"
            )
        exact = intensity.astype(np.float32) if intensity.dtype.itemsize <= 4 else intensity
        finite = np.where(np.isfinite(intensity), intensity, 0.0)
        top = float(finite.max()) if finite.size else 0.0
        scale = 65535.0 / top if top > 0 else 1.0
        fields["intensity"] = np.round(np.clip(finite, 0.0, None) * scale).astype(np.uint16)
        fields[_FLOAT_INTENSITY] = exact
        prov = {**prov, "intensity_scale": scale}
    colour = all(c in fields for c in ("red", "green", "blue"))
    header = laspy.LasHeader(point_format=7 if colour else 6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.floor(st.points.min(axis=0)) if len(st) else np.zeros(3)
    restored = (prov.get("georef") or {}).get("restored_shift")
    if restored is not None and len(st):  # convert --recentre restore: the offset is the shift added
        offset = np.asarray(restored, dtype=np.float64)  # back, so --recentre auto on it takes it again
        if np.all(np.abs(st.points - offset).max(axis=0) < 2.0e6):  # 1 mm steps in int32: ±2147 km
            header.offsets = offset
    header.generating_software = "mapqual"
    standard = set(header.point_format.dimension_names)
    extra = [name for name in fields if name not in standard]
    for name in extra:
        val = np.asarray(fields[name])
        if val.ndim != 1 or val.dtype.kind not in "fiub":
            raise FormatError(
                f"{path}: field {name!r} ({val.dtype}, {val.ndim}-D) cannot be stored as a LAS extra "
                "dimension"
            )
        note = _FLOAT_INTENSITY_NOTE if name == _FLOAT_INTENSITY and float_intensity else ""
        header.add_extra_dim(
            laspy.ExtraBytesParams(
                name=name, type=val.dtype if val.dtype != bool else np.uint8, description=note
            )
        )
    _add_crs(header, prov)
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
        for name, val in fields.items():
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


def las_georef(path: Path) -> dict:
    """What a LAS/LAZ header says about its coordinates, without reading points: ``offset``,
    ``min``, ``max`` (metres, per axis) and ``crs`` (`_crs`, None when the file declares none);
    what ``--recentre auto`` decides from (`mapqual.formats.clouds.georef`)."""
    import laspy

    check_las_header(path)
    try:
        with laspy.open(str(path)) as reader:
            h = reader.header
            return {
                "offset": [float(v) for v in h.offsets],
                "min": [float(v) for v in h.mins],
                "max": [float(v) for v in h.maxs],
                "crs": _crs(h),
            }
    except BaseException as err:  # as read_las: laspy's several error types, lazrs' PanicException
        if not isinstance(err, Exception) and type(err).__name__ != "PanicException":
            raise
        raise FormatError(f"{path}: cannot read the LAS/LAZ header: {error_detail(err)}") from err


def e57_crs(path: Path) -> dict | None:
    """The E57 root's ``coordinateMetadata`` (WKT or an EPSG string, as the file states it), or None."""
    import pye57

    try:
        e57 = pye57.E57(str(path))
    except Exception as err:
        raise FormatError(f"{path}: cannot open E57 file: {_first_line(err)}") from err
    try:
        root = e57.root
        if not root.isDefined("coordinateMetadata"):
            return None
        text = str(root["coordinateMetadata"].value()).strip()
    finally:
        e57.close()
    if not text:
        return None
    out: dict = {"vlr": "E57 coordinateMetadata", "wkt": text}
    found = re.findall(r'EPSG"?\s*[,:]\s*"?(\d{4,5})', text)  # WKT names the whole CRS's code last
    if found:
        out["epsg"] = int(found[-1])
    return out


__all__ = [
    "read_las",
    "write_las",
    "read_e57",
    "write_e57",
    "e57_provenance",
    "provenance_line",
    "las_georef",
    "e57_crs",
]
