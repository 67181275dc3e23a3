"""Rigid alignment from control points, against SciPy's Wahba solver and hand-built cases."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mapqual.core.base.errors import ReferenceError_
from mapqual.core.reference.align import align_control_points, estimate_rigid_transform


def test_recovers_a_known_transform_exactly(rng):
    R = Rotation.from_euler("zyx", [37.0, -12.0, 5.0], degrees=True).as_matrix()
    t = np.array([512.3, -80.25, 3.5])
    src = rng.uniform(-20, 20, (6, 3))
    dst = src @ R.T + t
    T, residuals, rms = estimate_rigid_transform(src, dst)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], t, atol=1e-9)
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    assert residuals.shape == (6,) and residuals.max() < 1e-9 and rms < 1e-9


def test_hand_built_quarter_turn_three_points():
    src = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    dst = np.array([[10, 0, 0], [10, 1, 0], [9, 0, 0]], float)  # +90 deg about z, then +10 in x
    T, res, rms = estimate_rigid_transform(src, dst)
    np.testing.assert_allclose(T, [[0, -1, 0, 10], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], atol=1e-12)
    assert rms < 1e-12


def test_noisy_pairs_match_scipy_align_vectors_and_report_residuals(rng):
    R = Rotation.from_rotvec([0.2, -0.5, 1.3]).as_matrix()
    t = np.array([1.0, 2.0, -3.0])
    src = rng.uniform(-10, 10, (8, 3))
    dst = src @ R.T + t + rng.normal(0, 0.02, (8, 3))
    T, residuals, rms = estimate_rigid_transform(src, dst)
    # independent solution of the same least-squares problem (Wahba on centred vectors)
    a, b = dst - dst.mean(axis=0), src - src.mean(axis=0)
    rot, _ = Rotation.align_vectors(a, b)
    np.testing.assert_allclose(T[:3, :3], rot.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], dst.mean(axis=0) - rot.as_matrix() @ src.mean(axis=0), atol=1e-9)
    moved = src @ rot.as_matrix().T + T[:3, 3]
    np.testing.assert_allclose(residuals, np.linalg.norm(moved - dst, axis=1), atol=1e-9)
    assert rms == pytest.approx(np.sqrt(np.mean(residuals**2)))
    assert 0.005 < rms < 0.06


def test_mirrored_points_never_give_a_reflection():
    src = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    dst = src * np.array([1, 1, -1])  # a mirror image: the best rotation is not the mirror
    T, res, rms = estimate_rigid_transform(src, dst)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert rms > 0.1


def test_named_result():
    src = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    al = align_control_points(["a", "b", "c"], src, src + 1)
    d = al.as_dict()
    assert set(d["residuals"]) == {"a", "b", "c"} and d["rms"] < 1e-12


def test_bad_control_points():
    p3 = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    with pytest.raises(ReferenceError_, match="at least 3"):
        estimate_rigid_transform(p3[:2], p3[:2])
    line = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [5, 5, 5]], float)
    with pytest.raises(ReferenceError_, match="collinear"):
        estimate_rigid_transform(line, line + 1)
    with pytest.raises(ReferenceError_, match="destination.*collinear"):
        estimate_rigid_transform(np.vstack([p3, [1, 1, 0]]), line)
    with pytest.raises(ReferenceError_, match="coincide"):
        estimate_rigid_transform(np.ones((4, 3)), p3[[0, 1, 2, 0]])
    bad = p3.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ReferenceError_, match=r"rows \[1\] are not finite"):
        estimate_rigid_transform(bad, p3)
    with pytest.raises(ReferenceError_, match="differ in number"):
        estimate_rigid_transform(p3, np.vstack([p3, p3]))
