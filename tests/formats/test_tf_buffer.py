"""TF buffer lookups against SciPy rotations / Slerp and hand-composed chains."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from mapqual.core.base.errors import TransformError
from mapqual.formats.recordings.ros_types import make_tf_message, make_transform_stamped
from mapqual.formats.recordings.tf_buffer import TfBuffer

S = 1_000_000_000


def hom(t, q):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = t
    return T


@pytest.fixture
def chain():
    """map -> odom (dynamic, 10 Hz) -> base_link (dynamic) -> mount (static) -> os_sensor (static)."""
    rng = np.random.default_rng(3)
    buf = TfBuffer(max_pose_gap=0.15, source="test.bag")
    data = {}
    q_mount, t_mount = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_quat(), np.array([0.2, 0.0, 0.5])
    q_sens, t_sens = Rotation.from_euler("z", 0.7).as_quat(), np.array([0.0, 0.1, 0.05])
    buf.add_transform("base_link", "mount", 0, t_mount, q_mount, static=True)
    buf.add_transform("/mount", "/os_sensor", 0, t_sens, q_sens, static=True)  # ROS 1 style slashes
    for i in range(11):
        st = 10 * S + i * S // 10
        q1 = Rotation.from_euler("xyz", rng.uniform(-0.3, 0.3, 3)).as_quat()
        q2 = Rotation.from_euler("xyz", [0, 0, rng.uniform(-3, 3)]).as_quat()
        t1, t2 = rng.uniform(-5, 5, 3), rng.uniform(-5, 5, 3)
        buf.add_transform("map", "odom", st, t1, q1)
        buf.add_transform("odom", "base_link", st, t2, q2)
        data[st] = (t1, q1, t2, q2)
    return buf, data, hom(t_mount, q_mount) @ hom(t_sens, q_sens)


def test_chain_at_sample_times(chain):
    buf, data, T_base_sensor = chain
    st = sorted(data)[4]
    t1, q1, t2, q2 = data[st]
    expect = hom(t1, q1) @ hom(t2, q2) @ T_base_sensor
    np.testing.assert_allclose(buf.lookup("map", "os_sensor", st), expect, atol=1e-12)
    np.testing.assert_allclose(buf.lookup("os_sensor", "map", st), np.linalg.inv(expect), atol=1e-12)
    np.testing.assert_allclose(
        buf.lookup("/base_link", "os_sensor", 123), T_base_sensor, atol=1e-12
    )  # static: timeless
    np.testing.assert_allclose(buf.lookup("map", "map", st), np.eye(4))


def test_interpolation_linear_and_slerp(chain):
    buf, data, T_base_sensor = chain
    s0, s1 = sorted(data)[2:4]
    a = 0.3
    t = s0 + int(a * (s1 - s0))
    a = (t - s0) / (s1 - s0)
    parts = []
    for k in (0, 2):
        tr = (1 - a) * data[s0][k] + a * data[s1][k]
        rot = Slerp([0, 1], Rotation.from_quat([data[s0][k + 1], data[s1][k + 1]]))([a])[0]
        parts.append(hom(tr, rot.as_quat()))
    expect = parts[0] @ parts[1] @ T_base_sensor
    np.testing.assert_allclose(buf.lookup("map", "os_sensor", t), expect, atol=1e-9)


def test_sibling_frames_share_an_ancestor():
    buf = TfBuffer()
    buf.add_transform("base_link", "left", 0, [0, 1, 0], [0, 0, 0, 1], static=True)
    buf.add_transform(
        "base_link", "right", 0, [0, -1, 0], Rotation.from_euler("z", np.pi).as_quat(), static=True
    )
    T = buf.lookup("left", "right", 5)
    # a point at the origin of 'right' is 2 m to the -y of 'left'
    np.testing.assert_allclose(T @ [0, 0, 0, 1], [0, -2, 0, 1], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], Rotation.from_euler("z", np.pi).as_matrix(), atol=1e-12)


def test_missing_link_is_named():
    buf = TfBuffer(source="run.bag")
    buf.add_transform("map", "odom", 0, [0, 0, 0], [0, 0, 0, 1], static=True)
    buf.add_transform("base_link", "os_sensor", 0, [0, 0, 1], [0, 0, 0, 1], static=True)
    with pytest.raises(
        TransformError, match=r"no transform from 'os_sensor' to 'map': missing link 'odom' -> 'base_link'"
    ):
        buf.lookup("map", "os_sensor", 0)
    with pytest.raises(
        TransformError, match=r"frame 'camera' does not appear.*known frames: base_link, map, odom, os_sensor"
    ):
        buf.lookup("map", "camera", 0)


def test_gap_and_extrapolation_errors():
    buf = TfBuffer(max_pose_gap=0.1, source="run.bag")
    buf.add_transform("odom", "base_link", 12_300_000_000, [0, 0, 0], [0, 0, 0, 1])
    buf.add_transform("odom", "base_link", 13_100_000_000, [1, 0, 0], [0, 0, 0, 1])
    with pytest.raises(
        TransformError,
        match=r"nearest 'odom'->'base_link' samples at 12.300 s and 13.100 s are 0.8 s apart "
        r"> --max-pose-gap 0.1",
    ):
        buf.lookup("odom", "base_link", 12_500_000_000)
    with pytest.raises(TransformError, match=r"0.200 s after the last sample"):
        buf.lookup("odom", "base_link", 13_300_000_000)
    with pytest.raises(TransformError, match=r"before the first sample"):
        buf.lookup("odom", "base_link", 12_000_000_000)
    loose = TfBuffer(max_pose_gap=1.0)
    loose.add_transform("odom", "base_link", 12_300_000_000, [0, 0, 0], [0, 0, 0, 1])
    loose.add_transform("odom", "base_link", 13_100_000_000, [1, 0, 0], [0, 0, 0, 1])
    np.testing.assert_allclose(loose.lookup("odom", "base_link", 12_500_000_000)[:3, 3], [0.25, 0, 0])


def test_tf_messages_and_frames_table():
    buf = TfBuffer()
    static = make_tf_message([make_transform_stamped(0, "base_link", "os_sensor", [0, 0, 1], [0, 0, 0, 1])])
    buf.add_tf_message(static, static=True)
    for i in range(21):
        msg = make_tf_message(
            [make_transform_stamped(5 * S + i * S // 20, "map", "base_link", [i, 0, 0], [0, 0, 0, 1])]
        )
        buf.add_tf_message(msg)
    buf.add_transform("other_parent", "base_link", 5 * S, [0, 0, 0], [0, 0, 0, 1])
    rows = {r["frame"]: r for r in buf.frames()}
    assert rows["map"]["parent"] is None
    assert rows["base_link"]["parent"] == "map" and rows["base_link"]["static"] is False
    assert rows["base_link"]["rate_hz"] == pytest.approx(20.0)
    assert rows["base_link"]["conflicting_parents"] == ["other_parent"]
    assert rows["os_sensor"]["static"] is True
    np.testing.assert_allclose(buf.lookup("map", "os_sensor", 5 * S + S // 40)[:3, 3], [0.5, 0, 1])
