"""Per-point times of the common lidar drivers' PointCloud2 layouts (hand-built records).

Each layout is written byte for byte as its driver does (field names, types, offsets,
point_step), with times chosen exactly representable so the expected nanoseconds are
computed by hand: Ouster ``t`` (uint32 ns after the stamp), Velodyne ``time`` (float32 s
relative to a stamp at the sweep's end, so negative), Hesai ``timestamp`` (float64 absolute
s), Livox ``offset_time`` (uint32 ns), Livox driver 2 ``timestamp`` (float64 absolute ns),
Luminar ``time_sec``/``time_nsec`` and a field named with ``--point-time FIELD:unit``.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError, PointCloudError
from mapqual.formats.recordings.point_time import decode_with_times, parse_point_time, time_fields
from mapqual.formats.recordings.pointcloud2 import OUSTER_DTYPE, encode_pointcloud2

STAMP = 1_700_000_000_000_000_000  # header stamp (ns), an epoch time
XYZ = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]], np.float32)


def _layout(fields: list[tuple[str, str, int]], step: int) -> np.dtype:
    names, formats, offsets = zip(*fields)
    return np.dtype(
        {"names": list(names), "formats": list(formats), "offsets": list(offsets), "itemsize": step}
    )


def _cloud(dtype: np.dtype, stamp_ns: int = STAMP, **values):
    rec = np.zeros(len(XYZ), dtype)
    for k, c in enumerate("xyz"):
        rec[c] = XYZ[:, k]
    for name, v in values.items():
        rec[name] = v
    return encode_pointcloud2(rec, "lidar", stamp_ns)


def _times(msg, spec=None, scan_ns: int = STAMP):
    pts, t, label, n_noret = decode_with_times(msg, STAMP, scan_ns, spec, "test cloud")
    np.testing.assert_array_equal(pts, XYZ[: len(pts)])
    return t, label


def test_ouster_t_is_uint32_ns_after_the_stamp():
    msg = _cloud(OUSTER_DTYPE, t=[0, 48_828, 97_656])
    assert [f.name for f in msg.fields][4] == "t" and msg.point_step == 48
    t, label = _times(msg)
    assert label == "t (Ouster)"
    np.testing.assert_array_equal(t, STAMP + np.array([0, 48_828, 97_656]))


def test_velodyne_time_is_float32_seconds_relative_and_may_be_negative():
    # velodyne_pointcloud's PointcloudXYZIRT: packed, time at an unaligned offset 18, step 22
    dt = _layout(
        [("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12), ("ring", "<u2", 16)]
        + [("time", "<f4", 18)],
        22,
    )
    msg = _cloud(dt, time=[-0.09375, -0.046875, 0.0])
    assert msg.point_step == 22
    t, label = _times(msg)
    assert label == "time (Velodyne)"
    np.testing.assert_array_equal(t, STAMP + np.array([-93_750_000, -46_875_000, 0]))


def test_hesai_timestamp_is_float64_absolute_seconds():
    # PandarPointXYZIRT: x y z pad, intensity @16, double timestamp @24, ring @32; 48 bytes
    dt = _layout(
        [("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 16)]
        + [("timestamp", "<f8", 24), ("ring", "<u2", 32)],
        48,
    )
    msg = _cloud(dt, timestamp=1_700_000_000.0 + np.array([0.0, 1 / 64, 2 / 64]))
    t, label = _times(msg)
    assert label == "timestamp (Hesai)"
    np.testing.assert_array_equal(t, STAMP + np.array([0, 15_625_000, 31_250_000]))
    # scan time taken from the log time (--stamp log): absolute times keep their offsets to the header
    t, _ = _times(msg, scan_ns=5_000_000_000)
    np.testing.assert_array_equal(t, 5_000_000_000 + np.array([0, 15_625_000, 31_250_000]))


def test_livox_offset_time_and_livox_driver2_timestamp_in_ns():
    dt = _layout(
        [("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12)]
        + [("offset_time", "<u4", 16), ("tag", "u1", 20), ("line", "u1", 21)],
        24,
    )
    t, label = _times(_cloud(dt, offset_time=[0, 33_333, 99_999_999]))
    assert label == "offset_time (Livox)"
    np.testing.assert_array_equal(t, STAMP + np.array([0, 33_333, 99_999_999]))
    # livox_ros_driver2 PointXYZRTLT: float64 'timestamp' in ns (absolute), packed at offset 18
    dt2 = _layout(
        [("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12), ("tag", "u1", 16)]
        + [("line", "u1", 17), ("timestamp", "<f8", 18)],
        26,
    )
    t, _ = _times(_cloud(dt2, timestamp=np.array([STAMP, STAMP + 2**20, STAMP + 2**21], np.float64)))
    np.testing.assert_array_equal(t, STAMP + np.array([0, 2**20, 2**21]))


def test_luminar_seconds_and_nanoseconds():
    dt = _layout(
        [
            ("x", "<f4", 0),
            ("y", "<f4", 4),
            ("z", "<f4", 8),
            ("time_sec", "<u4", 12),
            ("time_nsec", "<u4", 16),
        ],
        20,
    )
    msg = _cloud(dt, time_sec=[1_700_000_000] * 3, time_nsec=[5, 50_000_005, 99_000_000])
    t, label = _times(msg)
    assert label == "time_sec/time_nsec (Luminar)"
    np.testing.assert_array_equal(t, STAMP + np.array([5, 50_000_005, 99_000_000]))


def test_point_time_option_names_any_field_and_unit():
    dt = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("stamp_us", "<u4", 12)], 16)
    msg = _cloud(dt, stamp_us=[0, 25_000, 50_000])
    assert time_fields(msg, None, "x") == ((), None, "")  # not a driver field: no time without the option
    t, label = _times(msg, parse_point_time("stamp_us:us"))
    assert label == "stamp_us (us)"
    np.testing.assert_array_equal(t, STAMP + np.array([0, 25_000_000, 50_000_000]))
    # a float field without a unit is in seconds
    dtf = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("when", "<f8", 16)], 24)
    t, _ = _times(_cloud(dtf, when=[0.0, 0.5, 0.25]), parse_point_time("when"))
    np.testing.assert_array_equal(t, STAMP + np.array([0, 500_000_000, 250_000_000]))


def test_no_time_field_and_no_returns():
    dt = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8)], 12)
    pts, t, label, n = decode_with_times(_cloud(dt), STAMP, STAMP, None, "c")
    assert t is None and label == "" and n == 0 and len(pts) == 3
    rec = np.zeros(3, OUSTER_DTYPE)
    rec["x"], rec["y"], rec["z"] = XYZ.T
    rec["x"][1] = np.nan  # a no-return: dropped with its time
    rec["t"] = [10, 20, 30]
    pts, t, _, n = decode_with_times(encode_pointcloud2(rec, "os", STAMP), STAMP, STAMP, None, "c")
    assert n == 1
    np.testing.assert_array_equal(pts, XYZ[[0, 2]])
    np.testing.assert_array_equal(t, STAMP + np.array([10, 30]))


def test_wrong_units_and_fields_are_named():
    msg = _cloud(OUSTER_DTYPE, t=[0, 50_000_000, 99_000_000])
    with pytest.raises(PointCloudError, match=r"test cloud: per-point times \(t \(s\)\).*--point-time t:"):
        _times(msg, parse_point_time("t:s"))  # 99e6 s: not one sweep
    with pytest.raises(PointCloudError, match=r"no field 'stamp'; its fields are .*range, reflectivity"):
        _times(msg, parse_point_time("stamp"))
    with pytest.raises(ConfigError, match="unit 'min' must be one of s, ms, us, ns"):
        parse_point_time("t:min")
    # absolute times on another clock than the header stamp
    dt = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("timestamp", "<f8", 16)], 24)
    far = _cloud(dt, timestamp=[1_600_000_000.0, 1_600_000_000.0, 1_600_000_000.0])
    with pytest.raises(PointCloudError, match="absolute but lie -1e\\+08 s from the header stamp"):
        _times(far)
