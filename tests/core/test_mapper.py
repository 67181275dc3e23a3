"""The native mapper against the real OctoMap (pyoctomap): every voxel, every log-odds bit."""

import numpy as np
import pytest

from mapqual.core.base.errors import MappingError
from mapqual.core.base.grid import coord_to_key
from mapqual.core.base.scan import Scan
from mapqual.core.mapping.block_store import BlockStore
from mapqual.core.mapping.mapper import OccupancyMapper, octomap_logodds
from mapqual.formats.octomap.engines import make_mapper

pyoctomap = pytest.importorskip("pyoctomap")


def octomap_leaves(tree, res):
    """Leaves of a pyoctomap tree through its own iterator: sorted keys (M, 3) and float32 log-odds."""
    rows = [(*it.getCoordinate(), it.current_node.getLogOdds(), it.getDepth()) for it in tree.begin_leafs()]
    a = np.array(rows, dtype=np.float64).reshape(-1, 5)
    assert np.all(a[:, 4] == 16)  # lazy_eval never prunes
    keys = coord_to_key(a[:, :3], res)
    vals = a[:, 3].astype(np.float32)
    order = np.lexsort(keys.T[::-1])
    return keys[order], vals[order]


def mapper_leaves(m):
    keys, vals = m.to_octree_nodes()
    order = np.lexsort(keys.T[::-1])
    return keys[order], vals[order]


def octomap_tree(scans, res, max_range, prob_hit=0.7, prob_miss=0.4, clamp_min=0.1192, clamp_max=0.971):
    t = pyoctomap.OcTree(res)
    t.setProbHit(prob_hit)
    t.setProbMiss(prob_miss)
    t.setClampingThresMin(clamp_min)
    t.setClampingThresMax(clamp_max)
    for o, p in scans:
        t.insertPointCloud(
            np.asarray(p, np.float32).astype(np.float64),
            np.asarray(o, np.float64),
            -1.0 if max_range is None else max_range,
            True,
            False,
        )
    return t


def assert_same_map(m, tree, res):
    k1, v1 = mapper_leaves(m)
    k2, v2 = octomap_leaves(tree, res)
    assert len(k1) == len(k2) == tree.getNumLeafNodes()
    assert np.array_equal(k1, k2)
    assert np.array_equal(v1.view(np.uint32), v2.view(np.uint32))  # bit for bit


