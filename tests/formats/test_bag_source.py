"""The bag scan source against hand-composed poses (SciPy rotations, numpy), per pose source."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from mapqual.core.base.errors import ConfigError, IngestError
from mapqual.formats.recordings import ros_types as rt
from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.pointcloud2 import OUSTER_DTYPE, make_structured
from mapqual.formats.sources.registry import IngestOptions, IngestSummary, open_scan_source
from mapqual.formats.sources.scan_filters import ScanPipeline

S = 1_000_000_000
Q_MAP_ODOM = Rotation.from_euler("z", 90, degrees=True).as_quat()
T_MAP_ODOM = np.array([10.0, -2.0, 0.0])
Q_BASE_SENSOR = Rotation.from_euler("xyz", [0.0, 0.1, 0.2]).as_quat()
T_BASE_SENSOR = np.array([0.3, 0.0, 0.8])


def hom(t, q):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = t
    return T


def odom_pose(k):
    """Robot pose in odom at TF sample k (10 Hz from t = 1 s)."""
    return np.array([0.2 * k, 0.05 * k * k, 0.0]), Rotation.from_euler("z", 0.1 * k).as_quat()


def base_at(t_ns):
    """Hand interpolation of the odom->base_link samples (linear + SciPy Slerp)."""
    k = (t_ns - S) / (S / 10)
    k0 = int(np.floor(k))
    a = k - k0
    (p0, q0), (p1, q1) = odom_pose(k0), odom_pose(k0 + 1)
    q = Slerp([0, 1], Rotation.from_quat([q0, q1]))([a])[0].as_quat()
    return hom((1 - a) * p0 + a * p1, q)


SENSOR_PTS = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.5], [3.0, -1.0, 2.0], [-4.0, 0.25, -0.5]], np.float32)


def write_bag(
    path, n_scans=5, scan_offset=S // 20, tf=True, static=True, skip_tf=(), cloud=None, extra=None, fmt="ros2"
):
    with BagWriter(path, format=fmt) as w:
        if static:
            w.write_tf(
                0,
                [
                    ("map", "odom", T_MAP_ODOM, Q_MAP_ODOM),
                    ("base_link", "os_sensor", T_BASE_SENSOR, Q_BASE_SENSOR),
                ],
                static=True,
            )
        for k in range(n_scans + 1):
            t = S + k * S // 10
            p, q = odom_pose(k)
            if tf and k not in skip_tf:
                w.write_tf(t, [("odom", "base_link", p, q)])
            w.write_odometry("/odom", t, "odom", "base_link", p, q)
            if k < n_scans:
                ts = t + scan_offset
                w.write_cloud("/os_cloud", ts, SENSOR_PTS if cloud is None else cloud(k), "os_sensor")
        if extra:
            extra(w)
    return path


def expected_points(t_ns, base=None):
    T = (
        hom(T_MAP_ODOM, Q_MAP_ODOM)
        @ (base_at(t_ns) if base is None else base)
        @ hom(T_BASE_SENSOR, Q_BASE_SENSOR)
    )
    return T, SENSOR_PTS.astype(np.float64) @ T[:3, :3].T + T[:3, 3]


@pytest.mark.parametrize("fmt", ["ros2", "ros1"])
def test_tf_chain_interpolated_at_cloud_stamp(tmp_path, fmt):
    p = write_bag(tmp_path / ("run.bag" if fmt == "ros1" else "run.mcap"), fmt=fmt)
    src = open_scan_source(p, IngestOptions())
    scans = list(src)
    assert len(scans) == 5 and len(src) == 5
    for k, s in enumerate(scans):
        t = S + k * S // 10 + S // 20
        assert s.stamp_ns == t and s.frame_id == "map"
        T, pts = expected_points(t)
        np.testing.assert_allclose(s.points, pts, atol=2e-5)
        np.testing.assert_allclose(s.origin, T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(Rotation.from_quat(s.orientation).as_matrix(), T[:3, :3], atol=1e-9)
    assert src.summary.as_dict() == {
        "scans_read": 5,
        "scans_kept": 5,
        "points_read": 20,
        "points_kept": 20,
        "scans_dropped": {},
        "points_dropped": {},
    }


def test_organized_ouster_noreturns_and_empty_clouds(tmp_path):
    rng = np.random.default_rng(1)
    grids = []

    def cloud(k):
        xyz = rng.uniform(1, 10, size=(16, 8, 3)).astype(np.float32)
        if k == 1:
            xyz[:] = np.nan  # all no-returns: empty scan
        elif k == 2:
            xyz[:] = 0.0  # Velodyne-style zero no-returns everywhere
        else:
            xyz[rng.random((16, 8)) < 0.3] = np.nan
            xyz[0, :2] = 0.0
            xyz[1, 0] = [np.inf, 1, 1]
        grids.append(xyz)
        return make_structured(xyz, OUSTER_DTYPE, ring=np.repeat(np.arange(16), 8).reshape(16, 8))

    p = write_bag(tmp_path / "o.mcap", n_scans=4, cloud=cloud)
    src = open_scan_source(p, IngestOptions())
    scans = list(src)
    valid = [np.isfinite(g).all(-1) & (g != 0).any(-1) for g in grids]
    assert [len(s) for s in scans] == [int(valid[0].sum()), int(valid[3].sum())]
    summ = src.summary
    assert summ.dropped == {"empty": 2}
    assert summ.points_read == 4 * 128
    assert summ.points_dropped == {"no return": int(sum((~v).sum() for v in valid))}
    T, _ = expected_points(scans[1].stamp_ns)
    ref = grids[3][valid[3]].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(scans[1].points, ref, atol=5e-5)


def test_missing_link_and_gap_become_clear_errors(tmp_path):
    p = write_bag(tmp_path / "nolink.mcap", tf=False)
    with pytest.raises(IngestError, match=r"no scan kept out of 5 read.*missing link 'odom' -> 'base_link'"):
        list(open_scan_source(p, IngestOptions()))
    # odom->base_link at 1.0 s and 1.5 s only: every scan falls in a 0.5 s gap
    p2 = write_bag(tmp_path / "gap.mcap", skip_tf=(1, 2, 3, 4))
    src = open_scan_source(p2, IngestOptions())
    with pytest.raises(
        IngestError, match=r"samples at 1.000 s and 1.500 s are 0.5 s apart > --max-pose-gap 0.1"
    ):
        list(src)
    ok = list(open_scan_source(p2, IngestOptions(max_pose_gap=0.6)))
    assert len(ok) == 5


def test_partial_tf_drops_and_counts(tmp_path):
    # the first scan (1.05 s) precedes the first odom->base_link sample (1.1 s)
    p = write_bag(tmp_path / "late.mcap", skip_tf=(0,))
    src = open_scan_source(p, IngestOptions())
    scans = list(src)
    assert len(scans) == 4
    assert src.summary.dropped == {"no transform": 1}
    assert src.summary.points_dropped == {"no transform": 4}
    assert "does not extrapolate" in src.notes["no transform"]
    # 1 of 5 scans lost to a problem of the recording: over 10 %, named in a warning
    # (ingest, build-map, stats)
    assert src.summary.loss_note() == "1 of 5 scans dropped (no transform: 1); the output holds 4"
    assert src.summary.loss_note(share=0.25) is None


def test_start_end_every(tmp_path):
    p = write_bag(tmp_path / "w.mcap", n_scans=10)
    # first message is the static TF at t = 0: the window is relative to it
    src = open_scan_source(p, IngestOptions(start=1.2, end=1.75, every=2))
    stamps = [s.stamp_ns for s in src]
    window = [S + k * S // 10 + S // 20 for k in range(10) if 1.2 <= 1 + k / 10 + 0.05 <= 1.75]
    assert stamps == window[::2]
    assert src.summary.dropped == {"--every": len(window) - len(window[::2])}
    assert src.summary.scans_read == len(window)
    assert (
        src.notes["outside --start/--end"]
        == f"{10 - len(window)} of 10 scans lie outside --start/--end and were not read"
    )


def test_odom_pose_source_chains_child_frame(tmp_path):
    p = write_bag(tmp_path / "odom.mcap")
    scans = list(open_scan_source(p, IngestOptions(pose="odom:/odom", fixed_frame="odom")))
    T, _ = expected_points(scans[2].stamp_ns)
    T_odom = np.linalg.inv(hom(T_MAP_ODOM, Q_MAP_ODOM)) @ T
    np.testing.assert_allclose(scans[2].origin, T_odom[:3, 3], atol=1e-9)
    # fixed frame 'map': odom poses are lifted through the static map->odom transform
    scans_map = list(open_scan_source(p, IngestOptions(pose="odom:/odom")))
    np.testing.assert_allclose(scans_map[2].points, expected_points(scans[2].stamp_ns)[1], atol=2e-5)


def test_pose_topic_tum_and_kitti_sources(tmp_path):
    def poses(w):
        cls = rt.ros2_typestore().types
        for k in range(6):
            t = S + k * S // 10
            p, q = odom_pose(k)
            msg = cls[rt.POSE_COV_STAMPED](
                header=rt.make_header(t, "map"),
                pose=cls["geometry_msgs/msg/PoseWithCovariance"](
                    pose=rt.make_pose_msg(p, q), covariance=np.zeros(36)
                ),
            )
            w.write("/sensor_pose", t, msg)

    p = write_bag(tmp_path / "pose.mcap", extra=poses)
    src = open_scan_source(p, IngestOptions(pose="pose:/sensor_pose"))
    scans = list(src)
    t = scans[3].stamp_ns
    # the pose topic gives the body (base_link) pose; the static base_link -> os_sensor mounts the lidar
    B = base_at(t) @ hom(T_BASE_SENSOR, Q_BASE_SENSOR)
    np.testing.assert_allclose(scans[3].points, SENSOR_PTS @ B[:3, :3].T + B[:3, 3], atol=2e-5)
    assert "static TF parent of 'os_sensor'" in src.notes["pose frame"]
    # without a static mount the poses are the sensor's own
    bare = write_bag(tmp_path / "bare.mcap", static=False, extra=poses)
    s0 = list(open_scan_source(bare, IngestOptions(pose="pose:/sensor_pose")))[3]
    B0 = base_at(t)
    np.testing.assert_allclose(s0.points, SENSOR_PTS @ B0[:3, :3].T + B0[:3, 3], atol=2e-5)

    tum = tmp_path / "traj.tum"
    tum.write_text(
        "# t x y z qx qy qz qw\n"
        + "".join(
            f"{1 + k / 10:.9f} " + " ".join(f"{v:.12f}" for v in (*odom_pose(k)[0], *odom_pose(k)[1])) + "\n"
            for k in range(6)
        )
    )
    scans_tum = list(open_scan_source(p, IngestOptions(pose=f"tum:{tum}")))
    np.testing.assert_allclose(scans_tum[3].points, scans[3].points, atol=1e-5)

    kitti = tmp_path / "poses.txt"
    kitti.write_text(
        "".join(" ".join(f"{v:.12e}" for v in hom(*odom_pose(k))[:3].ravel()) + "\n" for k in range(5))
    )
    by_index = list(open_scan_source(p, IngestOptions(pose=f"kitti:{kitti}")))
    H = hom(*odom_pose(3)) @ hom(T_BASE_SENSOR, Q_BASE_SENSOR)
    np.testing.assert_allclose(by_index[3].points, SENSOR_PTS @ H[:3, :3].T + H[:3, 3], atol=2e-5)
    (tmp_path / "times.txt").write_text("".join(f"{1 + k / 10 + 0.05:.2f}\n" for k in range(5)))
    timed = list(open_scan_source(p, IngestOptions(pose=f"kitti:{kitti}")))  # times.txt beside it
    np.testing.assert_allclose(timed[3].points, by_index[3].points, atol=1e-6)


def test_extrinsics_override(tmp_path):
    p = write_bag(tmp_path / "ex.mcap")
    q = Rotation.from_euler("z", -0.5).as_quat()
    ext = tmp_path / "ext.json"
    ext.write_text(
        json.dumps({"matrix": hom([0, 0, 2.0], q).tolist(), "parent": "base_link", "child": "os_sensor"})
    )
    for spec in (str(ext), f"0 0 2 {q[0]} {q[1]} {q[2]} {q[3]}", "0 0 2 0 0 -0.5"):
        s = list(open_scan_source(p, IngestOptions(extrinsics=spec)))[1]
        T = hom(T_MAP_ODOM, Q_MAP_ODOM) @ base_at(s.stamp_ns) @ hom([0, 0, 2.0], q)
        np.testing.assert_allclose(s.points, SENSOR_PTS @ T[:3, :3].T + T[:3, 3], atol=2e-5)


def test_motion_and_turning_filters(tmp_path):
    def still(w):
        pass

    p = tmp_path / "still.mcap"
    with BagWriter(p) as w:
        w.write_tf(0, [("map", "os_sensor", [0, 0, 0], [0, 0, 0, 1])], static=True)
        for k in range(6):
            w.write_cloud("/c", S + k * S // 10, SENSOR_PTS, "os_sensor")
    src = open_scan_source(p, IngestOptions(motion_filter=True))
    assert len(list(src)) == 1 and src.summary.dropped == {"motion filter": 5}
    # turning: yaw 0.1 rad per 0.1 s = 1 rad/s between TF samples
    p2 = write_bag(tmp_path / "turn.mcap")
    src = open_scan_source(p2, IngestOptions(max_yaw_rate=0.5))
    assert len(list(src)) == 1 and src.summary.dropped == {"turning filter": 4}
    assert len(list(open_scan_source(p2, IngestOptions(max_yaw_rate=2.0)))) == 5
    with pytest.raises(ConfigError, match="--every must be >= 1"):
        open_scan_source(p2, IngestOptions(every=0))


def test_noise_levels_seeded_and_consistent(tmp_path):
    p = write_bag(tmp_path / "n.mcap")
    clean = list(open_scan_source(p, IngestOptions()))
    a = list(open_scan_source(p, IngestOptions(pose_noise_level=2, seed=4)))
    b = list(open_scan_source(p, IngestOptions(pose_noise_level=2, seed=4)))
    c = list(open_scan_source(p, IngestOptions(pose_noise_level=2, seed=5)))
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a, b))
    assert not np.allclose(a[0].origin, c[0].origin)
    for s, ref in zip(a, clean):
        Rn, R0 = Rotation.from_quat(s.orientation), Rotation.from_quat(ref.orientation)
        d = (Rn * R0.inv()).as_rotvec()
        np.testing.assert_allclose(d[:2], 0, atol=1e-12)  # yaw only: a rotation about the fixed z axis
        # the points follow the noisy pose: sensor points through (origin, orientation)
        np.testing.assert_allclose(s.points, SENSOR_PTS @ Rn.as_matrix().T + s.origin, atol=5e-5)
        assert 0 < np.linalg.norm(s.origin - ref.origin) < 0.5


def test_noise_statistics_match_table_3_2():
    opts = IngestOptions(pose_noise_level=2, seed=0)
    pipe = ScanPipeline(opts, IngestSummary())
    d = np.array([pipe.perturb(np.eye(4))[:3, 3] for _ in range(2000)])
    yaw = np.array([np.arctan2(m[1, 0], m[0, 0]) for m in (pipe.perturb(np.eye(4)) for _ in range(2000))])
    assert np.std(d, axis=0) == pytest.approx([0.05] * 3, rel=0.06)
    assert np.std(yaw) == pytest.approx(0.01, rel=0.06)
    rpy = ScanPipeline(IngestOptions(pose_noise_level=1, noise_all_axes=True), IngestSummary())
    rots = Rotation.from_matrix(np.array([rpy.perturb(np.eye(4))[:3, :3] for _ in range(2000)]))
    assert np.std(rots.as_euler("xyz"), axis=0) == pytest.approx([0.005] * 3, rel=0.06)


def test_transform_file_applied(tmp_path):
    p = write_bag(tmp_path / "t.mcap")
    A = hom([100.0, 200.0, 5.0], Rotation.from_euler("z", 0.3).as_quat())
    f = tmp_path / "align.txt"
    f.write_text("# from mapqual align\n" + "\n".join(" ".join(f"{v:.17g}" for v in row) for row in A) + "\n")
    s = list(open_scan_source(p, IngestOptions(transform=str(f))))[0]
    _, pts = expected_points(s.stamp_ns)
    np.testing.assert_allclose(s.points, pts @ A[:3, :3].T + A[:3, 3], atol=1e-4)


def test_clouds_the_reader_never_returns_are_counted(tmp_path, monkeypatch):
    """A damaged chunk can hide a message from the reader: the file's own count says so."""
    from mapqual.formats.sources import bag_source

    p = write_bag(tmp_path / "ok.mcap")
    real = bag_source.Bag.messages

    def losing(self, topics, *a, **k):
        seen = 0
        for item in real(self, topics, *a, **k):
            if item[0] == topics[0]:
                seen += 1
                if seen == 2:
                    continue  # the second cloud is lost
            yield item

    monkeypatch.setattr(bag_source.Bag, "messages", losing)
    src = open_scan_source(p, IngestOptions())
    assert len(list(src)) == 4
    assert src.summary.dropped == {"unreadable": 1}
    assert "lists 5 messages on" in src.notes["unreadable"] and "4 could be read" in src.notes["unreadable"]
    assert src.summary.loss_note() == "1 of 5 scans dropped (unreadable: 1); the output holds 4"


def test_info_describes_a_bag_with_a_bad_transform(tmp_path):
    from mapqual.formats.recordings.bags import describe_bag

    def extra(w):
        w.write_tf(
            S + 3 * S // 10 + 5,
            [("odom", "base_link", np.array([np.nan, 0.0, 0.0]), np.array([0, 0, 0, 1.0]))],
        )

    d = describe_bag(write_bag(tmp_path / "nan_tf.mcap", extra=extra))
    assert d["tf_tree"] is None and "'odom' -> 'base_link' at 1.300 s is not finite" in d["tf_problem"]
    assert {t["name"] for t in d["topics"]} >= {"/tf", "/os_cloud"} and d["clouds"]["/os_cloud"]["width"] == 4
    assert "tf_problem" not in describe_bag(write_bag(tmp_path / "ok.mcap"))
