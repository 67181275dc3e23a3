"""Scan log: round trip, readable by rosbags and the mcap package, atomic, self-describing."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapqual.core.base.errors import FormatError
from mapqual.core.base.scan import Scan
from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.scanlog import (
    CLOUD_TOPIC,
    POSE_TOPIC,
    ScanLog,
    ScanLogWriter,
    is_scanlog,
    read_scanlog_meta,
    write_scanlog,
)
from mapqual.formats.sources.registry import IngestOptions, IngestSummary, detect_kind, open_scan_source

S = 1_000_000_000


def make_scans(n=6, rng=None):
    rng = rng or np.random.default_rng(0)
    out = []
    for i in range(n):
        q = Rotation.from_euler("xyz", rng.uniform(-1, 1, 3)).as_quat()
        out.append(
            Scan(S * 100 + i * S // 10, rng.uniform(-9, 9, 3), q, rng.uniform(-20, 20, (50 + i, 3)), "world")
        )
    return out


def test_round_trip_and_metadata(tmp_path):
    scans = make_scans()
    summary = IngestSummary(scans_read=7, scans_kept=6, points_read=400, points_kept=340)
    summary.drop_scan("empty")
    p = write_scanlog(
        tmp_path / "log.mcap", scans, fixed_frame="world", summary=summary, provenance={"producer": "test"}
    )
    log = ScanLog(p)
    assert len(log) == 6 and log.frame_id == "world"
    back = list(log)
    for a, b in zip(scans, back):
        assert a.stamp_ns == b.stamp_ns and b.frame_id == "world"
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_allclose(b.origin, a.origin, atol=0)
        np.testing.assert_allclose(
            Rotation.from_quat(b.orientation).as_matrix(),
            Rotation.from_quat(a.orientation).as_matrix(),
            atol=1e-12,
        )
    meta = read_scanlog_meta(p)
    assert meta["format"] == "mapqual-scanlog" and meta["format_version"] == 1
    assert meta["scans"] == 6 and meta["points"] == sum(len(s) for s in scans)
    assert meta["provenance"] == {"producer": "test"}
    assert meta["ingest_summary"]["scans_dropped"] == {"empty": 1}
    assert log.summary.scans_kept == 6 and log.summary.points_kept == meta["points"]


def test_standard_tools_read_it(tmp_path):
    """rosbags (AnyReader) and the mcap package decode the log without mapqual code."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    scans = make_scans(3)
    p = write_scanlog(tmp_path / "log.mcap", scans, fixed_frame="world")
    with AnyReader([p]) as r:
        assert {c.topic: c.msgtype for c in r.connections} == {
            CLOUD_TOPIC: "sensor_msgs/msg/PointCloud2",
            POSE_TOPIC: "geometry_msgs/msg/PoseStamped",
        }
        clouds = [r.deserialize(raw, c.msgtype) for c, _t, raw in r.messages() if c.topic == CLOUD_TOPIC]
        poses = [r.deserialize(raw, c.msgtype) for c, _t, raw in r.messages() if c.topic == POSE_TOPIC]
    assert [c.header.frame_id for c in clouds] == ["world"] * 3
    pts = np.frombuffer(clouds[1].data.tobytes(), np.float32).reshape(-1, 3)
    np.testing.assert_array_equal(pts, scans[1].points)
    assert [f.name for f in clouds[1].fields] == ["x", "y", "z"]
    assert poses[2].pose.position.x == scans[2].origin[0]
    with open(p, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        rec = [m for m in reader.iter_metadata() if m.name == "mapqual"][-1]
        assert rec.metadata["complete"] == "true"
        assert rec.metadata["fixed_frame"] == "world"
        assert json.loads(rec.metadata["provenance"])["producer"] == "mapqual"


def test_detection_and_bag_mcap_is_not_a_scanlog(tmp_path):
    p = write_scanlog(tmp_path / "log.mcap", make_scans(2))
    assert is_scanlog(p) and detect_kind(p) == "scanlog"
    bag = tmp_path / "bag.mcap"
    with BagWriter(bag) as w:
        w.write_cloud("/c", S, np.ones((2, 3), np.float32), "l")
    assert not is_scanlog(bag) and detect_kind(bag) == "bag"
    with pytest.raises(FormatError, match="bag.mcap: not a mapqual scan log"):
        ScanLog(bag)


def test_writer_abort_leaves_nothing(tmp_path):
    dest = tmp_path / "log.mcap"
    dest.write_bytes(b"previous")
    with pytest.raises(RuntimeError):
        with ScanLogWriter(dest) as w:
            w.write(make_scans(1)[0])
            raise RuntimeError("boom")
    assert dest.read_bytes() == b"previous"
    assert [f.name for f in tmp_path.iterdir()] == ["log.mcap"]
    # a finished log gets the permissions of a plain open(), not mkstemp's private 0600
    import os

    mask = os.umask(0)
    os.umask(mask)
    write_scanlog(dest, make_scans(1))
    assert dest.stat().st_mode & 0o777 == 0o666 & ~mask


def test_truncated_scanlog(tmp_path):
    p = write_scanlog(tmp_path / "log.mcap", make_scans(20))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 2 // 3])
    assert detect_kind(p) == "scanlog"  # recognised from its header, not mistaken for a bag
    with pytest.raises(FormatError, match=r"log.mcap: cannot read .*truncated or corrupt"):
        list(ScanLog(p))


def test_scanlog_source_filters_and_transform(tmp_path):
    scans = make_scans(6)
    p = write_scanlog(tmp_path / "log.mcap", scans, fixed_frame="world")
    src = open_scan_source(p, IngestOptions(every=2))
    got = list(src)
    assert [s.stamp_ns for s in got] == [s.stamp_ns for s in scans[::2]]
    assert src.summary.dropped == {"--every": 3}
    A = np.eye(4)
    A[:3, :3] = Rotation.from_euler("z", 0.4).as_matrix()
    A[:3, 3] = [1, 2, 3]
    f = tmp_path / "A.json"
    f.write_text(json.dumps({"matrix": A.tolist()}))
    moved = list(open_scan_source(p, IngestOptions(transform=str(f))))
    np.testing.assert_allclose(
        moved[4].points, scans[4].points.astype(float) @ A[:3, :3].T + A[:3, 3], atol=1e-4
    )
    np.testing.assert_allclose(moved[4].origin, A[:3, :3] @ scans[4].origin + A[:3, 3], atol=1e-9)
    # windows are relative to the first scan
    src = open_scan_source(p, IngestOptions(start=0.15, end=0.35))
    win = list(src)
    assert [s.stamp_ns for s in win] == [s.stamp_ns for s in scans[2:4]]
    assert src.notes == {"outside --start/--end": "4 of 6 scans lie outside --start/--end and were not read"}


@pytest.mark.parametrize("frame", ["map", "world_x", "ab"])
@pytest.mark.parametrize("n", [0, 1, 5])
def test_hand_written_cdr_equals_rosbags_serializer(frame, n):
    from mapqual.formats.recordings import ros_types as rt
    from mapqual.formats.recordings.scanlog import _cdr_string, pose_stamped_cdr, xyz_cloud_cdr_parts

    st = rt.ros2_typestore()
    pts = np.arange(3 * n, dtype=np.float32).reshape(n, 3)
    mine = b"".join(bytes(p) for p in xyz_cloud_cdr_parts(1_700_000_000_123_456_789, _cdr_string(frame), pts))
    pf = [
        st.types["sensor_msgs/msg/PointField"](name=c, offset=4 * i, datatype=7, count=1)
        for i, c in enumerate("xyz")
    ]
    msg = st.types[rt.POINTCLOUD2](
        header=rt.make_header(1_700_000_000_123_456_789, frame),
        height=1,
        width=n,
        fields=pf,
        is_bigendian=False,
        point_step=12,
        row_step=12 * n,
        data=pts.view(np.uint8).reshape(-1),
        is_dense=True,
    )
    assert mine == bytes(st.serialize_cdr(msg, rt.POINTCLOUD2))
    pose = np.array([1.5, -2, 3, 0, 0, 0.6, 0.8])
    ref = st.serialize_cdr(rt.make_pose_stamped(5, frame, pose[:3], pose[3:]), rt.POSE_STAMPED)
    assert pose_stamped_cdr(5, _cdr_string(frame), pose) == bytes(ref)


def test_many_chunks_index_readable(tmp_path):
    """Small chunks: several chunk records and message indexes, still read in time order."""
    from mcap.reader import make_reader

    scans = make_scans(40)
    with ScanLogWriter(tmp_path / "c.mcap", chunk_size=2000) as w:
        for s in scans:
            w.write(s)
    with open(tmp_path / "c.mcap", "rb") as fh:
        r = make_reader(fh)
        summary = r.get_summary()
        assert len(summary.chunk_indexes) > 10
        assert summary.statistics.message_count == 80
        times = [m.log_time for _s, _c, m in r.iter_messages(topics=[CLOUD_TOPIC])]
    assert times == [s.stamp_ns for s in scans]
    back = list(ScanLog(tmp_path / "c.mcap"))
    assert all(np.array_equal(a.points, b.points) for a, b in zip(scans, back))
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "c.mcap"]) as ar:
        stamps = [t for c, t, _raw in ar.messages() if c.topic == CLOUD_TOPIC]
    assert stamps == [s.stamp_ns for s in scans]
