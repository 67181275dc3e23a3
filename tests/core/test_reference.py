"""Reference grids: mesh voxelisation (exact and slices) and TLS station merging.

Answers come from hand counts, a linear-programming feasibility test (SciPy, an algorithm
unrelated to the separating-axis kernel), dense surface sampling and pyoctomap's keys.
"""

import numpy as np
import pytest
from scipy.optimize import linprog

from mapqual.core.base.errors import MapqualError, ReferenceError_
from mapqual.core.base.grid import KEY_OFFSET
from mapqual.core.reference.reference_grid import (
    reference_from_clouds,
    statistical_outlier_mask,
    voxelize_mesh,
)


def box_mesh(lo, hi):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    V = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float)
    F = []
    for a, b, c, d in [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]:
        F += [[a, b, c], [a, c, d]]
    return V, np.array(F)


def occupied_indices(grid):
    """Set of absolute voxel indices (key - 32768) of occupied voxels."""
    ijk = np.argwhere(grid.values > 0.5) + grid.origin_key - KEY_OFFSET
    return {tuple(int(v) for v in r) for r in ijk}


def shell(lo, hi):
    """Hand count: voxels of the index cube [lo, hi]^3 with a coordinate on its border."""
    r = range(lo, hi + 1)
    return {(i, j, k) for i in r for j in r for k in r if {i, j, k} & {lo, hi}}


# ------------------------------------------------------------------ exact, known answers
def test_box_with_faces_on_voxel_boundaries_is_half_open():
    V, F = box_mesh((0, 0, 0), (1, 1, 1))
    g = voxelize_mesh(V, F, 0.25)
    # faces at x=0 lie in voxels [0, .25) -> index 0; faces at x=1 in [1, 1.25) -> index 4
    assert g.shape == (5, 5, 5) and g.kind == "binary"
    assert occupied_indices(g) == shell(0, 4)
    assert len(occupied_indices(g)) == 98
    assert set(np.unique(g.values)) == {0.0, 1.0}


def test_box_inside_voxels_and_negative_keys():
    V, F = box_mesh((-0.47, -0.47, -0.47), (0.22, 0.22, 0.22))
    g = voxelize_mesh(V, F, 0.25)
    assert occupied_indices(g) == shell(-2, 0)
    assert g.origin_key.tolist() == [KEY_OFFSET - 2] * 3


def test_box_keys_agree_with_pyoctomap_coord_to_key():
    pyoctomap = pytest.importorskip("pyoctomap")
    lo, hi = (0.3, 0.3, 0.3), (0.7, 0.7, 0.7)  # 0.7 is not a float32 multiple of 0.1
    V, F = box_mesh(lo, hi)
    g = voxelize_mesh(V, F, 0.1)
    tree = pyoctomap.OcTree(0.1)
    klo = tree.coordToKey(np.array(lo, dtype=np.float64))
    khi = tree.coordToKey(np.array(hi, dtype=np.float64))
    a, b = klo[0] - KEY_OFFSET, khi[0] - KEY_OFFSET
    assert occupied_indices(g) == shell(a, b)


def test_triangle_in_boundary_plane_marks_only_the_upper_voxels():
    # triangle in the plane x = 0.5 (a voxel boundary at res 0.25), legs of 1 m along y and z
    V = np.array([[0.5, 0, 0], [0.5, 1, 0], [0.5, 0, 1]], float)
    g = voxelize_mesh(V, np.array([[0, 1, 2]]), 0.25)
    expected = {(2, j, k) for j in range(5) for k in range(5) if j + k <= 4}  # cell corner inside
    assert occupied_indices(g) == expected


def test_diagonal_plane_through_voxel_edges_follows_half_open_keys():
    # vertical plane x = y: every surface point has x == y, so only voxels (i, i, k) hold one
    V = np.array([[0, 0, 0], [1, 1, 0], [0, 0, 1]], float)
    g = voxelize_mesh(V, np.array([[0, 1, 2]]), 0.25)
    expected = {(i, i, k) for i in range(5) for k in range(5) if i + k <= 4}
    assert occupied_indices(g) == expected


