"""Simulation assets and worlds: closed meshes with hand-computed volumes, placement rules,
determinism, free-space queries (world folders on disk: tests/formats/test_world_folder.py)."""

from collections import Counter

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mapqual.core.base.errors import SimulationError
from mapqual.core.sim import assets as A
from mapqual.core.sim import world as W


def _closed_oriented(mesh: A.TriMesh) -> bool:
    """Every directed edge appears once and its reverse once: closed and consistently oriented."""
    t = mesh.triangles
    edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    directed = Counter(map(tuple, edges))
    return all(c == 1 for c in directed.values()) and all(directed.get((b, a)) == 1 for a, b in directed)


def test_rect_and_cross_volumes_and_orientation():
    rect = A.make_rect()
    assert _closed_oriented(rect)
    assert rect.signed_volume() == pytest.approx(2.0 * 2.0 * 2.0)  # 2 m base, 2 m high
    lo, hi = rect.bounds()
    np.testing.assert_allclose(lo, [-1, -1, 0])
    np.testing.assert_allclose(hi, [1, 1, 2])
    cross = A.make_cross(size=2.0, arm_width=0.6, height=2.0)
    assert _closed_oriented(cross)
    assert cross.signed_volume() == pytest.approx((2 * 2.0 * 0.6 - 0.6**2) * 2.0)


def test_helicoid_occludes_in_xy_and_z():
    h = A.make_helicoid()
    assert h.signed_volume() > 0
    lo, hi = h.bounds()
    assert hi[2] == pytest.approx(2.4) and lo[2] == pytest.approx(0.0)
    # the ramp's radius shrinks with height: vertices high up are closer to the axis
    v = h.vertices
    r = np.hypot(v[:, 0], v[:, 1])
    assert r[v[:, 2] > 2.0].max() < 0.5 < r[v[:, 2] < 0.3].max()
    # a vertical line at radius 0.6 crosses the ramp several times (vertical occlusion)
    from mapqual.core.sim.lidar import RaycastScene

    scene = RaycastScene.from_mesh(h)
    t, _ = scene.cast(np.array([[0.6, 0.0, 5.0]]), np.array([[0.0, 0.0, -1.0]]))
    assert np.isfinite(t[0]) and 5.0 - t[0] < 2.4


def test_pipe_model_radii_by_hand():
    p = A.TreeParams(tip_radius=0.01, pipe_exponent=2.0)
    # 0 -> 1 -> {2, 3}; 3 -> 4 (tips: 2 and 4)
    r = A._pipe_radii(np.array([-1, 0, 1, 1, 3]), p)
    np.testing.assert_allclose(r, [0.01 * np.sqrt(2), 0.01 * np.sqrt(2), 0.01, 0.01, 0.01])


def test_tree_library_is_seeded_varied_and_thin():
    lib = A.tree_library()
    assert len(lib) == 15
    again = A.grow_tree(A.TREE_LIBRARY_SEED * 1000 + 3)
    np.testing.assert_array_equal(again.vertices, lib[3].vertices)
    heights = [m.bounds()[1][2] for m in lib]
    assert len({round(h, 3) for h in heights}) == 15 and 3.0 < min(heights) and max(heights) < 9.0
    for m in lib:
        assert m.signed_volume() > 0
        assert A.horizontal_extent(m) <= A.MAX_ASSET_EXTENT
        assert m.n_triangles < 12000  # a 100-tree world must stay cheap to ray cast
    # thinnest branches are a few centimetres thick: the tip ring radius (1.5 cm)
    tree = lib[0]
    pos, par = A._colonise(
        np.random.default_rng(np.random.SeedSequence([A.TREE_LIBRARY_SEED * 1000, 77])), A.TreeParams()
    )
    radii = A._pipe_radii(par, A.TreeParams())
    assert radii.min() == pytest.approx(0.015) and 0.05 < radii.max() < 0.4
    assert (np.bincount(par[par >= 0], minlength=len(par)) >= 2).sum() > 20  # it branches
    assert tree.n_triangles > 500


