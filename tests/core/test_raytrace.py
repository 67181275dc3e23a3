"""Ray traversal: OctoMap-exact keys against the real OctoMap, general cells against brute force."""

import ctypes
import glob
import os

import numpy as np
import pytest

from mapqual.core.base import raytrace as rt
from mapqual.core.base.errors import MappingError
from mapqual.core.base.grid import coord_to_key

pyoctomap = pytest.importorskip("pyoctomap")

_SYMBOL = (
    "_ZNK7octomap14OcTreeBaseImplINS_10OcTreeNodeENS_23AbstractOccupancyOcTreeEE"
    "14computeRayKeysERKN8octomath7Vector3ES7_RNS_6KeyRayE"
)


def _octomap_compute_ray_keys():
    """OctoMap's own computeRayKeys from the library pyoctomap loads (not wrapped in Python).

    The call passes the OcTree pointer pyoctomap holds, two float32 point3d and a KeyRay
    laid out as {std::vector<OcTreeKey> (begin, end, capacity), end_of_ray} over our buffer.
    """
    libdir = os.path.join(os.path.dirname(pyoctomap.__file__), "..", "pyoctomap.libs")
    paths = glob.glob(os.path.join(libdir, "liboctomap-*.so*")) + glob.glob(
        os.path.join(os.path.dirname(pyoctomap.__file__), "lib", "liboctomap.so*")
    )
    for path in paths:
        try:
            fn = getattr(ctypes.CDLL(path), _SYMBOL)
        except (OSError, AttributeError):
            continue
        fn.restype = ctypes.c_bool
        fn.argtypes = [ctypes.c_void_p] * 4
        return fn
    return None


_CRK = _octomap_compute_ray_keys()
needs_octomap = pytest.mark.skipif(_CRK is None, reason="OctoMap computeRayKeys symbol not found")
_MAX = 100000  # OctoMap's KeyRay::maxSize


class OctoMapRays:
    def __init__(self, res):
        self.tree = pyoctomap.OcTree(res)
        self.buf = np.zeros((_MAX, 3), np.uint16)
        self.kr = (ctypes.c_void_p * 4)()

    def __call__(self, o, e):
        b = self.buf.ctypes.data
        self.kr[0], self.kr[1], self.kr[2], self.kr[3] = b, b + _MAX * 6, b + _MAX * 6, b
        o = np.ascontiguousarray(o, np.float32)
        e = np.ascontiguousarray(e, np.float32)
        ok = _CRK(self.tree._get_ptr_addr(), o.ctypes.data, e.ctypes.data, ctypes.addressof(self.kr))
        n = (self.kr[3] - b) // 6
        return self.buf[:n].astype(np.int32) if ok else None


def _same(a, b):
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and np.array_equal(a, b)


# ---------------------------------------------------------------- OctoMap-exact keys
@needs_octomap
@pytest.mark.parametrize("res", [0.1, 0.05, 0.25, 1.0])
def test_random_rays_equal_octomap(res, rng):
    ref = OctoMapRays(res)
    for _ in range(1500):
        o = rng.uniform(-8, 8, 3).astype(np.float32)
        e = (o + rng.normal(0, 5, 3)).astype(np.float32)
        assert _same(rt.octomap_ray_keys(o, e, res), ref(o, e)), (o, e)


@needs_octomap
def test_boundary_axis_diagonal_and_degenerate_rays_equal_octomap(rng):
    res = 0.1
    ref = OctoMapRays(res)
    grid = (np.arange(-30, 31) * np.float32(0.1)).astype(np.float32)  # exact voxel borders (float32)
    cases = [
        ([0, 0, 0], [1, 0, 0]),
        ([0, 0, 0], [-1, 0, 0]),
        ([0.05, 0.05, 0.05], [0.05, 0.05, 2.0]),
        ([0, 0, 0], [1, 1, 1]),
        ([0, 0, 0], [-1, -1, -1]),
        ([0.3, 0.3, 0.3], [-0.3, 0.3, -0.3]),
        ([0.1, 0.2, 0.3], [0.1, 0.2, 0.3]),
        ([0.01, 0.01, 0.01], [0.09, 0.02, 0.05]),  # same voxel
        ([0.0, 0.0, 0.0], [0.1, 0.0, 0.0]),
        ([-0.1, -0.1, -0.1], [0.0, 0.0, 0.0]),
        ([1.25, -3.5, 0.7], [1.25, -3.5, -0.7]),
        ([2.0, 2.0, 0.0], [-2.0, -2.0, 0.0]),
    ]
    for _ in range(800):
        o = rng.choice(grid, 3)
        e = rng.choice(grid, 3)
        if rng.random() < 0.5:
            e[rng.integers(3)] = o[rng.integers(3)]
        cases.append((o, e))
    for o, e in cases:
        o = np.asarray(o, np.float32)
        e = np.asarray(e, np.float32)
        assert _same(rt.octomap_ray_keys(o, e, res), ref(o, e)), (o, e)


