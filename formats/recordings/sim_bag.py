"""Simulated lidar runs written as real ROS bags (what ``mapqual simulate`` records).

`write_simulation_bag` runs a `mapqual.core.sim.experiments.Experiment` frame by frame into
a ROS 1 or ROS 2 bag: the organized PointCloud2 in the lidar frame (Ouster point layout,
NaN = no return, per-point ``t`` = the column's firing time in ns after the header stamp,
as the Ouster driver writes it), ``/tf`` map -> base_link (the mapping pose, noise
included: one TFMessage per sweep holding the pose at the sweep's first and last column —
the same pose for a sweep taken at rest, so deskewing leaves it alone — or
`SWEEP_POSE_SAMPLES` poses along a sweep taken while moving),
``/tf_static`` base_link -> lidar, ``/ground_truth/pose`` (the true base pose) and one
``/mapqual/provenance`` record. Also used by ``explore --bag`` for its recorded sweeps.
"""

from __future__ import annotations

import json

BASE_FRAME = "base_link"
MAP_FRAME = "map"
GROUND_TRUTH_TOPIC = "/ground_truth/pose"
PROVENANCE_TOPIC = "/mapqual/provenance"
DEFAULT_TOPICS = {
    "os1-16": "/ouster/points",
    "os1-64": "/ouster/points",
    "vlp-16": "/velodyne_points",
    "bpearl": "/rslidar_points",
}


def write_simulation_bag(
    path,
    experiment,
    fmt: str = "ros2",
    cloud_topic: str | None = None,
    record: dict | None = None,
    progress=None,
    rosbag2_version: int | None = None,
) -> dict:
    """Run ``experiment`` (a `sim_experiments.Experiment`) into a bag; returns counts.
    ``rosbag2_version``: the ROS 2 bag's metadata version (`bag_versions.ROSBAG2_VERSIONS`;
    default `bag_versions.DEFAULT_ROSBAG2_VERSION`, which ROS 2 Humble reads).

    Topics: the organized PointCloud2 (Ouster point layout, lidar frame, NaN = no return),
    ``/tf`` map -> base_link (mapping pose), ``/tf_static`` base_link -> lidar frame,
    ``/ground_truth/pose`` (PoseStamped, true base pose in map), ``/mapqual/provenance``.
    """
    import numpy as np

    from mapqual.core.base.transforms import invert_pose, matrix_to_quat
    from mapqual.formats.recordings import ros_types as rt
    from mapqual.formats.recordings.bag_writer import DEFAULT_ROSBAG2_VERSION, BagWriter
    from mapqual.formats.recordings.pointcloud2 import OUSTER_DTYPE, make_structured
    from mapqual.formats.recordings.ros_types import ros2_typestore

    sensor = experiment.simulator.sensor
    topic = cloud_topic or DEFAULT_TOPICS.get(sensor.name, "/points")
    mount = experiment.simulator.mount
    rows = np.broadcast_to(
        np.arange(sensor.channels, dtype=np.uint16)[:, None], (sensor.channels, sensor.columns)
    )
    col_t = sensor.column_times_ns()
    times = np.broadcast_to(col_t[None, :], (sensor.channels, sensor.columns))
    n_points = n_scans = 0
    first = True
    version = DEFAULT_ROSBAG2_VERSION if rosbag2_version is None else rosbag2_version
    with BagWriter(path, format=fmt, version=version) as bag:
        for frame in experiment:
            stamp = frame.stamp_ns
            if first:
                bag.write_tf(
                    stamp,
                    [(BASE_FRAME, sensor.frame_id, mount[:3, 3], matrix_to_quat(mount[:3, :3]))],
                    static=True,
                )
                if record is not None:
                    msg = ros2_typestore().types["std_msgs/msg/String"](
                        data=json.dumps(record, sort_keys=True)
                    )
                    bag.write(PROVENANCE_TOPIC, stamp, msg)
                first = False
            Tm, Tt = frame.mapping_pose, frame.true_pose
            during = getattr(frame, "sweep_poses", None)
            noise = None if np.array_equal(Tm, Tt) else Tm @ invert_pose(Tt)  # the same along the sweep
            items = []
            for off, P in during or [(0, Tt), (int(col_t[-1]), Tt)]:
                M = Tm if during is None else (P if noise is None else noise @ P)
                items.append(
                    rt.make_transform_stamped(
                        stamp + int(off), MAP_FRAME, BASE_FRAME, M[:3, 3], matrix_to_quat(M[:3, :3])
                    )
                )
            bag.write("/tf", stamp, rt.make_tf_message(items))
            bag.write_pose(GROUND_TRUTH_TOPIC, stamp, MAP_FRAME, Tt[:3, 3], matrix_to_quat(Tt[:3, :3]))
            sw = frame.sweep
            valid = np.isfinite(sw.ranges)
            cosi = np.where(valid, sw.cos_incidence, 0.0)
            cloud = make_structured(
                sw.points,
                OUSTER_DTYPE,
                intensity=(1000.0 * cosi).astype(np.float32),
                reflectivity=np.round(255 * cosi).astype(np.uint16),
                ring=rows,
                range=np.where(valid, np.round(np.nan_to_num(sw.ranges) * 1000.0), 0).astype(np.uint32),
                t=times,
            )
            bag.write_cloud(topic, stamp, cloud, sensor.frame_id)
            n_points += int(valid.sum())
            n_scans += 1
            if progress:
                progress(1)
    return {"scans": n_scans, "points": n_points, "cloud_topic": topic, "topics": dict(bag.counts)}
