"""A bag whose embedded message definition lacks a field mapqual reads (a damaged or
hand-edited schema) is one error line naming the file, the topic and the field, for `info`
(`describe_bag`) and `build-map` (the PointCloud2 decoder), not an AttributeError."""

from __future__ import annotations

import numpy as np
import pytest
from cli_helpers import error_line, run_quiet

from mapqual.core.base.errors import BagError
from mapqual.formats.recordings import ros_types as rt
from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.bags import describe_bag
from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2

S = 1_000_000_000


def _clouds(n=3):
    rng = np.random.default_rng(3)
    return [rng.uniform(-5, 5, size=(30, 3)).astype(np.float32) for _ in range(n)]


def _write_bag(path):
    with BagWriter(path) as w:  # a bare ROS 2 MCAP
        w.write_tf(0, [("base_link", "os_sensor", [0, 0, 1], [0, 0, 0, 1])], static=True)
        for i, p in enumerate(_clouds()):
            t = S + i * S // 10
            w.write_tf(t, [("map", "base_link", [i, 0, 0], [0, 0, 0, 1])])
            w.write_cloud("/points", t, p, "os_sensor")
    return path


def _rewrite_schema(src, dst, schema_name, old, new):
    """Copy the MCAP ``src`` to ``dst`` with ``old`` replaced by ``new`` in the text of the
    schema ``schema_name`` (the message definition the bag embeds); messages unchanged."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fi, open(dst, "wb") as fo:
        reader = make_reader(fi)
        out = Writer(fo)
        out.start(profile=reader.get_header().profile, library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        edited = False
        for schema, channel, msg in reader.iter_messages():
            if schema.id not in schemas:
                text = schema.data.decode()
                if schema.name == schema_name:
                    assert old in text, text
                    text, edited = text.replace(old, new), True
                schemas[schema.id] = out.register_schema(schema.name, schema.encoding, text.encode())
            if channel.id not in channels:
                channels[channel.id] = out.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                )
            out.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        out.finish()
    assert edited
    return dst


def _ros1_mcap(path, old, new):
    """A bare MCAP in the ros1 profile (read through the mcap package, not rosbags) whose
    PointCloud2 schema has ``old`` replaced by ``new``."""
    from mcap.writer import Writer

    s1 = rt.ros1_typestore()
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1", library="test")
        msgdef, _ = s1.generate_msgdef(rt.POINTCLOUD2)
        assert old in msgdef
        sid = w.register_schema("sensor_msgs/PointCloud2", "ros1msg", msgdef.replace(old, new).encode())
        chan = w.register_channel("/points", "ros1", sid)
        for i, p in enumerate(_clouds()):
            t = S + i * S // 10
            cloud = rt.to_ros1(encode_pointcloud2(p, "os_sensor", t))
            w.add_message(chan, t, bytes(s1.serialize_ros1(cloud, rt.POINTCLOUD2)), t)
        w.finish()
    return path


CASES = {
    # the cloud's own field, and one of the PointField type it uses
    "width": ("uint32 width", "uint32 wdth", "'width'"),
    "offset": ("uint32 offset", "uint32 ofset", "'offset' (in its sensor_msgs/msg/PointField)"),
}


@pytest.fixture
def good_bag(tmp_path):
    return _write_bag(tmp_path / "good.mcap")


@pytest.mark.parametrize("case", sorted(CASES))
def test_info_and_build_map_name_the_missing_field(good_bag, tmp_path, capsys, case):
    old, new, named = CASES[case]
    assert describe_bag(good_bag)["clouds"]  # the bag as written reads (the edit is what breaks it)
    bad = _rewrite_schema(good_bag, tmp_path / "bad.mcap", "sensor_msgs/msg/PointCloud2", old, new)
    expect = (
        f"mapqual: error: {bad}: topic /points: the sensor_msgs/msg/PointCloud2 definition stored in the "
        f"bag has no field {named}"
    )
    code, err = run_quiet(["info", bad], capsys)
    assert code == 1 and error_line(err).startswith(expect), err
    out = tmp_path / "map.ot"
    code, err = run_quiet(["build-map", bad, "-o", out], capsys)
    assert code == 1 and error_line(err).startswith(expect), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "good.mcap"]  # nothing written


def test_ros1_profile_mcap_names_the_missing_field(tmp_path, capsys):
    bad = _ros1_mcap(tmp_path / "r1.mcap", "uint32 width", "uint32 wdth")
    with pytest.raises(BagError, match=r"topic /points: .* has no field 'width'"):
        describe_bag(bad)
    code, err = run_quiet(["build-map", bad, "--pose", "static", "-o", tmp_path / "m.ot"], capsys)
    assert code == 1 and "has no field 'width'" in error_line(err), err
    assert not (tmp_path / "m.ot").exists()
