"""Cuboid extraction (Algorithm 1), the cuboid-index convention and the cuboids file."""

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError, FormatError, GridError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid, coord_to_key
from mapqual.core.quality.cuboids import (
    CuboidSet,
    attach_map,
    cuboid_cell_index,
    cuboid_flat_id,
    cuboid_index_from_id,
    extract_cuboids,
    extract_reference_cuboids,
    observed_mask,
)
from mapqual.formats.products.cuboid_file import is_cuboids_file, load_cuboids, save_cuboids
from mapqual.formats.products.grid_npz import save_grid_npz

RES = 0.1


def grid(values, lo_vox, kind="probability"):
    return VoxelGrid(values, RES, np.asarray(lo_vox) + KEY_OFFSET, kind=kind)


def make_pair(rng, map_lo=(-7, -3, 0), map_shape=(34, 27, 25), ref_lo=(-12, -12, -5), ref_shape=(50, 48, 40)):
    ref = (rng.random(ref_shape) < 0.05).astype(np.float32)
    m = rng.random(map_shape).astype(np.float32)
    m[rng.random(map_shape) < 0.3] = np.nan
    return grid(m, map_lo), grid(ref, ref_lo, "binary")


def lookup(g: VoxelGrid, coords, unknown):
    """Values of grid g at metric coordinates through OctoMap keys (independent path)."""
    idx = coord_to_key(coords, g.res) - g.origin_key
    p = g.probability(unknown=unknown)
    inside = np.all((idx >= 0) & (idx < np.array(g.shape)), axis=-1)
    out = np.full(coords.shape[:-1], np.nan, np.float32)
    out[inside] = p[tuple(idx[inside].T)]
    return out


def voxel_centres(cs: CuboidSet, r: int):
    n = cs.n
    loc = (np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1) + 0.5) * cs.res
    return cs.min_corner[r] + loc


@pytest.mark.parametrize("ref_bigger", [True, False])
def test_blocks_match_the_grids_voxel_by_voxel(rng, ref_bigger):
    if ref_bigger:
        mp, ref = make_pair(rng)
    else:  # map larger than the reference
        mp, ref = make_pair(
            rng, map_lo=(-12, -12, -5), map_shape=(50, 48, 40), ref_lo=(-7, -3, 0), ref_shape=(34, 27, 25)
        )
    cs = extract_cuboids(mp, ref, cuboid=0.5)
    # intersection in voxels: x [-7, 27), y [-3, 24), z [0, 25) -> whole 5-voxel cuboids
    assert sorted(set(cs.index[:, 0])) == [-1, 0, 1, 2, 3, 4]
    assert sorted(set(cs.index[:, 1])) == [0, 1, 2, 3]
    assert sorted(set(cs.index[:, 2])) == [0, 1, 2, 3, 4]
    assert len(cs) == 6 * 4 * 5 and cs.n == 5
    for r in rng.choice(len(cs), 12, replace=False):
        c = voxel_centres(cs, r)
        np.testing.assert_array_equal(cs.gt[r], lookup(ref, c, 0.0) > 0.5)
        np.testing.assert_array_equal(cs.rec[r], lookup(mp, c, 0.5))
    np.testing.assert_array_equal(cs.occ, cs.gt.reshape(len(cs), -1).max(1) > 0)
    np.testing.assert_allclose(cs.min_corner, cs.index * 0.5)


def test_logodds_map_becomes_probability_with_unknown_half():
    v = np.full((10, 10, 10), np.nan, np.float32)
    v[0, 0, 0] = np.float32(np.log(0.7 / 0.3))
    cs = extract_cuboids(
        grid(v, (0, 0, 0), "logodds"), grid(np.zeros((10, 10, 10)), (0, 0, 0), "binary"), 1.0
    )
    assert cs.rec[0, 0, 0, 0] == pytest.approx(0.7, abs=1e-6)
    assert cs.rec[0, 1, 1, 1] == 0.5


def test_sets_and_observed_flags():
    n = 10
    ref = np.zeros((30, 10, 10), np.float32)
    ref[12, 3, 3] = 1  # cuboid 1 in U_occ
    mp = np.full((30, 10, 10), 0.5, np.float32)
    mp[:10] = 0.55  # cuboid 0: all within 0.5 ± 0.1 -> unobserved
    mp[10:20] = 0.45
    mp[15, 5, 5] = 0.4  # cuboid 1 observed by exactly p = 0.4
    mp[20:] = 0.59
    mp[25, 1, 1] = 0.6  # cuboid 2 observed by p = 0.6
    cs = extract_cuboids(grid(mp, (0, 0, 0)), grid(ref, (0, 0, 0), "binary"), 1.0)
    assert cs.index[:, 0].tolist() == [0, 1, 2]
    assert cs.occ.tolist() == [False, True, False]
    assert cs.set_labels.tolist() == ["empty", "occ", "empty"]
    assert cs.observed.tolist() == [False, True, True]
    assert observed_mask(np.full((1, n, n, n), 0.41, np.float32)).tolist() == [False]


