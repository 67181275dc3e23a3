"""Tile geometry of tiled maps (`mapqual.core.mapping.tiles`): hand-computed keys and tiles, and
the per-tile mapping against the whole-run mapper on random scans."""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError, MappingError
from mapqual.core.base.scan import Scan
from mapqual.core.mapping.mapper import OccupancyMapper
from mapqual.core.mapping.tiles import (
    TileGrid,
    index_scans,
    map_tile,
    rays_meeting,
    scan_footprint,
    select_scans,
)

K0 = 32768


def test_tile_grid_keys_by_hand():
    g = TileGrid.of(3.2, 0.1)
    assert g.n == 32 and g.size == 3.2
    lo, hi = g.key_range(0, 0)
    assert lo.tolist() == [K0, K0] and hi.tolist() == [K0 + 32, K0 + 32]
    lo, hi = g.key_range(-1, 2)  # x in [-3.2, 0), y in [6.4, 9.6)
    assert lo.tolist() == [K0 - 32, K0 + 64] and hi.tolist() == [K0, K0 + 96]
    keys = np.array([[K0 - 1, K0, 0], [K0 + 31, K0 + 32, 0], [K0 - 33, K0 - 32, 0]])
    assert g.tile_of_keys(keys).tolist() == [[-1, 0], [0, 1], [-2, -1]]
    assert g.tiles_of_keys(np.array([K0 - 1, K0 + 5]), np.array([K0 + 32, K0 + 5])) == [
        (-1, 0),
        (0, 0),
        (1, 0),
    ]


@pytest.mark.parametrize("tile", [0.15, 0.4, 0.0, -3.2, float("nan")])
def test_tiles_must_be_whole_blocks(tile):
    with pytest.raises(ConfigError, match="tile must be"):
        TileGrid.of(tile, 0.1)


def test_footprint_and_rays_by_hand():
    o = np.array([0.05, 0.05, 1.0])  # key (K0, K0)
    pts = np.array([[1.05, 0.05, 1.0], [0.05, -30.0, 1.0], [np.nan, 0, 0]], np.float32)
    lo, hi = scan_footprint(o, pts, 2.0, 0.1)
    # x: origin key K0 to the first point's key K0+10; y: the second ray cut at 2 m, key K0-20
    assert lo.tolist() == [K0 - 2, K0 - 20 - 2] and hi.tolist() == [K0 + 10 + 2, K0 + 2]
    # a tile x in [1.6, 3.2) is met by no ray (the first ends at key K0+10, 2 keys of margin)
    assert rays_meeting(o, pts, 2.0, 0.1, [K0 + 16, K0 - 64], [K0 + 32, K0 + 64]).tolist() == [False] * 3
    assert rays_meeting(o, pts, 2.0, 0.1, [K0 + 12, K0], [K0 + 16, K0 + 8]).tolist() == [True, False, False]
    assert rays_meeting(o, pts, None, 0.1, [K0, K0 - 400], [K0 + 8, K0 - 290]).tolist() == [
        False,
        True,
        False,
    ]


def random_scans(rng, n=6, pts=2000):
    scans = []
    for i in range(n):
        o = np.array([0.7 * i, -0.4 * i, 1.0]) + rng.uniform(-0.1, 0.1, 3)
        d = rng.normal(size=(pts, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = (o + d * rng.uniform(0.3, 7.0, (pts, 1))).astype(np.float32)
        p[:40, 0] = np.float32(1.6)  # on the border of the 1.6 m tiles
        scans.append(Scan(i, o, [0, 0, 0, 1], p))
    return scans


@pytest.mark.parametrize("max_range", [4.0, None])
def test_tiles_together_are_the_whole_map_bit_for_bit(max_range):
    scans = random_scans(np.random.default_rng(3))
    whole = OccupancyMapper(max_range=max_range, threads=1)
    for s in scans:
        whole.insert_scan(s)
    k1, v1 = whole.to_octree_nodes()
    g = TileGrid.of(1.6, 0.1)
    idx = index_scans(scans, g, max_range)
    assert idx.scans == len(scans) and len(idx.tiles) > 20
    parts = [
        map_tile([scans[i] for i in lst], g, t, OccupancyMapper(max_range=max_range, threads=1))
        for t, lst in idx.tiles.items()
    ]
    k2 = np.concatenate([p.keys for p in parts])
    v2 = np.concatenate([p.values for p in parts])
    o1, o2 = np.lexsort(k1.T[::-1]), np.lexsort(k2.T[::-1])
    np.testing.assert_array_equal(k1[o1], k2[o2])
    np.testing.assert_array_equal(v1[o1].view(np.uint32), v2[o2].view(np.uint32))
    for p in parts:  # each tile holds its own column only
        assert np.all(g.tile_of_keys(p.keys) == np.array(p.tile))
    # the tile's mapper stored nothing outside its columns (restrict_columns), not just returned nothing
    t = max(parts, key=lambda p: len(p.keys)).tile
    lst = idx.tiles[t]
    mapper = OccupancyMapper(max_range=max_range, threads=1)
    map_tile([scans[i] for i in lst], g, t, mapper)
    keys, _ = mapper.to_octree_nodes()
    assert len(keys) and np.all(g.tile_of_keys(keys) == np.array(t))


def test_select_scans_checks_the_source_yields_the_same_scans():
    scans = random_scans(np.random.default_rng(1), n=4, pts=10)
    assert [s.stamp_ns for s in select_scans(scans, [1, 3], [1, 3])] == [1, 3]
    with pytest.raises(MappingError, match="scan 1 has stamp 1 now and 7 in the first pass"):
        list(select_scans(scans, [1], [7]))
    with pytest.raises(MappingError, match="yielded 4 scans now, fewer than in the first pass"):
        list(select_scans(scans, [2, 5]))
