"""Single point clouds and folders of survey files as scan sources: build-map, stats, ingest
(formats/sources/cloud_source.py), with files written here by mapqual's cloud writers."""

import json
import math

import numpy as np
import pytest
from cli_helpers import error_line, run_cli
from scipy.spatial.transform import Rotation

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.grid import coord_to_key
from mapqual.core.base.transforms import make_pose
from mapqual.formats.clouds.reader import write_cloud, write_stations
from mapqual.formats.clouds.station import Station
from mapqual.formats.products.grid_npz import load_grid_npz
from mapqual.formats.products.stats_file import read_table
from mapqual.formats.recordings.scanlog import write_scanlog
from mapqual.formats.sources.registry import IngestOptions, open_scan_source

RES = "0.25"
ORIGIN = np.array([1.25, -0.5, 1.0])


def _points(rng, n=400):
    """Points on multiples of 1/8 m (exact in float32, LAS's 1 mm scale and any sum of them)."""
    return rng.integers(-48, 48, (n, 3)).astype(np.float64) / 8.0


def _build(source, out, capsys, *extra):
    code, _, err = run_cli(["build-map", source, "-o", out, "--res", RES, *extra], capsys)
    assert code == 0, err
    return load_grid_npz(out)


def _same_grid(a, b):
    assert a.res == b.res
    np.testing.assert_array_equal(a.origin_key, b.origin_key)
    assert a.values.dtype == b.values.dtype
    np.testing.assert_array_equal(a.values, b.values)  # NaN (unknown) equal to NaN: bit for bit


def _tum_folder(folder, local, origin):
    """The same scan as a folder of scans: sensor-frame points and a one-pose TUM trajectory."""
    folder.mkdir()
    write_cloud(folder / "000000.pcd", local)
    (folder / "run.tum").write_text("0.0 " + " ".join(repr(float(v)) for v in origin) + " 0 0 0 1\n")


def test_pcd_viewpoint_is_the_origin_bit_identical_to_a_folder_with_a_trajectory(tmp_path, rng, capsys):
    pts = _points(rng)
    yaw = make_pose(ORIGIN, Rotation.from_euler("z", 30, degrees=True).as_quat())
    write_cloud(tmp_path / "scan.pcd", pts, transform=yaw)  # VIEWPOINT: origin and a turn
    _tum_folder(tmp_path / "folder", pts - ORIGIN, ORIGIN)
    a = _build(tmp_path / "scan.pcd", tmp_path / "a.npz", capsys)
    b = _build(tmp_path / "folder", tmp_path / "b.npz", capsys)
    _same_grid(a, b)
    counts = a.counts()
    assert counts["occupied"] > 100 and counts["free"] > counts["occupied"]
    # the origin, not (0, 0, 0), starts the rays: the voxel holding it is free
    k = coord_to_key(ORIGIN[None], a.res)[0] - a.origin_key
    assert a.values[tuple(k)] < 0
    # the scan's orientation does not turn the points (they are stored in the map frame)
    scan = next(iter(open_scan_source(tmp_path / "scan.pcd")))
    np.testing.assert_array_equal(scan.points, pts.astype(np.float32))
    np.testing.assert_array_equal(scan.origin, ORIGIN)


def test_ply_needs_origin_then_maps_as_the_pcd(tmp_path, rng, capsys):
    pts = _points(rng)
    write_cloud(tmp_path / "scan.ply", pts)
    code, _, err = run_cli(
        ["build-map", tmp_path / "scan.ply", "-o", tmp_path / "m.npz", "--res", RES], capsys
    )
    line = error_line(err)
    assert code == 1 and "scan.ply: a PLY file states no sensor origin" in line
    assert "--origin X Y Z" in line and "--pose static" in line
    assert not (tmp_path / "m.npz").exists()
    a = _build(tmp_path / "scan.ply", tmp_path / "a.npz", capsys, "--origin", *map(str, ORIGIN))
    write_cloud(tmp_path / "scan.pcd", pts, transform=make_pose(ORIGIN, [0, 0, 0, 1]))
    _same_grid(a, _build(tmp_path / "scan.pcd", tmp_path / "b.npz", capsys))
    # --pose static (bare: identity) maps from (0, 0, 0): another map
    c = _build(tmp_path / "scan.ply", tmp_path / "c.npz", capsys, "--pose", "static")
    _same_grid(c, _build(tmp_path / "scan.ply", tmp_path / "d.npz", capsys, "--origin", "0", "0", "0"))
    assert not (
        a.origin_key.tolist() == c.origin_key.tolist() and np.array_equal(a.values, c.values, equal_nan=True)
    )