def test_z_offset_and_crop(rng):
    mp, ref = make_pair(rng)
    cs = extract_cuboids(mp, ref, cuboid=0.5, z_offset=0.3)
    assert np.allclose((cs.min_corner[:, 2] - 0.3) / 0.5, np.round((cs.min_corner[:, 2] - 0.3) / 0.5))
    assert cs.min_corner[:, 2].min() == pytest.approx(0.3)  # z from 0 m: first whole cuboid starts at 0.3
    r = 5
    np.testing.assert_array_equal(cs.rec[r], lookup(mp, voxel_centres(cs, r), 0.5))
    cropped = extract_cuboids(mp, ref, cuboid=0.5, crop=(0.0, 0.0, 0.0, 1.2, 1.0, 2.5))
    assert sorted(set(cropped.index[:, 0])) == [0, 1] and sorted(set(cropped.index[:, 1])) == [0, 1]
    assert len(cropped) == 2 * 2 * 5


def test_clear_errors():
    a = grid(np.zeros((20, 20, 20)), (0, 0, 0))
    with pytest.raises(GridError, match="resolutions differ"):
        extract_cuboids(a, VoxelGrid(np.zeros((10, 10, 10)), 0.2, [KEY_OFFSET] * 3, "binary"))
    with pytest.raises(GridError, match="less than one whole"):
        extract_cuboids(a, grid(np.zeros((20, 20, 20)), (15, 0, 0), "binary"))  # 0.5 m overlap in x
    with pytest.raises(GridError, match="less than one whole"):
        extract_cuboids(a, grid(np.zeros((20, 20, 20)), (40, 0, 0), "binary"))  # disjoint
    with pytest.raises(GridError, match="less than one whole"):
        extract_cuboids(a, a, 1.0, crop=(0.1, 0.1, 0.1, 0.9, 1.9, 1.9))
    with pytest.raises(ConfigError, match="not a whole number"):
        extract_cuboids(a, a, 0.25)
    with pytest.raises(ConfigError, match="expected an integer >= 2"):
        extract_cuboids(a, a, 0.1)
    with pytest.raises(ConfigError, match="multiple of the voxel size"):
        extract_cuboids(a, a, 1.0, z_offset=0.05)
    with pytest.raises(ConfigError, match="--crop"):
        extract_cuboids(a, a, 1.0, crop=(0, 0, 0, -1, 1, 1))


def test_cell_index_agrees_with_voxel_keys(rng):
    pts = rng.uniform(-30, 30, (5000, 3))
    n = 10
    for z_off in (0.0, 0.7, -1.2):
        got = cuboid_cell_index(pts, 1.0, z_off)
        keys = coord_to_key(pts, RES) - KEY_OFFSET - np.array([0, 0, round(z_off / RES)])
        np.testing.assert_array_equal(got, np.floor_divide(keys, n))


def test_flat_id_round_trip_and_range(rng):
    idx = rng.integers(-(2**20), 2**20, (1000, 3))
    ids = cuboid_flat_id(idx)
    assert len(np.unique(ids)) == len(np.unique(idx, axis=0))
    np.testing.assert_array_equal(cuboid_index_from_id(ids), idx)
    assert cuboid_flat_id(np.array([0, 0, 0])) == (2**20 << 42) | (2**20 << 21) | 2**20
    with pytest.raises(GridError, match="outside"):
        cuboid_flat_id(np.array([[2**20, 0, 0]]))


def test_point_lands_in_its_cuboid(rng):
    """A reference voxel at a known coordinate is found in the cuboid cuboid_cell_index names."""
    ref = np.zeros((40, 40, 40), np.float32)
    mp = np.full((40, 40, 40), 0.2, np.float32)
    p = np.array([0.73, -0.55, 1.31])
    g = grid(ref, (-20, -20, -10), "binary")
    ref[tuple(coord_to_key(p, RES) - g.origin_key)] = 1
    cs = extract_cuboids(grid(mp, (-20, -20, -10)), g, 1.0)
    assert cs.occ.sum() == 1
    assert tuple(cs.index[cs.occ][0]) == tuple(cuboid_cell_index(p, 1.0)) == (0, -1, 1)
    assert cs.find(p) == int(np.flatnonzero(cs.occ)[0])
    with pytest.raises(GridError, match="no cuboid contains"):
        cs.find([100.0, 0, 0])


