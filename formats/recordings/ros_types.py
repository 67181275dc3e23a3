"""ROS message types without a ROS install: rosbags typestores and small message builders.

* `ros2_typestore()` — the ROS 2 (Humble) types, used for CDR (ROS 2 bags, MCAP, scan logs).
* `ros1_typestore()` — the ROS 1 (Noetic) types plus ``tf2_msgs/msg/TFMessage``, which
  rosbags' ROS 1 store lacks; it is registered from its ``.msg`` definition.
* `make_time`, `make_header`, `stamp_to_ns` — builtin_interfaces/std_msgs helpers.
* `to_ros1(msg)` — converts a ROS 2 message instance into the matching ROS 1 class
  (the only structural difference for our types is ``Header.seq``).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"


@functools.cache
def ros2_typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@functools.cache
def ros1_typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    if TF_MESSAGE not in store.types:
        store.register(get_types_from_msg(TF_MESSAGE_MSG, TF_MESSAGE))
    return store


def stamp_to_ns(stamp) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time-like object (sec, nanosec)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def make_time(stamp_ns: int, store=None):
    store = store or ros2_typestore()
    stamp_ns = int(stamp_ns)
    return store.types["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )


def make_header(stamp_ns: int, frame_id: str, store=None):
    store = store or ros2_typestore()
    cls = store.types["std_msgs/msg/Header"]
    kwargs = {"stamp": make_time(stamp_ns, store), "frame_id": str(frame_id)}
    if "seq" in cls.__dataclass_fields__:
        kwargs["seq"] = 0
    return cls(**kwargs)


def make_pose_msg(translation, quat, store=None):
    store = store or ros2_typestore()
    t = [float(v) for v in translation]
    q = [float(v) for v in quat]
    return store.types["geometry_msgs/msg/Pose"](
        position=store.types["geometry_msgs/msg/Point"](x=t[0], y=t[1], z=t[2]),
        orientation=store.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def make_transform_stamped(stamp_ns: int, parent: str, child: str, translation, quat, store=None):
    store = store or ros2_typestore()
    t = [float(v) for v in translation]
    q = [float(v) for v in quat]
    tr = store.types["geometry_msgs/msg/Transform"](
        translation=store.types["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
        rotation=store.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
    )
    return store.types[TRANSFORM_STAMPED](
        header=make_header(stamp_ns, parent, store), child_frame_id=str(child), transform=tr
    )


def to_ros1(msg, store1=None):
    """Convert a ROS 2 message instance to the same-named ROS 1 class (recursively).

    Fields the ROS 1 type has and the ROS 2 one lacks (``Header.seq``) get zero.
    """
    store1 = store1 or ros1_typestore()
    return _convert(msg, store1)


def _convert(value, store1):
    if isinstance(value, (list, tuple)):
        return [_convert(v, store1) for v in value]
    if isinstance(value, np.ndarray) or not dataclasses.is_dataclass(value):
        return value
    # a rosbags message class (its __msgtype__); is_dataclass narrowed it to DataclassInstance
    typename = type(value).__msgtype__  # type: ignore[union-attr]
    cls = store1.types.get(typename)
    if cls is None:
        return value
    kwargs = {}
    for name in cls.__dataclass_fields__:
        if hasattr(value, name):
            kwargs[name] = _convert(getattr(value, name), store1)
        elif name == "seq":
            kwargs[name] = 0
        else:
            raise TypeError(f"cannot convert {typename} to ROS 1: no field {name!r}")
    return cls(**kwargs)


def make_tf_message(transforms, store=None):
    """``tf2_msgs/msg/TFMessage`` from TransformStamped instances."""
    store = store or ros2_typestore()
    return store.types[TF_MESSAGE](transforms=list(transforms))


def make_pose_stamped(stamp_ns: int, frame_id: str, translation, quat, store=None):
    store = store or ros2_typestore()
    return store.types[POSE_STAMPED](
        header=make_header(stamp_ns, frame_id, store), pose=make_pose_msg(translation, quat, store)
    )


def make_odometry(stamp_ns: int, frame_id: str, child_frame_id: str, translation, quat, store=None):
    """``nav_msgs/msg/Odometry`` with zero twist and zero covariances."""
    store = store or ros2_typestore()
    t = store.types
    zero6 = np.zeros(36, dtype=np.float64)
    vec0 = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return t[ODOMETRY](
        header=make_header(stamp_ns, frame_id, store),
        child_frame_id=str(child_frame_id),
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=make_pose_msg(translation, quat, store), covariance=zero6.copy()
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](linear=vec0, angular=vec0), covariance=zero6.copy()
        ),
    )


def pose_of(msg) -> tuple[np.ndarray, np.ndarray]:
    """(translation (3,), quaternion xyzw (4,)) of a geometry_msgs Pose or Transform."""
    if hasattr(msg, "translation"):
        p, q = msg.translation, msg.rotation
    else:
        p, q = msg.position, msg.orientation
    return np.array([p.x, p.y, p.z], dtype=np.float64), np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