def scene_scans(rng, n_scans=6, n_points=1500, spread=1.5, reach=(0.5, 7.0)):
    """Scans from nearby origins hitting a 'scene': a ground plane, a wall and random blobs."""
    scans = []
    for _ in range(n_scans):
        o = rng.uniform(-spread, spread, 3) + [0.0, 0.0, 1.0]
        d = rng.normal(size=(n_points, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = rng.uniform(*reach, size=n_points)
        down = d[:, 2] < -0.05
        r[down] = np.minimum(r[down], (o[2] / -d[down, 2]))  # ground at z = 0
        pts = (o + d * r[:, None]).astype(np.float32)
        scans.append((o, pts))
    return scans


def test_logodds_constants_as_octomap():
    t = pyoctomap.OcTree(0.1)
    assert octomap_logodds(0.7) == np.float32(t.getProbHitLog())
    assert octomap_logodds(0.4) == np.float32(t.getProbMissLog())
    assert octomap_logodds(0.1192) == np.float32(t.getClampingThresMinLog())
    assert octomap_logodds(0.971) == np.float32(t.getClampingThresMaxLog())


@pytest.mark.parametrize("threads", [1, 2])
def test_random_scans_equal_octomap(rng, threads):
    res, max_range = 0.1, 5.0  # some rays beyond max range
    scans = scene_scans(rng)
    m = OccupancyMapper(res=res, max_range=max_range, threads=threads)
    for o, p in scans:
        m.insert_scan(Scan(0, o, [0, 0, 0, 1], p))
    assert m.stats.rays_truncated > 0
    assert_same_map(m, octomap_tree(scans, res, max_range), res)


def test_points_on_voxel_boundaries_and_far_origin(rng):
    res = 0.1
    scans = []
    for _ in range(4):
        o = np.array([12.3456, -7.891, 1.2345]) + rng.uniform(-0.3, 0.3, 3)  # far from the first voxel
        pts = o + rng.uniform(-4, 4, (1200, 3))
        pts = (np.round(pts / res) * res).astype(np.float32)  # exactly on borders (as float32)
        pts[:50] = np.round(o / res) * res  # endpoints in / next to the origin voxel
        scans.append((o, pts))
    m = OccupancyMapper(res=res, max_range=None, threads=2)
    for o, p in scans:
        m.insert_points(p, o)
    assert_same_map(m, octomap_tree(scans, res, None), res)


def test_repeated_scans_reach_the_clamps_like_octomap(rng):
    res = 0.2
    scans = scene_scans(rng, n_scans=2, n_points=600, spread=0.2) * 12  # the same scans again and again
    m = OccupancyMapper(res=res, max_range=4.0, threads=2)
    for o, p in scans:
        m.insert_points(p, o)
    tree = octomap_tree(scans, res, 4.0)
    assert_same_map(m, tree, res)
    _, v = mapper_leaves(m)
    assert np.any(v == m.clamp_max_log) and np.any(v == m.clamp_min_log)


def test_custom_sensor_model_equal_octomap(rng):
    res = 0.05
    kw = dict(prob_hit=0.9, prob_miss=0.3, clamp_min=0.2, clamp_max=0.95)
    scans = scene_scans(rng, n_scans=4, n_points=800, reach=(0.3, 3.0))
    m = OccupancyMapper(res=res, max_range=2.5, threads=1, **kw)
    for o, p in scans:
        m.insert_points(p, o)
    assert_same_map(m, octomap_tree(scans, res, 2.5, **kw), res)


def test_pool_growth_replay_is_exact(rng):
    """Tiny block pools force the grow-and-replay path on every scan."""
    res = 0.1
    scans = scene_scans(rng, n_scans=3, n_points=1000)
    m = OccupancyMapper(res=res, max_range=6.0, threads=2)
    m.store = BlockStore(threads=m.store.threads, blocks=1, table=4)
    m.store.prereserve = False
    for o, p in scans:
        m.insert_points(p, o)
    m.flush()
    assert m.store.replays >= 1  # the grow-and-replay path ran
    assert_same_map(m, octomap_tree(scans, res, 6.0), res)


def test_nonfinite_and_z_range_filters(rng):
    res = 0.1
    scans = scene_scans(rng, n_scans=3, n_points=900)
    dirty = []
    for o, p in scans:
        q = p.copy()
        q[::37] = np.nan
        q[5::41, 1] = np.inf
        dirty.append((o, q))
    zr = (0.05, 2.5)
    m = OccupancyMapper(res=res, max_range=6.0, z_range=zr, threads=2)
    for o, p in dirty:
        m.insert_points(p, o)
    clean = []
    for o, p in dirty:
        q = p[np.isfinite(p).all(axis=1)]
        q = q[(q[:, 2] >= zr[0]) & (q[:, 2] <= zr[1])]  # octomap_server pass-through, inclusive
        clean.append((o, q))
    assert m.stats.points_nonfinite == sum(int((~np.isfinite(p).all(axis=1)).sum()) for _, p in dirty)
    assert m.stats.points_outside_z > 0
    assert_same_map(m, octomap_tree(clean, res, 6.0), res)


def test_octomap_engine_wrapper_matches_native(rng):
    res = 0.1
    scans = scene_scans(rng, n_scans=2, n_points=700)
    nat = make_mapper("native", res=res, max_range=5.0)
    lib = make_mapper("octomap", res=res, max_range=5.0)
    for o, p in scans:
        nat.insert_points(p, o)
        lib.insert_points(p, o)
    g1, g2 = nat.to_grid(), lib.to_grid()
    assert np.array_equal(g1.origin_key, g2.origin_key)
    assert np.array_equal(g1.values, g2.values, equal_nan=True)
    assert nat.counts() == lib.counts()


def test_dense_grid_matches_leaves(rng):
    m = OccupancyMapper(res=0.1, max_range=4.0, threads=2)
    for o, p in scene_scans(rng, n_scans=2, n_points=500):
        m.insert_points(p, o)
    g = m.to_grid()
    keys, vals = m.to_octree_nodes()
    assert g.known.sum() == len(keys) == m.counts()["known"]
    idx = keys - g.origin_key
    assert np.array_equal(g.values[tuple(idx.T)], vals)
    assert np.all(idx.min(axis=0) == 0) and np.all(idx.max(axis=0) == np.array(g.shape) - 1)  # tight box
    c = g.counts()
    assert (c["known"], c["occupied"]) == (m.counts()["known"], m.counts()["occupied"])


def test_memory_follows_observed_volume():
    """Two small scans 1 km apart: a dense box would be ~10^12 voxels; blocks stay tiny."""
    m = OccupancyMapper(res=0.1, max_range=3.0, threads=2)
    rng = np.random.default_rng(3)
    for o in ([0.0, 0.0, 1.0], [1000.0, 1000.0, 300.0]):
        o = np.array(o)
        m.insert_points((o + rng.normal(0, 1, (300, 3))).astype(np.float32), o)
    lo, hi = m.key_bbox()
    assert np.prod((hi - lo).astype(float)) > 1e11
    assert m.memory_bytes() < 64 * 2**20


def test_bad_parameters():
    with pytest.raises(MappingError, match="--res"):
        OccupancyMapper(res=0)
    with pytest.raises(MappingError, match="--max-range"):
        OccupancyMapper(max_range=-1)
    with pytest.raises(MappingError, match="--prob-hit"):
        OccupancyMapper(prob_hit=0.3)
    with pytest.raises(MappingError, match="--clamp-min"):
        OccupancyMapper(clamp_min=0.9, clamp_max=0.8)
    with pytest.raises(MappingError, match="--z-range"):
        OccupancyMapper(z_range=(2, 1))
    with pytest.raises(MappingError, match="--engine"):
        make_mapper("voxblox")
    m = OccupancyMapper()
    with pytest.raises(MappingError, match="origin"):
        m.insert_points(np.zeros((3, 3), np.float32), [0, np.nan, 0])


def test_a_point_a_quintillion_metres_away_is_cut_at_max_range_quietly(recwarn):
    from mapqual.core.mapping.mapper import OccupancyMapper

    pts = np.array([[1e30, 0.0, 0.0], [3e38, 1.0, 1.0], [2.0, 0.0, 0.0]], np.float32)
    m = OccupancyMapper(res=0.1, max_range=5.0, threads=1)
    m.insert_points(pts, np.zeros(3))
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    assert m.stats.rays_truncated == 2 and m.stats.points_outside_keys == 0
    assert m.counts()["occupied"] == 1


def test_pools_that_would_not_fit_in_memory_are_refused_before_allocating(monkeypatch):
    from mapqual.core.mapping import block_store
    from mapqual.core.mapping.mapper import OccupancyMapper

    rng = np.random.default_rng(3)
    d = rng.normal(size=(3000, 3))
    pts = (d / np.linalg.norm(d, axis=1, keepdims=True) * 4.0).astype(np.float32)
    monkeypatch.setattr(block_store, "_available_bytes", lambda: 2**20)  # 1 MiB left on the machine
    m = OccupancyMapper(res=0.01, max_range=5.0, threads=1)
    with pytest.raises(
        MemoryError,
        match=r"the map would grow to [\d,]+ blocks of 8x8x8 voxels, .* GiB, and the machine has 0.0 GiB",
    ):
        m.insert_points(pts, np.zeros(3))
        m.counts()  # the queued scan is applied here at the latest
    monkeypatch.setattr(block_store, "_available_bytes", lambda: None)  # no /proc/meminfo: no check
    m = OccupancyMapper(res=0.01, max_range=5.0, threads=1)
    m.insert_points(pts, np.zeros(3))
    assert m.counts()["occupied"] > 0
