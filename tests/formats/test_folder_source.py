"""Folder of per-scan clouds + trajectory as a scan source.

References: poses and expected map-frame points computed with SciPy rotations; trajectory
files and KITTI calib written by hand (text), clouds written with open3d / numpy.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.formats.sources.folder_source import FolderSource, natural_key
from mapqual.formats.sources.registry import IngestOptions, detect_kind, open_scan_source

o3d = pytest.importorskip("open3d")


def _poses(rng, n):
    out = []
    for _ in range(n):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", rng.uniform(-1, 1, 3)).as_matrix()
        T[:3, 3] = rng.normal(scale=10, size=3)
        out.append(T)
    return out


def _write_tum(path, stamps, poses):
    with open(path, "w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, T in zip(stamps, poses):
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            fh.write(f"{t} " + " ".join(repr(float(v)) for v in (*T[:3, 3], *q)) + "\n")


def _write_kitti(path, poses):
    with open(path, "w") as fh:
        for T in poses:
            fh.write(" ".join(repr(float(v)) for v in T[:3].ravel()) + "\n")


def _clouds(folder, rng, n, kind="pcd", names=None):
    out = []
    for i in range(n):
        local = rng.normal(scale=3, size=(25, 3)).astype(np.float32)
        name = names[i] if names else f"{i:06d}.{kind}"
        if kind == "bin":
            rec = np.concatenate([local, np.ones((25, 1), np.float32)], axis=1)
            rec.tofile(folder / name)
        else:
            o3d.io.write_point_cloud(
                str(folder / name),
                o3d.geometry.PointCloud(o3d.utility.Vector3dVector(local.astype(np.float64))),
            )
        out.append(local.astype(np.float64))
    return out


def test_tum_folder_of_pcd_in_natural_order(tmp_path, rng):
    names = ["scan2.pcd", "scan10.pcd", "scan1.pcd"]
    local = dict(zip(names, _clouds(tmp_path, rng, 3, names=names)))
    order = ["scan1.pcd", "scan2.pcd", "scan10.pcd"]
    assert sorted(names, key=natural_key) == order
    poses = _poses(rng, 3)
    _write_tum(tmp_path / "run.tum", ["100.0", "100.5", "101.25"], poses)
    assert detect_kind(tmp_path) == "folder"
    src = open_scan_source(tmp_path)
    assert isinstance(src, FolderSource) and len(src) == 3
    scans = list(src)
    assert [s.extra["file"] for s in scans] == order
    assert [s.stamp_ns for s in scans] == [100_000_000_000, 100_500_000_000, 101_250_000_000]
    for scan, name, T in zip(scans, order, poses):
        np.testing.assert_allclose(scan.points, local[name] @ T[:3, :3].T + T[:3, 3], atol=2e-5)
        np.testing.assert_allclose(scan.origin, T[:3, 3])
    assert src.summary.scans_kept == 3 and src.summary.points_kept == 75


def test_kitti_folder_with_times_and_calib(tmp_path, rng):
    local = _clouds(tmp_path, rng, 4, kind="bin")
    poses = _poses(rng, 4)
    _write_kitti(tmp_path / "poses.txt", poses)
    (tmp_path / "times.txt").write_text("0.0\n0.1\n0.2\n0.3\n")
    Tr = np.eye(4)
    Tr[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    Tr[:3, 3] = [0.1, -0.2, 0.3]
    (tmp_path / "calib.txt").write_text(
        "P0: " + " ".join(["0"] * 12) + "\nTr: " + " ".join(repr(float(v)) for v in Tr[:3].ravel()) + "\n"
    )
    scans = list(open_scan_source(tmp_path))
    assert [s.stamp_ns for s in scans] == [0, 100_000_000, 200_000_000, 300_000_000]
    for scan, pts, T in zip(scans, local, poses):
        M = T @ Tr  # camera pose times velodyne -> camera
        np.testing.assert_allclose(scan.points, pts @ M[:3, :3].T + M[:3, 3], atol=2e-5)
    # --extrinsics overrides calib.txt
    src = open_scan_source(tmp_path, IngestOptions(extrinsics="0 0 1 0 0 0 1"))
    first = next(iter(src))
    np.testing.assert_allclose(first.origin, poses[0][:3, 3] + poses[0][:3, :3] @ [0, 0, 1])


def test_explicit_pose_option_and_nominal_times(tmp_path, rng):
    folder = tmp_path / "clouds"
    folder.mkdir()
    _clouds(folder, rng, 3, kind="ply")
    _write_kitti(tmp_path / "gt.txt", _poses(rng, 3))
    src = open_scan_source(folder, IngestOptions(pose=f"kitti:{tmp_path / 'gt.txt'}", every=2))
    scans = list(src)
    assert src.nominal_times and [s.stamp_ns for s in scans] == [0, 200_000_000]
    assert src.summary.dropped == {"--every": 1}


def test_count_mismatch_and_missing_trajectory(tmp_path, rng):
    _clouds(tmp_path, rng, 3)
    with pytest.raises(FormatError, match="no trajectory found for this folder of clouds"):
        open_scan_source(tmp_path)
    _write_kitti(tmp_path / "poses.txt", _poses(rng, 2))
    with pytest.raises(FormatError, match=r"3 cloud files but 2 poses in .*poses\.txt"):
        open_scan_source(tmp_path)
    _write_tum(tmp_path / "x.tum", ["1", "2", "3"], _poses(rng, 3))
    with pytest.raises(FormatError, match=r"several trajectory files \(x\.tum, poses\.txt\)"):
        open_scan_source(tmp_path)
    with pytest.raises(ConfigError, match="does not apply to a folder"):
        open_scan_source(tmp_path, IngestOptions(pose="odom:/odom"))
    (tmp_path / "poses.txt").write_text("1 2 3\n")
    with pytest.raises(FormatError, match=r"poses\.txt:1: KITTI line has 3 values; expected 12"):
        open_scan_source(tmp_path, IngestOptions(pose=f"kitti:{tmp_path / 'poses.txt'}"))


def test_empty_folder_and_nan_points(tmp_path, rng):
    with pytest.raises(FormatError, match="holds no cloud file"):
        open_scan_source(tmp_path)
    bagdir = tmp_path / "run2"
    bagdir.mkdir()
    (bagdir / "run2_0.db3").write_bytes(
        b"SQLite format 3\x00"
    )  # a ROS 2 bag folder that lost its metadata.yaml
    with pytest.raises(FormatError, match="looks like a ROS 2 bag folder but has no metadata.yaml"):
        open_scan_source(bagdir)
    (bagdir / "run2_0.db3").unlink()
    bagdir.rmdir()
    rec = rng.normal(size=(10, 4)).astype(np.float32)
    rec[[2, 5], 1] = np.nan
    rec.tofile(tmp_path / "0.bin")
    np.full((3, 4), np.nan, np.float32).tofile(tmp_path / "1.bin")
    _write_kitti(tmp_path / "poses.txt", [np.eye(4), np.eye(4)])
    src = open_scan_source(tmp_path)
    scans = list(src)
    assert len(scans) == 1 and len(scans[0]) == 8
    assert src.summary.points_dropped["non-finite"] == 5
    assert src.summary.dropped == {"empty": 1}


def test_describe_folder_scan_and_world(tmp_path, rng):
    from mapqual.formats.clouds.meshes import Mesh, write_mesh
    from mapqual.formats.sources.folder_source import describe_folder

    _clouds(tmp_path, rng, 3, kind="bin")
    poses = _poses(rng, 3)
    _write_tum(tmp_path / "run.tum", ["0", "1.5", "2"], poses)
    d = describe_folder(tmp_path)
    assert d["kind"] == "folder" and d["clouds"] == 3 and d["cloud_types"] == {".bin": 3} and d["poses"] == 3
    assert d["duration_s"] == pytest.approx(2.0)
    expected = np.linalg.norm(poses[1][:3, 3] - poses[0][:3, 3]) + np.linalg.norm(
        poses[2][:3, 3] - poses[1][:3, 3]
    )
    assert d["trajectory_length"] == pytest.approx(expected)
    world = tmp_path / "w"
    world.mkdir()
    box = o3d.geometry.TriangleMesh.create_box()
    write_mesh(world / "world.ply", Mesh(np.asarray(box.vertices), np.asarray(box.triangles)))
    (world / "world.json").write_text('{"name": "w", "mesh": "world.ply", "placements": "placements.csv"}')
    (world / "placements.csv").write_text(
        "asset,model,x,y,z,yaw,sx,sy,sz,footprint\nrect,0,1,2,0,0,1,1,1,1.4\nrect,0,5,2,0,0,1,1,1,1.4\n"
    )
    d = describe_folder(world)
    assert d["kind"] == "world" and d["triangles"] == 12 and d["watertight"] is True
    assert d["assets"] == 2