@needs_octomap
def test_out_of_key_range_matches_octomap():
    ref = OctoMapRays(0.1)
    o = np.array([0, 0, 0], np.float32)
    e = np.array([3300.0, 0, 0], np.float32)  # beyond +3276.8 m
    assert rt.octomap_ray_keys(o, e, 0.1) is None and ref(o, e) is None


def test_hand_computed_octomap_keys():
    k = rt.octomap_ray_keys([0.05, 0.05, 0.05], [0.35, 0.05, 0.05], 0.1) - rt.KEY_OFFSET
    assert k.tolist() == [[0, 0, 0], [1, 0, 0], [2, 0, 0]]  # end voxel (3) excluded
    assert rt.octomap_ray_keys([0.01, 0.02, 0.03], [0.04, 0.05, 0.06], 0.1).shape == (0, 3)
    k = rt.octomap_ray_keys([-0.05, 0.05, 0.05], [-0.35, 0.05, 0.05], 0.1) - rt.KEY_OFFSET
    assert k[:, 0].tolist() == [-1, -2, -3]


@needs_octomap
def test_scan_rays_follow_compute_update(rng):
    """Free keys per ray, end keys and max-range truncation as OctoMap's computeUpdate."""
    res, max_range = 0.1, 3.0
    ref = OctoMapRays(res)
    origin = np.array([0.37, -0.21, 1.13], np.float32)
    pts = (origin + rng.normal(0, 2.5, (400, 3))).astype(np.float32)
    rays = rt.octomap_scan_rays(origin, pts, res, max_range)
    for i, p in enumerate(pts):
        d = (p - origin).astype(np.float32)
        norm = float(np.sqrt(np.float64(np.float32(np.float32(d[0] * d[0] + d[1] * d[1]) + d[2] * d[2]))))
        if norm <= max_range:
            end = p
            assert rays.end_valid[i] and not rays.truncated[i]
            assert np.array_equal(rays.end_keys[i], coord_to_key(p.astype(np.float64), res))
        else:
            u = (d / np.float32(norm)).astype(np.float32)
            end = (origin + u * np.float32(max_range)).astype(np.float32)
            assert rays.truncated[i] and not rays.end_valid[i]
        got = rays.free[rays.offsets[i] : rays.offsets[i] + rays.counts[i]]
        assert _same(got, ref(origin, end)), i


def test_bad_inputs_raise():
    with pytest.raises(MappingError, match="res"):
        rt.octomap_ray_keys([0, 0, 0], [1, 1, 1], 0.0)
    with pytest.raises(MappingError, match="finite"):
        rt.octomap_ray_keys([0, 0, np.nan], [1, 1, 1], 0.1)
    with pytest.raises(MappingError, match="max_range"):
        rt.traverse_cells([0, 0, 0], [1, 1, 1], 1.0, max_range=-2)


# ---------------------------------------------------------------- general cells
def _brute_cells(o, e, cell):
    """Cells whose box the segment crosses (slab test on every cell of the bounding box)."""
    lo = np.floor(np.minimum(o, e) / cell).astype(int) - 1
    hi = np.floor(np.maximum(o, e) / cell).astype(int) + 1
    idx = np.stack(np.meshgrid(*[np.arange(lo[a], hi[a] + 1) for a in range(3)], indexing="ij"), -1).reshape(
        -1, 3
    )
    bmin, bmax = idx * cell, (idx + 1) * cell
    d = e - o
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = (bmin - o) / d, (bmax - o) / d
    t0 = np.max(np.where(d != 0, np.minimum(ta, tb), -np.inf), axis=1)
    t1 = np.min(np.where(d != 0, np.maximum(ta, tb), np.inf), axis=1)
    inside_flat = np.all((d != 0) | ((bmin <= o) & (o < bmax)), axis=1)
    hit = inside_flat & (np.maximum(t0, 0.0) < np.minimum(t1, 1.0))
    return {tuple(c) for c in idx[hit].tolist()}


