"""Shared foundations: quaternion helpers vs SciPy, OctoMap key convention, grid files, atomic writes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from mapqual.core.base import transforms as tf
from mapqual.core.base.errors import FormatError, GridError, TransformError
from mapqual.core.base.grid import VoxelGrid, coord_to_key, key_to_coord
from mapqual.formats.files.atomic import atomic_path, write_json
from mapqual.formats.products.grid_npz import load_grid_npz, save_grid_npz


def test_quaternion_matrix_round_trip_matches_scipy(rng):
    q = Rotation.random(20, random_state=1).as_quat()  # scipy uses (x, y, z, w) too
    R = tf.quat_to_matrix(q)
    np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-12)
    for qi, Ri in zip(q, R):
        back = tf.matrix_to_quat(Ri)
        assert min(np.abs(back - qi).max(), np.abs(back + qi).max()) < 1e-9


def test_euler_matches_scipy_zyx():
    r, p, y = 0.1, -0.4, 2.5
    q = tf.euler_to_quat(r, p, y)
    ref = Rotation.from_euler("ZYX", [y, p, r]).as_quat()
    assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-12
    np.testing.assert_allclose(tf.quat_to_euler(q), (r, p, y), atol=1e-12)


def test_slerp_matches_scipy():
    q0, q1 = Rotation.random(2, random_state=3).as_quat()
    ref = Slerp([0, 1], Rotation.from_quat([q0, q1]))([0.3]).as_quat()[0]
    got = tf.quat_slerp(q0, q1, 0.3)
    assert min(np.abs(got - ref).max(), np.abs(got + ref).max()) < 1e-9


def test_multiply_and_invert():
    a, b = Rotation.random(2, random_state=5)
    got = tf.quat_multiply(a.as_quat(), b.as_quat())
    ref = (a * b).as_quat()
    assert min(np.abs(got - ref).max(), np.abs(got + ref).max()) < 1e-12
    T = tf.make_pose([1, 2, 3], a.as_quat())
    np.testing.assert_allclose(tf.invert_pose(T) @ T, np.eye(4), atol=1e-12)


def test_check_transform_rejects_bad_matrices():
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(TransformError, match="NaN"):
        tf.check_transform(T)
    with pytest.raises(TransformError, match="rotation"):
        tf.check_transform(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(TransformError, match="4x4"):
        tf.check_transform(np.eye(3))


def test_octomap_key_convention_uses_reciprocal_multiplication():
    # OctoMap: key = floor(c * (1/res)) + 32768. For c = 0.3, res = 0.1: 0.3 * 10.0 = 3.0000000000000004
    # (key 32771) whereas floor(0.3 / 0.1) = 2 would give 32770.
    assert coord_to_key(np.array([0.3]), 0.1)[0] == 32771
    assert coord_to_key(np.array([-0.05]), 0.1)[0] == 32767
    np.testing.assert_allclose(key_to_coord(np.array([32768, 32767]), 0.1), [0.05, -0.05])


def test_grid_geometry_and_probability():
    v = np.full((2, 3, 4), np.nan, np.float32)
    v[0, 0, 0] = 0.0  # log-odds 0 -> p = 0.5 (known, not occupied)
    v[1, 2, 3] = 2.0
    g = VoxelGrid(v, 0.1, [32768, 32768 - 10, 32770], kind="logodds")
    np.testing.assert_allclose(g.bbox_min, [0.0, -1.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(g.bbox_max, [0.2, -0.7, 0.6], atol=1e-12)
    p = g.probability(unknown=0.5)
    assert p[0, 1, 0] == 0.5 and p[0, 0, 0] == 0.5
    assert p[1, 2, 3] == pytest.approx(1 / (1 + np.exp(-2.0)), rel=1e-6)
    assert g.counts() == {"voxels": 24, "known": 2, "occupied": 1, "free": 1}
    with pytest.raises(GridError):
        VoxelGrid(v, -0.1, [0, 0, 0])


def test_grid_npz_round_trip_and_corrupt_file(tmp_path):
    v = np.random.default_rng(0).random((3, 4, 5)).astype(np.float32)
    v[0, 0, 0] = np.nan
    g = VoxelGrid(
        v, 0.2, [32760, 32761, 32762], kind="probability", frame_id="odom", metadata={"source": "test"}
    )
    path = save_grid_npz(g, tmp_path / "g.npz")
    h = load_grid_npz(path)
    np.testing.assert_array_equal(h.values, g.values)
    assert h.res == 0.2 and h.frame_id == "odom" and h.kind == "probability"
    np.testing.assert_array_equal(h.origin_key, g.origin_key)
    assert h.metadata["source"] == "test"
    raw = path.read_bytes()
    (tmp_path / "t.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FormatError, match="t.npz"):
        load_grid_npz(tmp_path / "t.npz")
    # probabilities outside [0, 1] (or ±inf) name the file and the first bad voxel; log-odds may be anything
    for bad in (1.5, -0.25, np.inf):
        w = v.copy()
        w[2, 3, 4] = bad
        save_grid_npz(VoxelGrid(w, 0.2, [0, 0, 0], kind="probability"), tmp_path / "bad.npz")
        with pytest.raises(
            FormatError, match=r"bad.npz: 1 voxel value\(s\) outside \[0, 1\].*index \(2, 3, 4\)"
        ):
            load_grid_npz(tmp_path / "bad.npz")
    save_grid_npz(
        VoxelGrid(np.full((2, 2, 2), 3.5, np.float32), 0.2, [0, 0, 0], kind="logodds"), tmp_path / "lo.npz"
    )
    assert load_grid_npz(tmp_path / "lo.npz").kind == "logodds"


def test_atomic_path_keeps_previous_file_on_failure(tmp_path):
    dest = tmp_path / "out.json"
    write_json(dest, {"a": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(dest) as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer failed")
    assert dest.read_text().strip().startswith("{")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_atomic_outputs_get_ordinary_permissions(tmp_path):
    import os

    from mapqual.formats.files.atomic import atomic_dir

    mask = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"x": 1})
        with atomic_dir(tmp_path / "res") as d:
            (d / "f.txt").write_text("x")
    finally:
        os.umask(mask)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "res").stat().st_mode & 0o777 == 0o755
