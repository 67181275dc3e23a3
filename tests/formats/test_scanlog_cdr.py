"""The scan log's own CDR reader (`_Cdr`) gives what rosbags gives, and hands anything else back."""

import numpy as np

from mapqual.core.base.scan import Scan
from mapqual.formats.recordings import ros_types as rt
from mapqual.formats.recordings import scanlog
from mapqual.formats.recordings.pointcloud2 import decode_xyz_fast
from mapqual.formats.recordings.scanlog import ScanLog, _Cdr, write_scanlog


def _scans(rng, n=4):
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    return [
        Scan(10**9 + i, rng.uniform(-5, 5, 3), q, rng.uniform(-30, 30, (40 + 7 * i, 3)), "odom")
        for i in range(n)
    ]


def test_a_log_reads_the_same_without_and_with_rosbags(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    path = write_scanlog(tmp_path / "log.mcap", _scans(rng), fixed_frame="odom")
    calls = []
    store = rt.ros2_typestore
    monkeypatch.setattr(scanlog.rt, "ros2_typestore", lambda: calls.append(1) or store())
    fast = list(ScanLog(path))
    assert not calls  # read without rosbags' type store
    monkeypatch.setattr(scanlog._Cdr, "pose", classmethod(lambda cls, data: None))
    monkeypatch.setattr(scanlog._Cdr, "cloud", classmethod(lambda cls, data: None))
    slow = list(ScanLog(path))  # every message through rosbags' type store
    assert calls
    assert len(fast) == len(slow) == 4
    for a, b in zip(fast, slow, strict=True):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.origin, b.origin)
        np.testing.assert_array_equal(a.orientation, b.orientation)


def _cloud_cdr(rng, fields=("x", "y", "z", "intensity"), n=25):
    store = rt.ros2_typestore()
    t = store.types
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=5, nanosec=7), frame_id="lidar_link"
    )
    pf = t["sensor_msgs/msg/PointField"]
    step = 4 * len(fields)
    flds = [pf(name=f, offset=4 * i, datatype=7, count=1) for i, f in enumerate(fields)]
    values = rng.uniform(-9, 9, (n, len(fields))).astype("<f4")
    msg = t[rt.POINTCLOUD2](
        header=header,
        height=1,
        width=n,
        fields=flds,
        is_bigendian=False,
        point_step=step,
        row_step=step * n,
        data=np.frombuffer(values.tobytes(), np.uint8),
        is_dense=True,
    )
    return bytes(store.serialize_cdr(msg, rt.POINTCLOUD2)), values


def test_a_cloud_with_more_fields_decodes_as_rosbags_decodes_it():
    rng = np.random.default_rng(4)
    data, values = _cloud_cdr(rng)
    mine = _Cdr.cloud(data)
    assert [f.name for f in mine.fields] == ["x", "y", "z", "intensity"]
    ref = rt.ros2_typestore().deserialize_cdr(data, rt.POINTCLOUD2)
    np.testing.assert_array_equal(decode_xyz_fast(mine)[0], decode_xyz_fast(ref)[0])
    np.testing.assert_array_equal(decode_xyz_fast(mine)[0], values[:, :3])


def test_damaged_or_foreign_bytes_go_back_to_rosbags():
    rng = np.random.default_rng(5)
    data, _ = _cloud_cdr(rng)
    assert _Cdr.cloud(data[:-1]) is None  # is_dense cut off
    assert _Cdr.cloud(data[:60]) is None  # inside the fields
    assert _Cdr.cloud(b"\x01\x00" + data[2:]) is None  # big-endian CDR: not what the writer makes
    assert _Cdr.pose(data[:20]) is None