def test_reference_only_and_attach_map(rng):
    mp, ref = make_pair(rng)
    ref.values[:, :, 20:] = 0  # empty above z = 1.5 m
    full = extract_reference_cuboids(ref, 0.5, occupied_only=False)
    occ = extract_reference_cuboids(ref, 0.5)
    assert occ.rec is None and occ.observed.all() and occ.occ.all()
    assert len(full) == 9 * 9 * 8 and len(occ) == int(full.occ.sum()) == 9 * 9 * 4
    pair = extract_cuboids(mp, ref, 0.5)
    att = attach_map(occ, mp)  # as extract_cuboids: only the cuboids wholly inside the map
    ids = {tuple(i): r for r, i in enumerate(pair.index)}
    assert sorted(map(tuple, att.index)) == sorted(map(tuple, pair.index[pair.occ])) and len(att) < len(occ)
    for r in range(len(att)):
        np.testing.assert_array_equal(att.rec[r], pair.rec[ids[tuple(att.index[r])]])
        np.testing.assert_array_equal(att.gt[r], pair.gt[ids[tuple(att.index[r])]])
    c = voxel_centres(att, 0)
    expect = lookup(mp, c, 0.5)
    np.testing.assert_array_equal(att.rec[0], np.where(np.isnan(expect), 0.5, expect))
    far = grid(mp.values, (200, 0, 0))
    with pytest.raises(GridError, match="covers none of the"):
        attach_map(occ, far)


def test_save_load_round_trip_and_bad_files(tmp_path, rng):
    mp, ref = make_pair(rng)
    cs = extract_cuboids(mp, ref, 0.5, z_offset=0.5)
    path = save_cuboids(cs, tmp_path / "c.npz", {"why": "test"})
    assert is_cuboids_file(path)
    back = load_cuboids(path)
    np.testing.assert_array_equal(back.gt, cs.gt)
    np.testing.assert_array_equal(back.rec, cs.rec)
    np.testing.assert_array_equal(back.index, cs.index)
    assert (back.res, back.cuboid, back.z_offset) == (cs.res, cs.cuboid, cs.z_offset)
    with np.load(path) as z:  # plain numpy users
        assert z["gt"].dtype == np.uint8 and z["rec"].shape == (len(cs), 5, 5, 5)
        np.testing.assert_allclose(z["min_corner"], cs.min_corner)
        np.testing.assert_array_equal(z["cuboid_id"], cuboid_flat_id(cs.index))
    assert back.metadata["provenance"]["parameters"] == {"why": "test"}
    ro = save_cuboids(extract_reference_cuboids(ref, 0.5), tmp_path / "r.npz")
    assert load_cuboids(ro).rec is None
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="corrupt or truncated"):
        load_cuboids(tmp_path / "cut.npz")
    save_grid_npz(ref, tmp_path / "grid.npz")
    assert not is_cuboids_file(tmp_path / "grid.npz")
    with pytest.raises(FormatError, match="not a mapqual cuboids file"):
        load_cuboids(tmp_path / "grid.npz")
    with pytest.raises(FormatError, match="not found"):
        load_cuboids(tmp_path / "missing.npz")
    # rec edited outside mapqual: NaN or out-of-range probabilities name the file and the cuboid
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["rec"] = arrays["rec"].copy()
    arrays["rec"][2, 0, 0, 0] = np.nan
    np.savez(tmp_path / "edited.npz", **arrays)
    with pytest.raises(
        FormatError, match=r"edited.npz: 1 rec value\(s\) NaN or outside \[0, 1\] \(first in cuboid 2\)"
    ):
        load_cuboids(tmp_path / "edited.npz")
    # a damaged 'meta' or a non-positive res/cuboid: one FormatError naming the file, not a traceback
    import json

    meta = json.loads(str(arrays["meta"]))
    arrays["rec"][2, 0, 0, 0] = 0.5
    for field, value, message in (
        ("meta", json.dumps({**meta, "metadata": [1, 2]}), "'metadata' must be a JSON object"),
        ("meta", "[1, 2]", "'meta' must be a JSON object"),
        ("res", np.float64(-0.1), "the voxel size res must be a positive finite length"),
        ("cuboid", np.float64(np.nan), "the cuboid edge must be a positive finite length"),
    ):
        np.savez(tmp_path / "edited.npz", **{**arrays, field: np.array(value)})
        with pytest.raises(FormatError, match=r"edited\.npz: .*" + message):
            load_cuboids(tmp_path / "edited.npz")
    # flags and corners edited apart from the arrays: refused, naming what disagrees
    flipped_occ = ~arrays["occ"]
    flipped_obs = ~arrays["observed"]
    shifted = arrays["min_corner"] + np.array([0.05, 0.0, 0.0])
    dup = arrays["index"].copy()
    dup[1] = dup[0]
    for field, value, message in (
        ("occ", flipped_occ, r"the 'occ' flags of \d+ cuboid\(s\) \(first 0\) disagree with its gt"),
        ("observed", flipped_obs, "the 'observed' flags of"),
        ("min_corner", shifted, "'min_corner' disagrees with 'index'"),
        ("index", dup, "the same cuboid index appears more than once"),
    ):
        np.savez(tmp_path / "edited.npz", **{**arrays, field: value})
        with pytest.raises(FormatError, match=r"edited\.npz: " + message):
            load_cuboids(tmp_path / "edited.npz")
    np.savez(tmp_path / "edited.npz", **arrays)
    assert len(load_cuboids(tmp_path / "edited.npz")) == len(cs)  # the untouched arrays load
