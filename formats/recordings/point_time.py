"""Per-point times of ``sensor_msgs/PointCloud2`` sweeps, as the common lidar drivers write them.

=============  ====================  ======================================================
driver         field                 meaning
=============  ====================  ======================================================
Ouster         ``t``                 uint32 ns since the sweep's first column (header stamp)
Velodyne       ``time``              float32 s relative to the header stamp (may be < 0)
Hesai          ``timestamp``         float64 s, absolute (Livox driver 2: float64 ns)
Livox          ``offset_time``       uint32 ns since the frame's time base (header stamp)
Luminar        ``time_sec`` +        seconds and nanoseconds of an absolute time
               ``time_nsec``
=============  ====================  ======================================================

The first field of this table that a cloud has is used; ``--point-time FIELD[:unit]``
names any other float or integer field (unit ``s``, ``ms``, ``us`` or ``ns``; default ``ns``
for integer fields, ``s`` for float fields). A ``timestamp`` float above 1e12 is taken as ns
(1e12 s is 30 000 years). Times are told relative or absolute by their size: above 1e8 s
(three years after 1970) they are absolute and made relative to the header stamp; relative
times are added to the scan time (`point_times_ns`). A sweep whose times span more than
`MAX_SWEEP_S`, or whose absolute times lie more than that from the header stamp, is
refused: the unit (or the clock) is wrong, and the message says which option fixes it.
"""

from __future__ import annotations

import numpy as np

from mapqual.core.base.errors import ConfigError, PointCloudError

UNITS_NS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
# (fields, unit or None for "by type", driver); the first one a cloud has is used
DRIVER_FIELDS: tuple[tuple[tuple[str, ...], str | None, str], ...] = (
    (("t",), None, "Ouster"),
    (("time",), None, "Velodyne"),
    (("timestamp",), None, "Hesai"),
    (("offset_time",), None, "Livox"),
    (("time_sec", "time_nsec"), None, "Luminar"),
)
KNOWN = "t, time, timestamp, offset_time, time_sec/time_nsec"
ABSOLUTE_S = 1e8  # times above this many seconds are absolute (epoch), below relative
NS_FLOAT_ABOVE = 1e12  # a float 'timestamp' above this is in ns (Livox driver 2)
MAX_SWEEP_S = 2.0  # a sweep's times span at most this; absolute ones lie this close to the stamp


def parse_point_time(text: str | None) -> tuple[str, str | None] | None:
    """``"FIELD[:unit]"`` -> ``(field, unit or None)``; None for None or ''."""
    if text is None or not str(text).strip():
        return None
    field, _, unit_text = str(text).strip().partition(":")
    unit = unit_text.strip().lower() or None
    if not field.strip():
        raise ConfigError("{parameter} needs a field name: FIELD or FIELD:UNIT", parameter="point_time")
    if unit is not None and unit not in UNITS_NS:
        raise ConfigError(
            "{parameter} " + f"{text!r}: unit {unit!r} must be one of " + ", ".join(UNITS_NS),
            parameter="point_time",
        )
    return field.strip(), unit


def time_fields(
    msg, spec: tuple[str, str | None] | None, where: str
) -> tuple[tuple[str, ...], str | None, str]:
    """``(field names, unit or None, label)`` of the cloud's per-point time; ``((), None, '')``
    when it has none. ``spec`` (from `parse_point_time`) must name a field of the cloud."""
    names = {str(f.name) for f in msg.fields}
    if spec is not None:
        field, unit = spec
        if field not in names:
            raise PointCloudError(
                f"{where}: --point-time {field}: the cloud has no field {field!r}; its fields are "
                f"{', '.join(sorted(names))}"
            )
        return (field,), unit, f"{field}" + (f" ({unit})" if unit else "")
    for fields, unit, driver in DRIVER_FIELDS:
        if all(f in names for f in fields):
            return fields, unit, f"{'/'.join(fields)} ({driver})"
    return (), None, ""


def _to_ns(values: np.ndarray, unit: str | None, name: str, where: str) -> np.ndarray:
    v = np.asarray(values)
    if v.ndim != 1:
        raise PointCloudError(f"{where}: time field {name!r} has {v.shape[1]} values per point; expected one")
    if v.dtype.kind in "iu":
        return v.astype(np.int64) * UNITS_NS[unit or "ns"]
    if v.dtype.kind != "f":
        raise PointCloudError(f"{where}: time field {name!r} is not a number field ({v.dtype})")
    f = v.astype(np.float64)
    if not np.all(np.isfinite(f)):
        raise PointCloudError(
            f"{where}: time field {name!r} holds non-finite values; name another field with --point-time "
            "or use --deskew off"
        )
    if unit is None:
        unit = "ns" if name == "timestamp" and f.size and float(np.max(np.abs(f))) > NS_FLOAT_ABOVE else "s"
    whole = np.floor(f)  # whole units and the fraction apart: epoch seconds keep their nanoseconds
    return whole.astype(np.int64) * UNITS_NS[unit] + np.rint((f - whole) * UNITS_NS[unit]).astype(np.int64)


def decode_with_times(msg, header_ns: int, scan_ns: int, spec, where: str):
    """``(points (N, 3) float32, times_ns (N,) int64 or None, label, n_noreturn)`` of a cloud.

    ``times_ns`` are absolute on the scan's clock: relative times plus ``scan_ns`` (the scan
    time in use, header stamp or log time), absolute ones shifted by ``scan_ns - header_ns``.
    None (and label '') when the cloud has no per-point time field.
    """
    from types import SimpleNamespace

    from mapqual.formats.recordings.pointcloud2 import decode_pointcloud2, decode_xyz_fast

    names, unit, label = time_fields(msg, spec, where)
    if not names:
        pts, n_noret = decode_xyz_fast(msg, where)
        return pts, None, "", n_noret
    keep = {"x", "y", "z", *names}
    view = SimpleNamespace(
        height=msg.height,
        width=msg.width,
        point_step=msg.point_step,
        row_step=msg.row_step,
        data=msg.data,
        is_bigendian=msg.is_bigendian,
        fields=[f for f in msg.fields if str(f.name) in keep],
    )
    pts, extras, n_noret = decode_pointcloud2(view, where)
    if len(names) == 2:  # Luminar: seconds + nanoseconds
        t = _to_ns(extras[names[0]], "s", names[0], where) + _to_ns(extras[names[1]], "ns", names[1], where)
    else:
        t = _to_ns(extras[names[0]], unit, names[0], where)
    if t.size == 0:
        return pts, t, label, n_noret
    lo, hi = int(t.min()), int(t.max())
    fix = f"give the unit with --point-time {names[0]}:s|ms|us|ns, or use --deskew off"
    if (hi - lo) * 1e-9 > MAX_SWEEP_S:
        raise PointCloudError(
            f"{where}: per-point times ({label}) span {(hi - lo) * 1e-9:.4g} s in one sweep, more than "
            f"{MAX_SWEEP_S:g} s: a wrong unit? {fix}"
        )
    if max(abs(lo), abs(hi)) * 1e-9 > ABSOLUTE_S:  # absolute: relative to the header stamp
        off = (lo - int(header_ns)) * 1e-9
        if abs(off) > MAX_SWEEP_S and abs((hi - int(header_ns)) * 1e-9) > MAX_SWEEP_S:
            raise PointCloudError(
                f"{where}: per-point times ({label}) are absolute but lie {off:.4g} s from the header stamp "
                f"(another clock?); {fix}"
            )
        t = t - int(header_ns)
    return pts, t + int(scan_ns), label, n_noret