# ------------------------------------------------------------------ exact vs an LP oracle
def _lp_meets(tri, lo, hi):
    """Does the closed triangle meet the closed box [lo, hi]? (barycentric LP feasibility)."""
    A_eq = np.ones((1, 3))
    A_ub = np.vstack([tri.T, -tri.T])
    b_ub = np.concatenate([hi, -lo])
    r = linprog(
        np.zeros(3), A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=[1.0], bounds=[(0, None)] * 3, method="highs"
    )
    return r.status == 0


def test_random_tilted_triangles_match_lp_feasibility(rng):
    res, delta = 0.1, 1e-7
    for _ in range(4):
        tri = rng.uniform(-0.3, 0.3, (3, 3)) + rng.uniform(-1, 1, 3)
        g = voxelize_mesh(tri, np.array([[0, 1, 2]]), res)
        got = occupied_indices(g)
        lo_i = np.floor(tri.min(axis=0) / res).astype(int) - 1
        hi_i = np.floor(tri.max(axis=0) / res).astype(int) + 1
        checked = 0
        for i in range(lo_i[0], hi_i[0] + 1):
            for j in range(lo_i[1], hi_i[1] + 1):
                for k in range(lo_i[2], hi_i[2] + 1):
                    c = np.array([i, j, k], float) * res
                    inner = _lp_meets(tri, c + delta, c + res - delta)
                    outer = _lp_meets(tri, c - delta, c + res + delta)
                    if inner:
                        assert (i, j, k) in got, (tri, (i, j, k))
                        checked += 1
                    elif not outer:
                        assert (i, j, k) not in got, (tri, (i, j, k))
        assert checked == len(got)  # no voxel within delta of a mere touch here


def test_sat_kernel_alone_matches_lp_feasibility(rng):
    """The triangle-box kernel on its own (no candidate clipping) against the LP oracle."""
    from mapqual.core.reference.mesh_voxels import tri_overlaps_unit_voxel

    delta, n_in, n_out = 1e-7, 0, 0
    for _ in range(400):
        tri = rng.uniform(-0.6, 1.6, (3, 3))
        got = tri_overlaps_unit_voxel(*tri.ravel())
        if _lp_meets(tri, np.full(3, delta), np.full(3, 1 - delta)):
            assert got, tri
            n_in += 1
        elif not _lp_meets(tri, np.full(3, -delta), np.full(3, 1 + delta)):
            assert not got, tri
            n_out += 1
    assert n_in > 50 and n_out > 50


def test_dense_surface_samples_fall_in_marked_voxels(rng):
    V = np.array([[0.013, 0.021, 0.05], [1.3, 0.4, 0.9], [0.2, 1.1, 0.35]])
    g = voxelize_mesh(V, np.array([[0, 1, 2]]), 0.05)
    ab = rng.uniform(0, 1, (50000, 2))
    ab[ab.sum(axis=1) > 1] = 1 - ab[ab.sum(axis=1) > 1]
    pts = V[0] + ab[:, :1] * (V[1] - V[0]) + ab[:, 1:] * (V[2] - V[0])
    keys = np.floor(pts.astype(np.float32).astype(np.float64) * 20.0).astype(int)
    sampled = {tuple(r) for r in keys}
    got = occupied_indices(g)
    assert sampled <= got
    assert len(got) <= 1.2 * len(sampled)  # the sampling sees almost all of them


def test_crop_and_pad():
    V, F = box_mesh((0, 0, 0), (1, 1, 1))
    g = voxelize_mesh(V, F, 0.25, bbox=(0, 0, 0, 0.5, 0.5, 0.5))
    assert g.shape == (2, 2, 2)
    assert occupied_indices(g) == {
        (i, j, k) for i in (0, 1) for j in (0, 1) for k in (0, 1) if 0 in (i, j, k)
    }
    g = voxelize_mesh(V, F, 0.25, pad=2)
    assert g.shape == (9, 9, 9) and g.values.sum() == 98 and g.origin_key[0] == KEY_OFFSET - 2


