"""Bag reading/writing: every storage, determinism, corrupt input, topic errors."""

import hashlib

import numpy as np
import pytest

from mapqual.core.base.errors import BagError
from mapqual.formats.recordings import ros_types as rt
from mapqual.formats.recordings.bag_writer import BagWriter, write_scan_bag
from mapqual.formats.recordings.bags import describe_bag, load_tf, open_bag
from mapqual.formats.recordings.pointcloud2 import decode_xyz_fast, encode_pointcloud2
from mapqual.formats.sources.registry import IngestOptions, open_scan_source

S = 1_000_000_000


def clouds(n=3):
    rng = np.random.default_rng(7)
    return [rng.uniform(-5, 5, size=(20, 3)).astype(np.float32) for _ in range(n)]


def fill(w: BagWriter, pts):
    w.write_tf(0, [("base_link", "os_sensor", [0, 0, 1], [0, 0, 0, 1])], static=True)
    for i, p in enumerate(pts):
        t = S + i * S // 10
        w.write_tf(t, [("map", "base_link", [i, 0, 0], [0, 0, 0, 1])])
        w.write_cloud("/points", t, p, "os_sensor")
        w.write_odometry("/odom", t, "map", "base_link", [i, 0, 0], [0, 0, 0, 1])


def write_ros1_mcap(path, pts):
    """A bare MCAP with the ros1 profile and ros1msg schemas, written with the mcap package."""
    from mcap.writer import Writer

    s1 = rt.ros1_typestore()
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1", library="test")
        chans = {}
        for typ, topic in (("sensor_msgs/msg/PointCloud2", "/points"), ("tf2_msgs/msg/TFMessage", "/tf")):
            msgdef, _ = s1.generate_msgdef(typ)
            sid = w.register_schema(typ.replace("/msg/", "/"), "ros1msg", msgdef.encode())
            chans[topic] = w.register_channel(topic, "ros1", sid)
        for i, p in enumerate(pts):
            t = S + i * S // 10
            cloud = rt.to_ros1(encode_pointcloud2(p, "os_sensor", t))
            w.add_message(
                chans["/points"], t, bytes(s1.serialize_ros1(cloud, "sensor_msgs/msg/PointCloud2")), t
            )
            tf = rt.to_ros1(
                rt.make_tf_message(
                    [rt.make_transform_stamped(t, "map", "os_sensor", [i, 0, 0], [0, 0, 0, 1])]
                )
            )
            w.add_message(chans["/tf"], t, bytes(s1.serialize_ros1(tf, "tf2_msgs/msg/TFMessage")), t)
        w.finish()


def make_bag(tmp_path, kind, pts):
    if kind == "ros1":
        p = tmp_path / "run.bag"
        with BagWriter(p, format="ros1") as w:
            fill(w, pts)
    elif kind == "ros2-mcap":
        p = tmp_path / "run"
        with BagWriter(p) as w:
            fill(w, pts)
    elif kind == "ros2-sqlite3":
        p = tmp_path / "run"
        with BagWriter(p, storage="sqlite3") as w:
            fill(w, pts)
    elif kind == "mcap":
        p = tmp_path / "run.mcap"
        with BagWriter(p) as w:
            fill(w, pts)
    else:
        p = tmp_path / "run1.mcap"
        write_ros1_mcap(p, pts)
    return p


KINDS = ["ros1", "ros2-mcap", "ros2-sqlite3", "mcap", "mcap-ros1"]


