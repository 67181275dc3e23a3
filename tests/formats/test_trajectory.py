"""TUM / KITTI trajectories and rigid-transform files against hand-written text and SciPy."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from mapqual.core.base.errors import FormatError, TransformError
from mapqual.formats.products.trajectory import (
    Trajectory,
    parse_seconds_ns,
    read_kitti,
    read_trajectory,
    read_tum,
    write_kitti,
    write_tum,
)
from mapqual.formats.products.transform_file import (
    parse_rigid_transform,
    read_transform,
    read_transform_file,
    write_transform,
)


def test_seconds_parse_exactly():
    assert parse_seconds_ns("1700000000.123456789") == 1_700_000_000_123_456_789
    assert parse_seconds_ns("12.5") == 12_500_000_000
    assert parse_seconds_ns("-0.000000001") == -1
    assert parse_seconds_ns("1.5e3") == 1_500_000_000_000
    assert parse_seconds_ns("7") == 7_000_000_000


def test_tum_read_hand_written(tmp_path):
    f = tmp_path / "gt.tum"
    f.write_text(
        "# timestamp tx ty tz qx qy qz qw\n\n1700000000.100000000 1 2 3 0 0 0 2\n1700000000.2 4 5 6 0 0 "
        "0.7071067811865476 0.7071067811865476\n"
    )
    tr = read_tum(f)
    assert tr.stamps_ns.tolist() == [1_700_000_000_100_000_000, 1_700_000_000_200_000_000]
    np.testing.assert_array_equal(tr.positions, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_allclose(tr.quats[0], [0, 0, 0, 1])  # normalised
    # interpolation halfway, against SciPy Slerp
    T = tr.interpolate(1_700_000_000_150_000_000, max_gap=0.2)
    ref = Slerp([0, 1], Rotation.from_quat(tr.quats))([0.5])[0].as_matrix()
    np.testing.assert_allclose(T[:3, :3], ref, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [2.5, 3.5, 4.5])
    with pytest.raises(TransformError, match=r"0.1 s apart > --max-pose-gap 0.05"):
        tr.interpolate(1_700_000_000_150_000_000, max_gap=0.05)


def test_tum_errors_carry_line_numbers(tmp_path):
    f = tmp_path / "bad.tum"
    f.write_text("# header\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"bad.tum:3: TUM line has 7 values; expected 8"):
        read_tum(f)
    f.write_text("1 0 0 0 0 0 0 1\n2 0 x 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"bad.tum:2: not a number"):
        read_tum(f)
    f.write_text("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"times must increase; pose 2"):
        read_tum(f)
    f.write_text("1 0 0 nan 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"bad.tum:1: TUM pose is not finite"):
        read_tum(f)
    with pytest.raises(FormatError, match="not found"):
        read_tum(tmp_path / "nope.tum")


def test_tum_round_trip(tmp_path, rng):
    st = np.cumsum(rng.integers(1, 10**8, 20)) + 1_600_000_000 * 10**9
    q = Rotation.random(20, random_state=1).as_quat()
    tr = Trajectory(st.astype(np.int64), rng.normal(size=(20, 3)) * 100, q)
    back = read_tum(write_tum(tmp_path / "t.txt", tr, provenance={"producer": "test"}))
    assert back.stamps_ns.tolist() == st.tolist()
    np.testing.assert_array_equal(back.positions, tr.positions)  # lossless text
    np.testing.assert_allclose(back.quats, q, rtol=0, atol=2e-16)  # unit quaternions, renormalised on reading


def test_kitti_read_hand_written_and_times(tmp_path):
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    f = tmp_path / "00.txt"
    f.write_text(
        "1 0 0 0 0 1 0 0 0 0 1 0\n"
        + " ".join(f"{v:.16g}" for v in np.hstack([R, [[1], [2], [3]]]).ravel())
        + "\n"
    )
    tr = read_kitti(f)
    assert tr.stamps_ns is None and len(tr) == 2
    np.testing.assert_allclose(tr.pose(1)[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(tr.positions[1], [1, 2, 3])
    (tmp_path / "times.txt").write_text("0.0\n0.103\n")
    tr2 = read_trajectory(f"kitti:{f}")  # picks up times.txt beside it
    assert tr2.stamps_ns.tolist() == [0, 103_000_000]
    other = tmp_path / "t2.txt"
    other.write_text("5\n6\n")
    assert read_trajectory(f"kitti:{f},{other}").stamps_ns.tolist() == [5 * 10**9, 6 * 10**9]
    other.write_text("5\n")
    with pytest.raises(FormatError, match=r"1 times for 2 KITTI poses"):
        read_kitti(f, other)
    f.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"00.txt:1: KITTI line has 11 values; expected 12"):
        read_kitti(f)
    f.write_text("2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(FormatError, match=r"00.txt:1: KITTI pose is not a finite rigid transform"):
        read_kitti(f)


def test_kitti_round_trip(tmp_path):
    mats = np.stack([np.eye(4)] * 3)
    mats[:, :3, :3] = Rotation.random(3, random_state=2).as_matrix()
    mats[:, :3, 3] = [[1, 2, 3], [4, 5, 6], [7, 8, 9]]
    tr = Trajectory.from_matrices(mats, [1, 2, 3])
    write_kitti(tmp_path / "p.txt", tr, tmp_path / "times.txt")
    back = read_kitti(tmp_path / "p.txt", tmp_path / "times.txt")
    np.testing.assert_allclose(
        back.matrices(), mats, rtol=0, atol=1e-14
    )  # lossless text; matrix<->quaternion rounding only
    assert back.stamps_ns.tolist() == [1, 2, 3]
    with pytest.raises(FormatError, match="expected tum:FILE or kitti:FILE"):
        read_trajectory("euroc:x.csv")


def test_transform_files(tmp_path):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_matrix()
    T[:3, 3] = [100.5, -3, 7]
    j = write_transform(tmp_path / "a.json", T, residuals=[0.01, 0.02], parent="ts", child="map")
    data = json.loads(j.read_text())
    assert data["residuals"] == [0.01, 0.02] and "provenance" in data and data["parent"] == "ts"
    np.testing.assert_array_equal(read_transform(j), T)
    t = write_transform(tmp_path / "a.txt", T, residuals=[0.5])
    assert t.read_text().startswith("# {")
    np.testing.assert_array_equal(read_transform(t), T)
    (tmp_path / "hand.txt").write_text("1 0 0 1\n0 1 0 2\n0 0 1 3\n0 0 0 1\n")
    np.testing.assert_array_equal(read_transform(tmp_path / "hand.txt")[:3, 3], [1, 2, 3])
    (tmp_path / "bad.txt").write_text("1 0 0 1\n0 1 0 2\n0 0 1\n0 0 0 1\n")
    with pytest.raises(FormatError, match=r"bad.txt:3: transform row has 3 numbers; expected 4"):
        read_transform(tmp_path / "bad.txt")
    (tmp_path / "scaled.txt").write_text("2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\n")
    with pytest.raises(FormatError, match="not a proper rotation"):
        read_transform(tmp_path / "scaled.txt")
    (tmp_path / "nomatrix.json").write_text('{"rotation": 1}')
    with pytest.raises(FormatError, match="no 'matrix' field"):
        read_transform_file(tmp_path / "nomatrix.json")


def test_inline_extrinsics():
    E = parse_rigid_transform("1 2 3 0 0 0 1").matrix
    np.testing.assert_array_equal(E[:3, 3], [1, 2, 3])
    R = parse_rigid_transform("0 0 0 0 0 1.5707963267948966").matrix[:3, :3]
    np.testing.assert_allclose(R, Rotation.from_euler("z", np.pi / 2).as_matrix(), atol=1e-12)
    with pytest.raises(FormatError, match="5 numbers; expected 7"):
        parse_rigid_transform("1 2 3 4 5")
    with pytest.raises(FormatError, match="not a file"):
        parse_rigid_transform("no_such_file.json")