@pytest.mark.parametrize("cell", [1.0, 0.1, 0.37])
def test_cells_equal_brute_force(cell, rng):
    for _ in range(60):
        o = rng.uniform(-4, 4, 3)
        e = o + rng.normal(0, 6 * cell, 3)
        cells = rt.traverse_cells(o, e, cell)
        assert {tuple(c) for c in cells.tolist()} == _brute_cells(o, e, cell)
        assert len({tuple(c) for c in cells.tolist()}) == len(cells)  # each cell once
        steps = np.abs(np.diff(cells, axis=0)).sum(axis=1)
        assert np.all(steps == 1)  # 6-connected walk
        assert tuple(cells[0]) == tuple(np.floor(o / cell).astype(int))
        assert tuple(cells[-1]) == tuple(np.floor(e / cell).astype(int))


def test_cells_hand_cases():
    # along x from the middle of cell 0 to the middle of cell 3, end included
    c = rt.traverse_cells([0.5, 0.5, 0.5], [3.5, 0.5, 0.5], 1.0)
    assert c.tolist() == [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]
    c = rt.traverse_cells([0.5, 0.5, 0.5], [3.5, 0.5, 0.5], 1.0, include_end=False)
    assert c.tolist() == [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    # zero length: the one cell (or nothing without the end)
    assert rt.traverse_cells([2.2, 2.2, 2.2], [2.2, 2.2, 2.2], 1.0).tolist() == [[2, 2, 2]]
    assert rt.traverse_cells([2.2, 2.2, 2.2], [2.2, 2.2, 2.2], 1.0, include_end=False).shape == (0, 3)
    # exact corner crossing: x steps before y (documented tie rule)
    c = rt.traverse_cells([0.5, 0.5, 0.5], [1.5, 1.5, 0.5], 1.0)
    assert c.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
    # negative direction, starting exactly on a border
    c = rt.traverse_cells([0.0, 0.5, 0.5], [-2.5, 0.5, 0.5], 1.0)
    assert c.tolist() == [[0, 0, 0], [-1, 0, 0], [-2, 0, 0], [-3, 0, 0]]


def test_cells_max_range_and_batch(rng):
    o = np.array([0.5, 0.5, 0.5])
    ends = np.array([[10.5, 0.5, 0.5], [0.5, 2.5, 0.5], [0.5, 0.5, -30.0]])
    cr = rt.traverse_cells_batch(o, ends, 1.0, max_range=5.0)
    assert cr.reached.tolist() == [False, True, False]
    ray0 = cr.cells[cr.offsets[0] : cr.offsets[1]]
    assert ray0[:, 0].tolist() == [0, 1, 2, 3, 4, 5]  # cut at x = 5.5
    ray1 = cr.cells[cr.offsets[1] : cr.offsets[2]]
    assert ray1[:, 1].tolist() == [0, 1, 2]
    ray2 = cr.cells[cr.offsets[2] : cr.offsets[3]]
    assert ray2[-1].tolist() == [0, 0, -5]  # z = 0.5 - 5 = -4.5
    # batch equals one-by-one
    many = o + rng.normal(0, 4, (50, 3))
    cr = rt.traverse_cells_batch(o, many, 0.5)
    for i, e in enumerate(many):
        assert np.array_equal(cr.cells[cr.offsets[i] : cr.offsets[i + 1]], rt.traverse_cells(o, e, 0.5))


def test_cell_index_matches_map_keys(rng):
    c = rng.uniform(-50, 50, (1000, 3))
    c[:100] = np.round(c[:100] / 0.1) * 0.1  # on borders
    assert np.array_equal(rt.cell_index(c, 0.1), coord_to_key(c, 0.1) - rt.KEY_OFFSET)
