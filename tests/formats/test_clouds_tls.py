"""Total-station / TLS exports: LAS/LAZ (laspy), E57 (pye57), PTS, PTX, XYZ, KITTI .bin.

References: the formats' own libraries as writers and readers (laspy, pye57), SciPy
rotations, and hand-written text files with hand-computed answers.
"""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapqual.core.base.errors import FormatError
from mapqual.formats.clouds.reader import Station, read_cloud, write_cloud, write_stations

laspy = pytest.importorskip("laspy")
pye57 = pytest.importorskip("pye57")


# LAS / LAZ ------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_scale_and_offset_give_metres(tmp_path, rng, suffix):
    n = 200
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.01, 0.01, 0.001])
    header.offsets = np.array([500000.0, 4100000.0, -50.0])
    las = laspy.LasData(header)
    # integer records chosen directly: metres = record * scale + offset, by hand
    X = rng.integers(-10000, 10000, n)
    Y = rng.integers(0, 50000, n)
    Z = rng.integers(0, 90000, n)
    las.X, las.Y, las.Z = X, Y, Z
    las.intensity = rng.integers(0, 65535, n).astype(np.uint16)
    las.classification = rng.integers(0, 10, n).astype(np.uint8)
    las.red = rng.integers(0, 65535, n).astype(np.uint16)
    f = tmp_path / f"survey{suffix}"
    las.write(str(f))
    st = read_cloud(f)[0]
    expected = np.stack([X * 0.01 + 500000.0, Y * 0.01 + 4100000.0, Z * 0.001 - 50.0], axis=1)
    np.testing.assert_allclose(st.points, expected, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(st.fields["intensity"], las.intensity)
    np.testing.assert_array_equal(st.fields["classification"], las.classification)
    np.testing.assert_array_equal(st.fields["red"], las.red)


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_written_by_mapqual_is_read_by_laspy(tmp_path, rng, suffix):
    pts = rng.uniform(0, 100, (300, 3)) + [650000.0, 5200000.0, 300.0]
    pts = np.round(pts, 3)  # millimetre grid: exactly representable with scale 0.001
    extra = rng.random(300).astype(np.float32)
    f = tmp_path / f"out{suffix}"
    write_cloud(f, pts, {"intensity": np.arange(300, dtype=np.uint16), "quality": extra})
    las = laspy.read(str(f))
    assert las.header.are_points_compressed == (suffix == ".laz")
    np.testing.assert_allclose(np.stack([las.x, las.y, las.z], axis=1), pts, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(las["quality"], extra)
    vlr = [v for v in las.header.vlrs if v.user_id == "mapqual"]
    assert vlr and json.loads(vlr[0].record_data.decode())["producer"] == "mapqual"


def test_las_corrupt_file(tmp_path):
    f = tmp_path / "junk.las"
    f.write_bytes(b"LASF" + b"\x00" * 50)
    with pytest.raises(FormatError, match=r"junk\.las: cannot read LAS/LAZ"):
        read_cloud(f)


# E57 ------------------------------------------------------------------------------------
def _e57_scans(rng):
    out = []
    for i in range(2):
        local = rng.normal(scale=3.0, size=(150, 3)).astype(np.float32).astype(np.float64)
        q_wxyz = Rotation.from_euler("xyz", [0.1 * i, -0.2, 0.7 + i]).as_quat()[[3, 0, 1, 2]]
        t = np.array([10.0 * i, -5.0, 1.5])
        out.append((local, q_wxyz, t, rng.random(150).astype(np.float32)))
    return out


def test_e57_two_scans_with_poses_written_by_pye57(tmp_path, rng):
    f = tmp_path / "site.e57"
    scans = _e57_scans(rng)
    e = pye57.E57(str(f), mode="w")
    for i, (local, q, t, inten) in enumerate(scans):
        e.write_scan_raw(
            {
                "cartesianX": local[:, 0],
                "cartesianY": local[:, 1],
                "cartesianZ": local[:, 2],
                "intensity": inten,
            },
            name=f"station{i}",
            rotation=q,
            translation=t,
        )
    e.close()
    stations = read_cloud(f)
    assert [s.name for s in stations] == ["station0", "station1"]
    ref = pye57.E57(str(f))
    for i, (st, (local, q, t, inten)) in enumerate(zip(stations, scans)):
        R = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
        np.testing.assert_allclose(st.points, local @ R.T + t, atol=1e-9)
        lib = ref.read_scan(
            i, intensity=True, ignore_missing_fields=True
        )  # pye57's own transform into the common frame
        np.testing.assert_allclose(
            st.points, np.stack([lib["cartesianX"], lib["cartesianY"], lib["cartesianZ"]], axis=1), atol=1e-9
        )
        np.testing.assert_allclose(st.transform[:3, :3], R, atol=1e-12)
        np.testing.assert_allclose(st.origin, t)
        np.testing.assert_array_equal(st.fields["intensity"], inten)
    ref.close()


def test_e57_written_by_mapqual_is_read_by_pye57(tmp_path, rng):
    stations = []
    for local, q, t, inten in _e57_scans(rng):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
        T[:3, 3] = t
        stations.append(Station(local @ T[:3, :3].T + t, {"intensity": inten}, T, "s"))
    f = tmp_path / "out.e57"
    write_stations(f, stations)
    ref = pye57.E57(str(f))
    assert ref.scan_count == 2
    for i, st in enumerate(stations):
        lib = ref.read_scan(i, ignore_missing_fields=True)
        # pye57 stores single precision local coordinates: float32 rounding of the local values
        np.testing.assert_allclose(
            np.stack([lib["cartesianX"], lib["cartesianY"], lib["cartesianZ"]], axis=1), st.points, atol=1e-5
        )
    ref.close()
    from mapqual.formats.clouds.survey import e57_provenance

    assert json.loads(e57_provenance(f))["producer"] == "mapqual"


def test_e57_invalid_points_are_dropped(tmp_path, rng):
    f = tmp_path / "inv.e57"
    local = rng.normal(size=(20, 3)).astype(np.float32).astype(np.float64)
    state = np.zeros(20, dtype=np.int8)
    state[[3, 7]] = 1
    e = pye57.E57(str(f), mode="w")
    e.write_scan_raw(
        {
            "cartesianX": local[:, 0],
            "cartesianY": local[:, 1],
            "cartesianZ": local[:, 2],
            "cartesianInvalidState": state,
        }
    )
    e.close()
    st = read_cloud(f)[0]
    assert len(st) == 18 and st.dropped == {"invalid": 2}
    np.testing.assert_allclose(st.points, np.delete(local, [3, 7], axis=0), atol=1e-9)


def test_e57_corrupt_file(tmp_path):
    f = tmp_path / "junk.e57"
    f.write_bytes(b"ASTM-E57" + b"\x01" * 2000)
    with pytest.raises(FormatError, match=r"junk\.e57: cannot open E57"):
        read_cloud(f)
    # a truncated real file: pye57's text carries libE57's multi-line debug report; one line stays
    good = tmp_path / "good.e57"
    write_stations(good, [Station(np.zeros((5, 3)) + np.arange(5)[:, None], {}, np.eye(4), "s")])
    data = good.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match=r"junk\.e57: cannot open E57 file: size in file header") as e:
        read_cloud(f)
    assert "\n" not in str(e.value) and "Debug info" not in str(e.value)


# PTX ------------------------------------------------------------------------------------
def _ptx_scan(T, local, rows=2):
    cols = len(local) // rows
    T = np.asarray(T, dtype=float)
    head = [str(cols), str(rows), " ".join(map(repr, T[:3, 3].tolist()))]
    head += [" ".join(map(repr, T[:3, k].tolist())) for k in range(3)]
    head += [" ".join(map(repr, T[:, k].tolist())) for k in range(4)]  # the transpose, translation last
    lines = [f"{x!r} {y!r} {z!r} 0.5" for x, y, z in np.asarray(local, dtype=float).tolist()]
    return "\n".join(head + lines) + "\n"


def test_ptx_two_scans_into_the_common_frame(tmp_path, rng):
    Ts, locals_ = [], []
    text = ""
    for i in range(2):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", 90 * (i + 1), degrees=True).as_matrix()
        T[:3, 3] = [100.0 * i, 2.0, -1.0]
        local = rng.normal(size=(6, 3))
        local[4] = 0.0  # a no-return
        Ts.append(T)
        locals_.append(local)
        text += _ptx_scan(T, local)
    f = tmp_path / "scans.ptx"
    f.write_text(text)
    stations = read_cloud(f)
    assert len(stations) == 2
    for st, T, local in zip(stations, Ts, locals_):
        keep = np.delete(local, 4, axis=0)
        np.testing.assert_allclose(st.points, keep @ T[:3, :3].T + T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(st.transform, T, atol=1e-15)
        assert st.dropped == {"no_return": 1}
    # hand check of one point: rotation by 90 degrees about z maps (1, 0, 0) to (0, 1, 0)
    one = tmp_path / "one.ptx"
    T = np.eye(4)
    T[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    T[:3, 3] = [10, 20, 30]
    one.write_text(_ptx_scan(T, np.array([[1.0, 0, 0], [0, 0, 2.0]]), rows=1))
    np.testing.assert_allclose(read_cloud(one)[0].points, [[10, 21, 30], [10, 20, 32]])


def test_ptx_written_by_mapqual_round_trips(tmp_path, rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_matrix()
    T[:3, 3] = [1, 2, 3]
    pts = rng.normal(size=(40, 3)) @ T[:3, :3].T + T[:3, 3]
    f = tmp_path / "w.ptx"
    write_stations(
        f, [Station(pts, {"intensity": rng.random(40)}, T, "a"), Station(pts[:5] + 1, {}, np.eye(4), "b")]
    )
    back = read_cloud(f)
    np.testing.assert_allclose(back[0].points, pts, atol=1e-12)
    np.testing.assert_allclose(back[0].transform, T, atol=1e-15)
    np.testing.assert_allclose(back[1].points, pts[:5] + 1, atol=1e-12)


@pytest.mark.parametrize(
    "line_no, replacement, message",
    [
        (1, "abc", r"line 1: PTX header expects the number of columns"),
        (2, "2 5", r"line 2: PTX header expects the number of rows"),
        (3, "0 0", r"line 3: PTX header expects the scanner position"),
        (5, "0 1 x", r"line 5: PTX header expects the scanner Y axis"),
        (8, "0 1 0", r"line 8: PTX header expects row 2 of the 4x4 transform"),
        (7, "2 0 0 0", r"lines 7-10: PTX transform: rotation part is not a proper rotation"),
        (10, "0 0 0 3", r"lines 7-10: PTX transform: last row must be"),
        (12, "1 2 three 0.5", r"line 12: malformed point line"),
    ],
)
def test_ptx_wrong_header_names_the_line(tmp_path, line_no, replacement, message):
    lines = _ptx_scan(np.eye(4), np.arange(6.0).reshape(2, 3) + 1, rows=1).splitlines()
    lines[line_no - 1] = replacement
    f = tmp_path / "bad.ptx"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=rf"bad\.ptx: {message}"):
        read_cloud(f)


def test_ptx_truncated(tmp_path):
    text = _ptx_scan(np.eye(4), np.ones((4, 3)), rows=2)
    f = tmp_path / "short.ptx"
    f.write_text("\n".join(text.splitlines()[:-1]) + "\n")
    with pytest.raises(
        FormatError,
        match=r"short\.ptx: line 11: PTX scan announces 2 x 2 = 4 points but the file ends after 3",
    ):
        read_cloud(f)
    f.write_text("\n".join(text.splitlines()[:6]) + "\n")
    with pytest.raises(FormatError, match="header needs 10 lines"):
        read_cloud(f)


# PTS / XYZ / KITTI ---------------------------------------------------------------------
def test_pts_blocks_columns_and_nan(tmp_path):
    f = tmp_path / "a.pts"
    f.write_text(
        "3\n1 2 3 -100 10 20 30\n4 5 6 50 40 50 60\nnan 0 0 1 1 1 1\n2\n7 8 9 0 255 0 0\n1 1 1 2 0 0 255\n"
    )
    a, b = read_cloud(f)
    np.testing.assert_array_equal(a.points, [[1, 2, 3], [4, 5, 6]])
    assert a.dropped == {"non_finite": 1}
    np.testing.assert_array_equal(a.fields["intensity"], [-100, 50])
    np.testing.assert_array_equal(a.fields["red"], [10, 40])
    assert a.fields["red"].dtype == np.uint8
    np.testing.assert_array_equal(b.fields["blue"], [0, 255])
    f.write_text("3\n1 2 3\n4 5 6\n")
    with pytest.raises(FormatError, match="block announces 3 points but the file ends after 2"):
        read_cloud(f)


def test_xyz_separators_and_headers(tmp_path):
    f = tmp_path / "a.csv"
    f.write_text("X,Y,Z,Intensity,scalar_dist\n1,2,3,0.5,9\n4,5,6,0.25,8\n")
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.points, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(st.fields["intensity"], [0.5, 0.25])
    np.testing.assert_array_equal(st.fields["scalar_dist"], [9, 8])
    g = tmp_path / "b.txt"
    g.write_text("//X Y Z R G B\n# comment\n1 2 3 255 0 7\n\n4 5 6 1 2 3\n")
    st = read_cloud(g)[0]
    np.testing.assert_array_equal(st.fields["blue"], [7, 3])
    g.write_text("1 2 3\n\n# c\n4 5 six\n")
    with pytest.raises(
        FormatError, match=r"b\.txt: line 4: malformed point line: could not convert string 'six'"
    ):
        read_cloud(g)
    h = tmp_path / "c.xyz"
    h.write_text("1 2 3\n4 5 6 7\n")
    with pytest.raises(
        FormatError, match=r"c\.xyz: line 2: malformed point line: the number of columns changed"
    ) as e:
        read_cloud(h)
    assert "usecols" not in str(e.value)  # numpy's advice about its own API is not for our users
    h.write_text("# only a comment\n")
    with pytest.raises(FormatError, match="no point lines"):
        read_cloud(h)


def test_xyz_written_by_mapqual_round_trips(tmp_path, rng):
    pts = rng.normal(size=(30, 3)) * 1000
    cls = rng.integers(0, 5, 30).astype(np.uint8)
    for name in ("w.xyz", "w.csv"):
        write_cloud(tmp_path / name, pts, {"class": cls})
        st = read_cloud(tmp_path / name)[0]
        np.testing.assert_array_equal(st.points, pts)
        np.testing.assert_array_equal(st.fields["class"], cls)


def test_kitti_bin(tmp_path, rng):
    rec = rng.normal(size=(100, 4)).astype("<f4")
    rec[5, 0] = np.inf
    f = tmp_path / "000001.bin"
    rec.tofile(f)
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.points, np.delete(rec[:, :3], 5, axis=0).astype(np.float64))
    np.testing.assert_array_equal(st.fields["intensity"], np.delete(rec[:, 3], 5))
    assert st.dropped == {"non_finite": 1}
    for cut in (4, 3, 1):  # a whole float, or part of one, missing
        f.write_bytes(rec.tobytes()[:-cut])
        with pytest.raises(FormatError, match="not a multiple of 16"):
            read_cloud(f)