@pytest.mark.parametrize("kind", KINDS)
def test_every_storage_reads_back(tmp_path, kind):
    pts = clouds()
    p = make_bag(tmp_path, kind, pts)
    d = describe_bag(p)
    topics = {t["name"]: (t["type"], t["count"]) for t in d["topics"]}
    assert topics["/points"] == ("sensor_msgs/msg/PointCloud2", 3)
    assert topics["/tf"] == ("tf2_msgs/msg/TFMessage", 3)
    assert d["ros_version"] == (1 if kind in ("ros1", "mcap-ros1") else 2)
    assert d["clouds"]["/points"]["frame_id"] == "os_sensor"
    assert d["clouds"]["/points"]["width"] == 20
    frames = {f["frame"]: f for f in d["tf_tree"]}
    assert frames["map"]["parent"] is None
    if kind != "mcap-ros1":
        assert topics["/tf_static"][1] == 1 and topics["/odom"] == ("nav_msgs/msg/Odometry", 3)
        assert frames["os_sensor"]["parent"] == "base_link" and frames["os_sensor"]["static"] is True
        assert frames["base_link"]["rate_hz"] == pytest.approx(10.0)
    assert d["duration_s"] == pytest.approx(0.2 if kind == "mcap-ros1" else 1.2)
    with open_bag(p) as bag:
        got = [decode_xyz_fast(m)[0] for _t, _ts, m in bag.read(["/points"])]
        stamps = [ts for _t, ts, _m in bag.read(["/points"])]
    assert stamps == [S, S + S // 10, S + 2 * S // 10]
    for a, b in zip(got, pts):
        np.testing.assert_array_equal(a, b)


def test_bag_written_by_plain_rosbags(tmp_path):
    """A ROS 2 sqlite3 bag made with rosbags' own Writer and serializer (no mapqual code)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_FOXY)
    T = store.types
    p = tmp_path / "plain"
    pts = np.array([[1, 2, 3], [4, 5, 6]], np.float32)
    with Writer(p, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=store)
        fields = [
            T["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
            for i, n in enumerate("xyz")
        ]
        msg = T["sensor_msgs/msg/PointCloud2"](
            header=T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=0), frame_id="velodyne"
            ),
            height=1,
            width=2,
            fields=fields,
            is_bigendian=False,
            point_step=12,
            row_step=24,
            data=pts.view(np.uint8).ravel(),
            is_dense=True,
        )
        w.write(c, 5 * S, store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    d = describe_bag(p)
    assert d["storage"] == "rosbag2 (sqlite3)"
    assert d["topics"] == [
        {
            "name": "/velodyne_points",
            "type": "sensor_msgs/msg/PointCloud2",
            "count": 1,
            "rate_hz": None,
            "frame_ids": ["velodyne"],  # read from the header bytes rosbags itself wrote
            "header_stamps_s": [5.0, 5.0],
            "log_times_s": [5.0, 5.0],
        }
    ]
    with open_bag(p) as bag:
        ((_, _, m),) = list(bag.read())
    np.testing.assert_array_equal(decode_xyz_fast(m)[0], pts)


@pytest.mark.parametrize("kind", ["ros1", "ros2-mcap", "mcap"])
def test_writer_is_deterministic(tmp_path, kind):
    pts = clouds()
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    pa, pb = make_bag(a, kind, pts), make_bag(b, kind, pts)

    def digest(p):
        files = sorted(p.rglob("*")) if p.is_dir() else [p]
        return [hashlib.sha256(f.read_bytes()).hexdigest() for f in files if f.is_file()]

    assert digest(pa) == digest(pb)


def test_write_scan_bag_and_atomic_abort(tmp_path):
    msgs = [("/points", S, encode_pointcloud2(np.ones((2, 3), np.float32), "lidar", S))]
    p = write_scan_bag(tmp_path / "one.mcap", msgs)
    assert describe_bag(p)["topics"][0]["count"] == 1
    with pytest.raises(RuntimeError):
        with BagWriter(tmp_path / "broken.bag", format="ros1") as w:
            w.write("/points", S, msgs[0][2])
            raise RuntimeError("simulated crash")
    assert not (tmp_path / "broken.bag").exists()
    assert [f.name for f in tmp_path.iterdir()] == ["one.mcap"]  # no temporary left behind
    with pytest.raises(BagError, match=r"\*\.bag"):
        BagWriter(tmp_path / "x.mcap", format="ros1")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_writer_never_loses_a_previous_output(tmp_path, storage):
    """A failed write leaves the previous bag folder byte for byte; a complete one replaces
    it; a folder that is not a bag is refused before anything is written."""
    one = [("/points", S, encode_pointcloud2(np.ones((2, 3), np.float32), "lidar", S))]
    two = [
        ("/points", S + i, encode_pointcloud2(np.zeros((1, 3), np.float32), "lidar", S + i)) for i in range(3)
    ]
    p = write_scan_bag(tmp_path / "run", one, storage=storage)
    before = {f.name: f.read_bytes() for f in p.iterdir()}
    with pytest.raises(RuntimeError):
        with BagWriter(p, storage=storage) as w:
            w.write(*two[0])
            raise RuntimeError("simulated crash")
    assert {f.name: f.read_bytes() for f in p.iterdir()} == before
    write_scan_bag(p, two, storage=storage)
    assert describe_bag(p)["topics"][0]["count"] == 3
    assert sorted(f.name for f in tmp_path.iterdir()) == ["run"]  # no backup or temporary left
    data = tmp_path / "data"
    data.mkdir()
    (data / "precious.txt").write_text("keep me")
    with pytest.raises(BagError, match="not a ROS 2 bag; refusing"):
        BagWriter(data, storage=storage).open()
    assert [f.name for f in data.iterdir()] == ["precious.txt"]
    # permissions follow the umask, not the private temporary folder's 0700
    import os

    mask = os.umask(0)
    os.umask(mask)
    assert p.stat().st_mode & 0o777 == 0o777 & ~mask
    assert all(f.stat().st_mode & 0o777 == 0o666 & ~mask for f in p.iterdir())


@pytest.mark.parametrize("kind", ["ros1", "mcap", "ros2-sqlite3"])
def test_truncated_bag_is_named(tmp_path, kind):
    p = make_bag(tmp_path, kind, clouds(30))
    f = p if p.is_file() else next(p.glob("*.db3"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=str(p.name)):
        with open_bag(p) as bag:
            for _ in bag.read(["/points"]):
                pass


def test_not_a_bag(tmp_path):
    p = tmp_path / "junk.mcap"
    p.write_bytes(b"hello world, not an mcap file at all")
    with pytest.raises(BagError, match="junk.mcap: not an MCAP file"):
        open_bag(p)
    with pytest.raises(BagError, match="no such file"):
        open_bag(tmp_path / "missing.bag")


def test_unknown_and_wrong_type_topics(tmp_path):
    p = make_bag(tmp_path, "mcap", clouds())
    with pytest.raises(
        BagError,
        match=r"no topic '/nope' for the cloud; available topics: /odom \(nav_msgs/msg/Odometry\), /points",
    ):
        open_scan_source(p, IngestOptions(cloud_topic="/nope"))
    with pytest.raises(
        BagError,
        match=r"cloud topic '/odom' has type nav_msgs/msg/Odometry; expected sensor_msgs/msg/PointCloud2",
    ):
        open_scan_source(p, IngestOptions(cloud_topic="/odom"))
    src = open_scan_source(p, IngestOptions(pose="odom:/points"))
    with pytest.raises(
        BagError,
        match=r"--pose odom topic '/points' has type sensor_msgs/msg/PointCloud2; "
        r"expected nav_msgs/msg/Odometry",
    ):
        list(src)


def test_several_cloud_topics_need_a_choice(tmp_path):
    p = tmp_path / "two.mcap"
    with BagWriter(p) as w:
        w.write_cloud("/a", S, np.ones((1, 3), np.float32), "l")
        w.write_cloud("/b", S, np.ones((1, 3), np.float32), "l")
    with pytest.raises(
        BagError, match=r"several PointCloud2 topics \(/a, /b\); choose one with --cloud-topic"
    ):
        open_scan_source(p, IngestOptions())


def test_load_tf_from_ros1_bag(tmp_path):
    p = make_bag(tmp_path, "ros1", clouds())
    with open_bag(p) as bag:
        tf = load_tf(bag)
    T = tf.lookup("map", "os_sensor", S + S // 20)  # halfway between x = 0 and x = 1
    np.testing.assert_allclose(T[:3, 3], [0.5, 0, 1])