# ------------------------------------------------------------------ slices (thesis)
def test_slices_on_boundary_box_equals_shell_and_interior_empty():
    V, F = box_mesh((0, 0, 0), (1, 1, 1))
    g = voxelize_mesh(V, F, 0.25, method="slices")
    assert occupied_indices(g) == shell(0, 4)
    assert g.values[1:4, 1:4, 1:4].sum() == 0


def test_slices_skip_faces_between_planes():
    V, F = box_mesh((0.03, 0.03, 0.03), (0.97, 0.97, 0.97))
    g = voxelize_mesh(V, F, 0.25, method="slices")
    ring = {(i, j) for i in range(4) for j in range(4) if {i, j} & {0, 3}}
    expected = {(i, j, k) for k in (1, 2, 3) for (i, j) in ring}  # planes z = .25, .5, .75 only
    assert occupied_indices(g) == expected
    assert g.values[1:3, 1:3, :].sum() == 0  # solid interior empty


def test_slices_of_a_ramp_keep_one_contour_per_plane():
    # z = x/2 over [0, 2] x [0, 1] at res 0.25: plane z = k*0.25 cuts it at x = k*0.5
    V = np.array([[0, 0, 0], [2, 0, 1], [2, 1, 1], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    sl = voxelize_mesh(V, F, 0.25, method="slices")
    assert occupied_indices(sl) == {(2 * k, j, k) for k in range(5) for j in range(5)}
    ex = voxelize_mesh(V, F, 0.25)
    expected = {(i, j, k) for k in range(5) for j in range(5) for i in (2 * k, 2 * k + 1) if i <= 8}
    assert occupied_indices(ex) == expected


# ------------------------------------------------------------------ bad meshes
@pytest.mark.parametrize("res", [0.0, -0.1, float("nan")])
def test_bad_resolution(res):
    V, F = box_mesh((0, 0, 0), (1, 1, 1))
    with pytest.raises(MapqualError, match="res"):
        voxelize_mesh(V, F, res)


def test_bad_meshes():
    V, F = box_mesh((0, 0, 0), (1, 1, 1))
    with pytest.raises(ReferenceError_, match="no triangle"):
        voxelize_mesh(V, np.zeros((0, 3), int), 0.1)
    Vn = V.copy()
    Vn[3, 1] = np.nan
    with pytest.raises(ReferenceError_, match="not finite"):
        voxelize_mesh(Vn, F, 0.1)
    with pytest.raises(ReferenceError_, match="indices"):
        voxelize_mesh(V, F + 10, 0.1)
    with pytest.raises(MapqualError, match="method"):
        voxelize_mesh(V, F, 0.1, method="voxels")
    with pytest.raises(ReferenceError_, match="does not overlap"):
        voxelize_mesh(V, F, 0.1, bbox=(5, 5, 5, 6, 6, 6))
    with pytest.raises(ReferenceError_, match="key range"):
        voxelize_mesh(V * 5000, F, 0.1)


# ------------------------------------------------------------------ TLS clouds
def _pose(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def test_two_stations_merge_with_their_own_transforms(rng):
    world_a = rng.uniform([0, 0, 0], [2, 1, 1], (300, 3))
    world_b = rng.uniform([1, 0.5, 0], [3, 2, 1.5], (300, 3))
    Ta, Tb = _pose(0.4, [5.0, -2.0, 0.3]), _pose(-1.1, [-3.0, 4.0, 1.0])
    local = lambda T, p: (p - T[:3, 3]) @ T[:3, :3]  # inverse rigid transform by hand
    g = reference_from_clouds([(local(Ta, world_a), Ta), (local(Tb, world_b), Tb)], 0.1)
    expected = {tuple(r) for r in np.floor(np.concatenate([world_a, world_b]) / 0.1).astype(int)}
    assert occupied_indices(g) == expected
    assert g.values.sum() == len(expected) and g.kind == "binary"
    assert [s["points"] for s in g.metadata["reference"]["stations"]] == [300, 300]


def test_cloud_keys_agree_with_pyoctomap(rng):
    pyoctomap = pytest.importorskip("pyoctomap")
    pts = np.round(rng.uniform(-1, 1, (200, 3)), 1)  # many points exactly on boundaries
    g = reference_from_clouds([(pts, np.eye(4))], 0.1)
    tree = pyoctomap.OcTree(0.1)
    expected = set()
    for p in pts:
        k = tree.coordToKey(p)
        expected.add((k[0] - KEY_OFFSET, k[1] - KEY_OFFSET, k[2] - KEY_OFFSET))
    assert occupied_indices(g) == expected


def test_min_points_and_crop():
    pts = np.array([[0.05, 0.05, 0.05]] * 3 + [[0.15, 0.05, 0.05]] + [[0.95, 0.95, 0.95]] * 2)
    g = reference_from_clouds([(pts, np.eye(4))], 0.1, min_points=2)
    assert occupied_indices(g) == {(0, 0, 0), (9, 9, 9)}
    g = reference_from_clouds([(pts, np.eye(4))], 0.1, min_points=1, crop=(0, 0, 0, 0.5, 0.5, 0.5))
    assert occupied_indices(g) == {(0, 0, 0), (1, 0, 0)} and g.shape == (2, 1, 1)


def test_statistical_outlier_mask_matches_brute_force(rng):
    from scipy.spatial.distance import cdist

    pts = np.concatenate([rng.normal(0, 0.1, (150, 3)), rng.uniform(2, 3, (5, 3))])
    keep = statistical_outlier_mask(pts, 6, 1.0)
    D = np.sort(cdist(pts, pts), axis=1)[:, 1:7].mean(axis=1)
    assert np.array_equal(keep, D <= D.mean() + 1.0 * D.std())
    assert not keep[-5:].any() and keep[:150].mean() > 0.8
    g = reference_from_clouds([(pts, np.eye(4))], 0.5, outlier_removal=(6, 1.0))
    assert g.metadata["reference"]["points_outliers"] == int((~keep).sum())
    assert g.bbox_max.max() < 2.0


def test_statistical_outlier_mask_agrees_with_open3d(rng):
    o3d = pytest.importorskip("open3d")
    pts = np.concatenate([rng.normal(0, 0.1, (300, 3)), rng.uniform(-1, 1, (20, 3))])
    keep = statistical_outlier_mask(pts, 8, 1.0)
    # open3d counts the point itself among its neighbours: k + 1 (a constant factor on every mean)
    _, idx = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).remove_statistical_outlier(9, 1.0)
    assert np.array_equal(np.flatnonzero(keep), np.sort(np.asarray(idx)))


def test_bad_clouds():
    with pytest.raises(ReferenceError_, match="empty cloud"):
        reference_from_clouds([(np.zeros((0, 3)), np.eye(4))], 0.1)
    with pytest.raises(ReferenceError_, match="empty cloud"):
        reference_from_clouds([(np.full((4, 3), np.nan), np.eye(4))], 0.1)
    T = np.eye(4)
    T[0, 3] = np.inf
    with pytest.raises(ReferenceError_, match="not finite|NaN or inf"):
        reference_from_clouds([(np.ones((4, 3)), T)], 0.1)
    with pytest.raises(MapqualError, match="res"):
        reference_from_clouds([(np.ones((4, 3)), np.eye(4))], 0.0)
    with pytest.raises(MapqualError, match="min-points"):
        reference_from_clouds([(np.ones((4, 3)), np.eye(4))], 0.1, min_points=0)
    with pytest.raises(ReferenceError_, match="keeps none"):
        reference_from_clouds([(np.ones((4, 3)), np.eye(4))], 0.1, crop=(5, 5, 5, 6, 6, 6))
