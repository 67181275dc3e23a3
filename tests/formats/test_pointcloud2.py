"""PointCloud2 decoding/encoding against hand-built byte layouts (struct/numpy, not our encoder)."""

import struct
from types import SimpleNamespace

import numpy as np
import pytest

from mapqual.core.base.errors import PointCloudError
from mapqual.formats.recordings.pointcloud2 import (
    OUSTER_DTYPE,
    decode_pointcloud2,
    decode_xyz_fast,
    encode_pointcloud2,
    make_structured,
)
from mapqual.formats.recordings.ros_types import POINTCLOUD2, ros2_typestore


def field(name, offset, datatype, count=1):
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=count)


def raw_msg(fields, data, height, width, point_step, row_step=None, big=False):
    return SimpleNamespace(
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big,
        point_step=point_step,
        row_step=row_step if row_step is not None else width * point_step,
        data=np.frombuffer(bytes(data), np.uint8),
        is_dense=False,
    )


def test_big_endian_packed_by_struct():
    pts = [(1.5, -2.25, 3.0), (0.125, 4.0, -8.5)]
    data = b"".join(struct.pack(">fffH", *p, 7 + i) + b"\x00\x00" for i, p in enumerate(pts))
    msg = raw_msg(
        [field("x", 0, 7), field("y", 4, 7), field("z", 8, 7), field("ring", 12, 4)], data, 1, 2, 16, big=True
    )
    out, extra, nr = decode_pointcloud2(msg)
    assert nr == 0
    np.testing.assert_array_equal(out, np.array(pts, np.float32))
    assert extra["ring"].tolist() == [7, 8]
    assert extra["ring"].dtype.isnative
    np.testing.assert_array_equal(decode_xyz_fast(msg)[0], np.array(pts, np.float32))


def test_float64_xyz_with_padding_and_uint8_field():
    # point_step 32: x y z float64 at 0, 8, 16; intensity uint8 at 24; 7 pad bytes
    pts = np.array([[10.123456789, 0.5, -1.0], [2.0, 3.0, 4.0], [np.nan, 1.0, 1.0]])
    data = b"".join(struct.pack("<dddB7x", *p, 200 + i) for i, p in enumerate(pts))
    msg = raw_msg(
        [field("x", 0, 8), field("y", 8, 8), field("z", 16, 8), field("intensity", 24, 2)], data, 1, 3, 32
    )
    out, extra, nr = decode_pointcloud2(msg)
    assert nr == 1
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, pts[:2].astype(np.float32))
    assert extra["intensity"].tolist() == [200, 201]


def test_row_step_padding_and_organized_zero_noreturns():
    # 2 rows x 3 columns, point_step 12, row_step 40 (4 junk bytes per row)
    rows = [[(1, 2, 3), (0, 0, 0), (4, 5, 6)], [(7, 8, 9), (0, 0, 0), (0, 0, 1)]]
    data = b""
    for r in rows:
        data += b"".join(struct.pack("<fff", *p) for p in r) + b"\xff\xff\xff\x7f"
    msg = raw_msg([field("x", 0, 7), field("y", 4, 7), field("z", 8, 7)], data, 2, 3, 12, row_step=40)
    out, _, nr = decode_pointcloud2(msg)
    assert nr == 2
    np.testing.assert_array_equal(out, np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9], [0, 0, 1]], np.float32))


def test_inf_nan_points_dropped_and_counted(rng):
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    pts[3] = [np.inf, 0, 0]
    pts[7] = [0, -np.inf, 1]
    pts[9] = [np.nan, np.nan, np.nan]
    pts[11] = [0, 0, 0]
    msg = raw_msg([field("x", 0, 7), field("y", 4, 7), field("z", 8, 7)], pts.tobytes(), 1, 50, 12)
    out, nr = decode_xyz_fast(msg)
    keep = np.ones(50, bool)
    keep[[3, 7, 9, 11]] = False
    assert nr == 4
    np.testing.assert_array_equal(out, pts[keep])


def test_array_field_count_gt_one():
    data = b"".join(struct.pack("<fff3H2x", 1.0 * i, 2.0, 3.0, i, i + 1, i + 2) for i in range(1, 4))
    msg = raw_msg(
        [field("x", 0, 7), field("y", 4, 7), field("z", 8, 7), field("rgb3", 12, 4, 3)], data, 1, 3, 20
    )
    out, extra, nr = decode_pointcloud2(msg)
    assert extra["rgb3"].shape == (3, 3)
    assert extra["rgb3"][1].tolist() == [2, 3, 4]


@pytest.mark.parametrize("dtc", [0, 9, 17])
def test_unsupported_datatype_names_field(dtc):
    msg = raw_msg(
        [field("x", 0, 7), field("y", 4, 7), field("z", 8, 7), field("weird", 12, dtc)], bytes(16), 1, 1, 16
    )
    with pytest.raises(PointCloudError, match=rf"'weird'.*datatype {dtc}"):
        decode_pointcloud2(msg)