def test_folder_of_two_las_files_gives_two_scans(tmp_path, rng, capsys):
    pytest.importorskip("laspy")
    folder = tmp_path / "survey"
    folder.mkdir()
    clouds = {"tile_10.las": _points(rng, 50), "tile_2.las": _points(rng, 60) + 20}
    for name, pts in clouds.items():
        write_cloud(folder / name, pts)
    code, _, err = run_cli(["ingest", folder, "-o", tmp_path / "log.mcap"], capsys)
    line = error_line(err)
    assert code == 1 and "no trajectory found for this folder of clouds" in line
    assert "tile_2.las (a LAS file) states no sensor origin" in line and "--origin" in line
    code, _, err = run_cli(
        ["ingest", folder, "-o", tmp_path / "log.mcap", "--origin", "0", "0", "1.5"], capsys
    )
    assert code == 0, err
    scans = list(open_scan_source(tmp_path / "log.mcap"))
    assert len(scans) == 2
    for scan, name in zip(scans, ["tile_2.las", "tile_10.las"]):
        np.testing.assert_array_equal(scan.points, clouds[name].astype(np.float32))
        np.testing.assert_array_equal(scan.origin, [0, 0, 1.5])


def test_stats_on_a_folder_of_pcds_with_their_viewpoints(tmp_path, capsys):
    """Two stations seeing one point, as tests/cli/test_stats_cli.py's scan log: the same values."""
    folder = tmp_path / "stations"
    folder.mkdir()
    target = np.array([[0.5, 0.5, 0.5]])
    for name, o in (("a.pcd", [10.5, 0.5, 0.5]), ("b.pcd", [0.5, 10.5, 0.5])):
        write_cloud(folder / name, target, transform=make_pose(o, [0, 0, 0, 1]))
    out = tmp_path / "res" / "stats.npz"
    code, _, err = run_cli(["stats", folder, "-o", out, "--sectors", "32", "--no-plots"], capsys)
    assert code == 0, err
    cols, _ = read_table(out.with_suffix(".csv"))
    row = int(np.flatnonzero((cols["ix"] == 0) & (cols["iy"] == 0) & (cols["iz"] == 0))[0])
    assert cols["n_obs"][row] == 2 and cols["n_omega"][row] == 2 and cols["n_hits"][row] == 2
    assert cols["sigma_theta"][row] == pytest.approx(1 - math.sqrt(2) / 2)
    assert cols["r_min"][row] == pytest.approx(10.0)


