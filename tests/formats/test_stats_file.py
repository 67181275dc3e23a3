"""Stats grid file and per-cell table: round trips, resumed updates, corrupt files."""

import numpy as np
import pytest

from mapqual.core.base.errors import FormatError
from mapqual.core.stats.viewpoint_stats import ViewpointStats
from mapqual.formats.products.stats_file import load_stats_npz, read_table, save_stats_npz, write_stats_table


def _scans(rng, n=6):
    out = []
    for _ in range(n):
        o = rng.uniform(-3, 3, 3)
        out.append((o, o + rng.normal(0, 4, (400, 3))))
    return out


def test_round_trip_and_resume(tmp_path, rng):
    scans = _scans(rng)
    whole = ViewpointStats(cuboid=0.5, sectors=16, max_range=9.0, z_offset=0.25)
    for o, p in scans:
        whole.update_points(o, p)
    first = ViewpointStats(cuboid=0.5, sectors=16, max_range=9.0, z_offset=0.25)
    for o, p in scans[:3]:
        first.update_points(o, p)
    path = save_stats_npz(first.result(), tmp_path / "half.npz", {"producer": "test"})
    loaded = load_stats_npz(path)
    assert (loaded.cuboid, loaded.sectors, loaded.max_range, loaded.z_offset, loaded.scans) == (
        0.5,
        16,
        9.0,
        0.25,
        3,
    )
    assert loaded.metadata["provenance"] == {"producer": "test"}
    np.testing.assert_array_equal(loaded.acc, first.result().acc)
    resumed = ViewpointStats(grid=loaded)
    for o, p in scans[3:]:
        resumed.update_points(o, p)
    a, b = resumed.result().to_table(), whole.result().to_table()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-12, err_msg=k)
    # plain numpy can read the file
    z = np.load(path)
    assert z["n_obs"].dtype == np.int32 and z["sector_mask"].dtype == np.uint64


def test_table_csv_and_parquet(tmp_path, rng):
    vs = ViewpointStats()
    for o, p in _scans(rng, 2):
        vs.update_points(o, p)
    g = vs.result()
    paths = write_stats_table(g, tmp_path / "s.csv", {"producer": "test"})
    cols, meta = read_table(paths[0])
    ref = g.to_table()
    assert meta["cuboid"] == 1.0 and meta["provenance"] == {"producer": "test"}
    for k in ref:
        np.testing.assert_allclose(cols[k], ref[k], rtol=1e-15, err_msg=k)
    if len(paths) > 1:
        pq, pmeta = read_table(paths[1])
        assert pmeta["cuboid"] == 1.0
        for k in ref:
            np.testing.assert_array_equal(pq[k], ref[k])


def test_corrupt_files(tmp_path, rng):
    vs = ViewpointStats()
    vs.update_points([0, 0, 0], np.ones((2, 3)))
    p = save_stats_npz(vs.result(), tmp_path / "s.npz")
    t = tmp_path / "t.npz"
    t.write_bytes(p.read_bytes()[:60])
    with pytest.raises(FormatError, match="t.npz"):
        load_stats_npz(t)
    with pytest.raises(FormatError, match="not found"):
        load_stats_npz(tmp_path / "none.npz")
    np.savez(tmp_path / "other.npz", values=np.zeros(3))
    with pytest.raises(FormatError, match="not a mapqual stats file"):
        load_stats_npz(tmp_path / "other.npz")
    with np.load(p) as z:
        d = {k: z[k] for k in z.files}
    assert (d["n_obs"] > 0).any()
    d["r_min"] = np.where(d["n_obs"] > 0, np.nan, d["r_min"])  # observed cells without a finite r_min
    np.savez(tmp_path / "nan.npz", **d)
    with pytest.raises(FormatError, match=r"nan.npz: \d+ observed cell\(s\) with a non-finite 'r_min'"):
        load_stats_npz(tmp_path / "nan.npz")


def test_cells_share_the_cuboid_index_convention(rng):
    from mapqual.core.quality.cuboids import cuboid_cell_index, cuboid_flat_id

    for cuboid, z_off in ((1.0, 0.0), (0.5, 0.2), (2.0, -1.0)):
        vs = ViewpointStats(cuboid=cuboid, z_offset=z_off)
        for o, p in _scans(rng, 2):
            vs.update_points(o, p)
        g = vs.result()
        t = g.to_table()
        cells = np.column_stack([t["ix"], t["iy"], t["iz"]])
        np.testing.assert_array_equal(t["cuboid_id"], cuboid_flat_id(cells))
        centres = g.centre(cells)
        np.testing.assert_array_equal(cuboid_cell_index(centres, cuboid, z_off), cells)
        corners = np.column_stack([t["x"], t["y"], t["z"]])
        np.testing.assert_array_equal(cuboid_cell_index(corners + 1e-9, cuboid, z_off), cells)