def test_missing_z_and_truncated_and_bad_offset():
    with pytest.raises(PointCloudError, match="no z field"):
        decode_xyz_fast(raw_msg([field("x", 0, 7), field("y", 4, 7)], bytes(8), 1, 1, 8))
    with pytest.raises(PointCloudError, match="truncated"):
        decode_xyz_fast(raw_msg([field("x", 0, 7), field("y", 4, 7), field("z", 8, 7)], bytes(20), 1, 2, 12))
    with pytest.raises(PointCloudError, match="'z'.*does not fit"):
        decode_xyz_fast(raw_msg([field("x", 0, 7), field("y", 4, 7), field("z", 10, 7)], bytes(12), 1, 1, 12))
    with pytest.raises(PointCloudError, match="'x' must be one FLOAT32 or FLOAT64"):
        decode_xyz_fast(raw_msg([field("x", 0, 5), field("y", 4, 7), field("z", 8, 7)], bytes(12), 1, 1, 12))


def test_empty_cloud():
    out, extra, nr = decode_pointcloud2(
        raw_msg([field("x", 0, 7), field("y", 4, 7), field("z", 8, 7)], b"", 1, 0, 12)
    )
    assert out.shape == (0, 3) and nr == 0


def test_encode_ouster_organized_matches_numpy_layout(rng):
    xyz = rng.uniform(-20, 20, size=(16, 512, 3)).astype(np.float32)
    noret = rng.random((16, 512)) < 0.25
    xyz[noret] = np.nan
    ring = np.repeat(np.arange(16, dtype=np.uint16)[:, None], 512, axis=1)
    t = np.tile(np.arange(512, dtype=np.uint32) * 195312, (16, 1))
    cloud = make_structured(xyz, OUSTER_DTYPE, ring=ring, t=t, reflectivity=ring * 3)
    msg = encode_pointcloud2(cloud, "os_sensor", 1_700_000_000_123_456_789)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (16, 512, 48, 512 * 48)
    assert [(f.name, f.offset, f.datatype) for f in msg.fields] == [
        ("x", 0, 7),
        ("y", 4, 7),
        ("z", 8, 7),
        ("intensity", 16, 7),
        ("t", 20, 6),
        ("reflectivity", 24, 4),
        ("ring", 26, 4),
        ("ambient", 28, 4),
        ("range", 32, 6),
    ]
    assert msg.header.stamp.sec == 1_700_000_000 and msg.header.stamp.nanosec == 123_456_789
    assert msg.is_dense is False
    # bytes read back with an independent numpy view of the ouster_ros layout
    raw = np.frombuffer(
        bytes(msg.data),
        dtype=np.dtype(
            {
                "names": ["x", "ring", "t"],
                "formats": ["<f4", "<u2", "<u4"],
                "offsets": [0, 26, 20],
                "itemsize": 48,
            }
        ),
    )
    assert raw.shape == (16 * 512,)
    np.testing.assert_array_equal(raw["ring"], ring.ravel())
    np.testing.assert_array_equal(raw["t"], t.ravel())
    # through rosbags' CDR serializer and back, then decoded
    store = ros2_typestore()
    back = store.deserialize_cdr(store.serialize_cdr(msg, POINTCLOUD2), POINTCLOUD2)
    pts, extra, nr = decode_pointcloud2(back)
    assert nr == int(noret.sum())
    np.testing.assert_array_equal(pts, xyz[~noret])
    np.testing.assert_array_equal(extra["ring"], ring[~noret])
    np.testing.assert_array_equal(extra["t"], t[~noret])


def test_encode_plain_xyz_with_extra_fields_and_big_endian(rng):
    pts = rng.normal(size=(10, 3)).astype(np.float32)
    inten = rng.random(10).astype(np.float32)
    ring = np.arange(10, dtype=np.uint16)
    msg = encode_pointcloud2(pts, "lidar", 5, fields={"intensity": inten, "ring": ring}, is_bigendian=True)
    assert msg.point_step == 20 and msg.is_bigendian
    raw = np.frombuffer(
        bytes(msg.data),
        dtype=np.dtype(
            {
                "names": ["x", "y", "z", "intensity", "ring"],
                "formats": [">f4"] * 4 + [">u2"],
                "offsets": [0, 4, 8, 12, 16],
                "itemsize": 20,
            }
        ),
    )
    np.testing.assert_array_equal(raw["y"], pts[:, 1])
    np.testing.assert_array_equal(raw["ring"], ring)
    out, extra, nr = decode_pointcloud2(msg)
    np.testing.assert_array_equal(out, pts)
    np.testing.assert_array_equal(extra["intensity"], inten)


def test_encode_organized_zeros_and_unsupported_numpy_dtype():
    xyz = np.zeros((2, 4, 3), np.float32)
    xyz[0, 1] = [1, 2, 3]
    msg = encode_pointcloud2(xyz, "f", 0)
    assert (msg.height, msg.width) == (2, 4)
    out, nr = decode_xyz_fast(msg)
    assert nr == 7 and out.tolist() == [[1, 2, 3]]
    with pytest.raises(PointCloudError, match="'big'"):
        encode_pointcloud2(np.zeros((3, 3), np.float32), fields={"big": np.zeros(3, np.int64)})