@pytest.mark.parametrize("suffix", [".ptx", ".e57"])
def test_stations_are_scans_and_origin_is_refused_elsewhere(tmp_path, rng, capsys, suffix):
    if suffix == ".e57":
        pytest.importorskip("pye57")
    poses = [
        make_pose([0, 0, 1], [0, 0, 0, 1]),
        make_pose([5, 2, 1], Rotation.from_euler("z", 0.7).as_quat()),
    ]
    local = _points(rng, 30)
    stations = [
        Station(local @ T[:3, :3].T + T[:3, 3], {"intensity": np.ones(30)}, T, f"s{i}")
        for i, T in enumerate(poses)
    ]
    write_stations(tmp_path / f"two{suffix}", stations)
    scans = list(open_scan_source(tmp_path / f"two{suffix}"))
    assert len(scans) == 2
    for scan, T in zip(scans, poses):
        np.testing.assert_allclose(scan.origin, T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(scan.points, local @ T[:3, :3].T + T[:3, 3], atol=1e-4)
    log = write_scanlog(tmp_path / "log.mcap", scans)
    with pytest.raises(ConfigError, match="--origin applies to point-cloud files"):
        open_scan_source(log, IngestOptions(origin=(0, 0, 0)))
    with pytest.raises(ConfigError, match="give --origin .* not both"):
        open_scan_source(tmp_path / f"two{suffix}", IngestOptions(origin=(0, 0, 0), pose="static"))


def test_one_file_with_a_pose_option_and_the_refusals(tmp_path, rng, capsys):
    local = _points(rng, 40)
    write_cloud(tmp_path / "scan.ply", local)
    T = make_pose([2.0, -1.0, 0.5], Rotation.from_euler("z", 90, degrees=True).as_quat())
    moved = local @ T[:3, :3].T + T[:3, 3]
    # --pose static:POSE and a one-pose TUM file: sensor-frame points moved by the pose
    static = "static:" + " ".join(
        repr(float(v)) for v in (*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_quat())
    )
    (tmp_path / "one.tum").write_text("5.0 " + static.split(":", 1)[1] + "\n")
    for pose in (static, f"tum:{tmp_path / 'one.tum'}"):
        (scan,) = list(open_scan_source(tmp_path / "scan.ply", IngestOptions(pose=pose)))
        np.testing.assert_allclose(scan.points, moved, atol=1e-5)
        np.testing.assert_allclose(scan.origin, T[:3, 3])
    # --extrinsics mounts the sensor on the pose: 1 m up in the body frame
    (scan,) = list(
        open_scan_source(tmp_path / "scan.ply", IngestOptions(pose=static, extrinsics="0 0 1 0 0 0 1"))
    )
    np.testing.assert_allclose(scan.origin, T[:3, 3] + [0, 0, 1])
    np.testing.assert_allclose(scan.points, moved + [0, 0, 1], atol=1e-5)
    with pytest.raises(ConfigError, match="--extrinsics mounts the sensor on a --pose"):
        open_scan_source(tmp_path / "scan.ply", IngestOptions(origin=(0, 0, 0), extrinsics="0 0 1 0 0 0 1"))
    (tmp_path / "two.tum").write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"scan\.ply: 1 station\(s\) but 2 poses"):
        open_scan_source(tmp_path / "scan.ply", IngestOptions(pose=f"tum:{tmp_path / 'two.tum'}"))
    with pytest.raises(ConfigError, match="does not apply to a point-cloud file"):
        open_scan_source(tmp_path / "scan.ply", IngestOptions(pose="odom:/odom"))
    # a folder with a trajectory keeps its scans' poses: --origin is refused there
    folder = tmp_path / "run"
    _tum_folder(folder, local, ORIGIN)
    with pytest.raises(ConfigError, match="--origin applies to cloud files without a trajectory"):
        open_scan_source(folder, IngestOptions(origin=(0, 0, 0)))
    # a PLY with faces is a mesh
    (tmp_path / "mesh.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    )
    code, _, err = run_cli(["build-map", tmp_path / "mesh.ply", "-o", tmp_path / "m.ot"], capsys)
    assert code == 1 and "mesh.ply: is a mesh (it declares faces), not a scan" in error_line(err)


def test_info_says_which_folder_it_is(tmp_path, rng, capsys):
    survey = tmp_path / "survey"
    survey.mkdir()
    write_cloud(survey / "b.ply", _points(rng, 5))
    write_cloud(survey / "a.pcd", _points(rng, 5))
    code, out, err = run_cli(["info", survey, "--json"], capsys)
    assert code == 0, err
    desc = json.loads(out)
    assert desc["kind"] == "folder" and desc["folder_kind"] == "cloud folder"
    assert desc["clouds"] == 2 and desc["cloud_formats"] == {"pcd": 1, "ply": 1} and desc["first"] == "a.pcd"
    for name, posed in (("a.pcd", True), ("b.ply", False)):  # a cloud file says whether it states a pose
        code, out, err = run_cli(["info", survey / name, "--json"], capsys)
        assert code == 0 and json.loads(out)["stations"][0]["pose_in_file"] is posed, err
    _tum_folder(tmp_path / "run", _points(rng, 5), ORIGIN)
    code, out, err = run_cli(["info", tmp_path / "run", "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["trajectory"].startswith("tum:") and "folder_kind" not in json.loads(out)


def test_a_pcd_without_viewpoint_states_no_origin(tmp_path):
    (tmp_path / "old.pcd").write_text(
        "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n"
        "DATA ascii\n1 2 3\n4 5 6\n"
    )
    with pytest.raises(
        FormatError, match=r"old\.pcd: a PCD without VIEWPOINT states no sensor origin; give --origin"
    ):
        open_scan_source(tmp_path / "old.pcd")
    (scan,) = list(open_scan_source(tmp_path / "old.pcd", IngestOptions(origin=(0.5, 0, 0))))
    np.testing.assert_array_equal(scan.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(scan.origin, [0.5, 0, 0])