def test_poisson_cluster_world_rules():
    w = W.generate_world("rect", 60, size=60, distribution="poisson-cluster", seed=3)
    assert len(w.placements) == 60
    xy = w.asset_centres()
    d, _ = cKDTree(xy).query(xy, k=2)
    assert d[:, 1].min() >= 2 * W.EXCLUSION_RADIUS - 1e-9  # no overlap
    margin = A.MAX_ASSET_EXTENT * 1.3
    assert np.abs(xy).max() <= 30 - margin + 1e-9  # inside the walls
    for p in w.placements:
        assert 0.7 <= p.sx <= 1.3 and p.sx == p.sy and 0.7 <= p.sz <= 1.3 and 0 <= p.yaw < 2 * np.pi
    # the mesh holds every placed asset: its vertices are the scaled, rotated model's
    p = w.placements[0]
    model = A.make_rect().transformed(p.yaw, (p.sx, p.sy, p.sz), (p.x, p.y, 0))
    n0 = 8  # ground and walls
    np.testing.assert_allclose(w.mesh.vertices[n0 : n0 + len(model.vertices)], model.vertices, atol=1e-5)


def test_clustered_worlds_are_more_clustered_than_uniform():
    """Quadrat counts (NumPy histogram): the index of dispersion var/mean is far higher for
    the Poisson cluster process than for uniform hard-core placement."""

    def dispersion(dist):
        vals = []
        for seed in range(4):
            xy = W.generate_world("rect", 100, distribution=dist, seed=seed).asset_centres()
            counts, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=4, range=[[-27, 27]] * 2)
            vals.append(counts.var() / counts.mean())
        return np.mean(vals)

    assert dispersion("poisson-cluster") > 2.5 * dispersion("uniform")


def test_grid_world_is_a_lattice():
    w = W.generate_world("cross", 16, distribution="grid", seed=1)
    xy = w.asset_centres()
    step = np.diff(np.unique(np.round(xy[:, 0], 6)))
    np.testing.assert_allclose(step, step[0])


def test_same_seed_same_world_and_shared_positions_across_assets():
    a = W.generate_world("rect", 30, seed=7)
    b = W.generate_world("rect", 30, seed=7)
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    c = W.generate_world("helicoid", 30, seed=7)
    np.testing.assert_array_equal(a.asset_centres(), c.asset_centres())
    assert [p.yaw for p in a.placements] == [p.yaw for p in c.placements]
    d = W.generate_world("rect", 30, seed=8)
    assert not np.array_equal(a.asset_centres(), d.asset_centres())


def test_mixed_world_uses_several_kinds():
    w = W.generate_world("mixed", 40, seed=2)
    kinds = {p.asset for p in w.placements}
    assert kinds == set(A.ASSET_KINDS)
    assert all(p.model < 15 for p in w.placements if p.asset == "trees")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"asset": "pyramid", "count": 5}, "unknown asset 'pyramid'"),
        ({"asset": "rect", "count": -3}, "non-negative integer"),
        ({"asset": "rect", "count": 100, "size": 30}, "world too small"),
        ({"asset": "rect", "count": 20, "size": 20, "distribution": "grid"}, "world too small"),
        ({"asset": "rect", "count": 1, "size": 6}, "world too small"),
        ({"asset": "rect", "count": 5, "distribution": "clumped"}, "unknown distribution"),
    ],
)
def test_bad_world_parameters(kwargs, match):
    with pytest.raises(SimulationError, match=match):
        W.generate_world(**kwargs)


def test_free_space_queries():
    w = W.generate_world("rect", 20, seed=4)
    c = w.asset_centres()
    assert not w.is_free(c).any()
    assert not w.is_free([[w.half - 0.2, 0.0]]).any()  # robot would touch the wall
    pts = w.random_free_positions(500, np.random.default_rng(0), robot_radius=0.5)
    d = np.linalg.norm(pts[:, None] - c[None], axis=2)
    r = np.array([p.footprint for p in w.placements])
    assert np.all(d > r + 0.5)
    assert np.all(r == pytest.approx(np.sqrt(2) * np.array([p.sx for p in w.placements])))  # rect corner


def test_thesis_suite_layout():
    worlds = W.thesis_suite(seed=1, counts=(3, 4))
    assert len(worlds) == 24 and len({w.name for w in worlds}) == 24
    for dist in W.DISTRIBUTIONS:
        for n in (3, 4):
            group = [w for w in worlds if w.parameters["distribution"] == dist and w.parameters["count"] == n]
            assert sorted(w.parameters["asset"] for w in group) == sorted(A.ASSET_KINDS)
            for w in group[1:]:
                np.testing.assert_array_equal(w.asset_centres(), group[0].asset_centres())
