"""`mapqual build-map --tile` (tiled maps on Dask) against the single-process map, voxel for voxel.

The reference is `mapqual build-map` itself, whose map is checked against the real OctoMap in
tests/cli/test_build_map_cli.py; here the tiled map must equal it key for key and bit for bit.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.grid import KEY_OFFSET
from mapqual.core.base.scan import Scan
from mapqual.formats.octomap.tree_files import read_octree_leaves
from mapqual.formats.products.tiled_map import read_tiled_leaves


def run(args, capsys):
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    return out


def sorted_leaves(keys, values):
    order = np.lexsort(keys.T[::-1])
    return keys[order], values[order].view(np.uint32)  # compare float32 bit patterns


def assert_same_map(whole_ot, tiles):
    a = read_octree_leaves(whole_ot).expanded()
    b = read_tiled_leaves(tiles)
    ka, va = sorted_leaves(a.keys, a.values)
    kb, vb = sorted_leaves(b.keys, b.values)
    assert len(ka) == len(kb) > 1000
    np.testing.assert_array_equal(ka, kb)
    np.testing.assert_array_equal(va, vb)
    return kb


@pytest.fixture(scope="module")
def cluster():
    """One 2-worker local cluster for the module (as the runner starts them: 127.0.0.1, 1 thread)."""
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=40,
        env={"NUMBA_NUM_THREADS": "1"},
    ) as c:
        yield c.scheduler_address


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """A simulated OS1-16 run: 3 sweeps in a small world of boxes."""
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world
    from mapqual_cli.main import main

    d = tmp_path_factory.mktemp("tiled")
    world = save_world(generate_world("rect", 3, 16.0, "uniform", 5), d / "w")
    try:
        main(
            [
                "-q",
                "simulate",
                "--world",
                str(world),
                "--stops",
                "3",
                "--seed",
                "5",
                "-o",
                str(d / "run.mcap"),
            ]
        )
    except SystemExit as exc:
        assert exc.code == 0
    return d / "run.mcap"


def test_tiled_map_equals_the_single_process_map_on_two_workers(bag, cluster, tmp_path, capsys):
    whole, tiles = tmp_path / "whole.ot", tmp_path / "map.tiles"
    common = ["--max-range", "8", "--res", "0.1", "--z-range", "-0.5", "2.5"]
    single = json.loads(run(["--json", "build-map", str(bag), *common, "-o", str(whole)], capsys))
    out = run(
        ["--json", "build-map", str(bag), *common, "--tile", "4.8", "--scheduler", cluster, "-o", str(tiles)],
        capsys,
    )
    summary = json.loads(out)
    assert summary["peak_rss_per_worker_mib"] > 0
    for key in ("scans_mapped", "points_inserted", "dropped_outside_z_range", "rays_cut_at_max_range"):
        assert summary[key] == single[key], key  # the first pass counts the run as one mapper does
    assert summary["dropped_outside_z_range"] > 0 and summary["rays_cut_at_max_range"] > 0
    keys = assert_same_map(whole, tiles)
    index = json.loads((tiles / "index.json").read_text())
    assert index["format"] == "mapqual-tiled-map" and index["res"] == 0.1 and index["tile_m"] == 4.8
    assert index["tile_voxels"] == 48 and index["scans"] == 3 and index["frame"] == "map"
    assert index["parameters"]["max_range"] == 8.0
    # rays cross tiles: every scan feeds several tiles, and voxels lie on both sides of tile borders
    assert len(index["tiles"]) >= 9
    assert sum(t["scans"] for t in index["tiles"]) > 4 * index["scans"]
    assert {t["source_reads"] for t in index["tiles"]} == {1}  # a bag: streamed from its start
    local = (keys[:, :2] - KEY_OFFSET) % 48
    assert np.any(local == 0) and np.any(local == 47)
    # each tile file holds its column only, and the index's counts are the files'
    for t in index["tiles"]:
        lv = read_octree_leaves(tiles / t["file"])
        tx, ty = (int(s[1:]) for s in t["tile"].split("_")[1:])
        lo = np.array([tx, ty]) * 48 + KEY_OFFSET
        assert np.all((lv.keys[:, :2] >= lo) & (lv.keys[:, :2] < lo + 48))
        assert len(lv) == t["known"] and int(np.count_nonzero(lv.values > 0)) == t["occupied"]
    total = read_octree_leaves(whole).counts()
    assert sum(t["known"] for t in index["tiles"]) == total["known"]
    # convert merges the tiles into one .ot: the same tree as the single-process map's
    run(["convert", str(tiles), str(tmp_path / "merged.ot")], capsys)
    data = (tmp_path / "merged.ot").read_bytes()
    assert data[data.index(b"\ndata\n") :] == whole.read_bytes()[whole.read_bytes().index(b"\ndata\n") :]
    # info describes the folder; read_map (eval-metrics, plan-nbv) reads it as the merged grid
    info = json.loads(run(["--json", "info", str(tiles)], capsys))
    assert info["kind"] == "tiled-map" and info["tiles"] == len(index["tiles"])
    assert info["voxels_known"] == total["known"]
    from mapqual.formats.products.maps import read_map

    g_tiles, g_whole = read_map(tiles), read_map(whole)
    assert g_tiles.values.shape == g_whole.values.shape
    np.testing.assert_array_equal(g_tiles.origin_key, g_whole.origin_key)
    np.testing.assert_array_equal(g_tiles.values.view(np.uint32), g_whole.values.view(np.uint32))


def border_scans():
    """Scans at res 0.125 (exact in float32) with tiles of 2 m: points and origins exactly on tile
    borders and corners, rays running along a border, rays cut at --max-range across borders."""
    rng = np.random.default_rng(4)
    scans = []
    origins = [(0.5, 0.5, 1.0), (1.0, 0.0, 1.0), (2.0, 1.0, 0.5), (-0.25, 1.75, 1.5)]
    for i, o in enumerate(origins):
        g = np.arange(-3.0, 5.0, 1.0)
        xx, yy = np.meshgrid(g, g, indexing="ij")
        corners = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1)  # tile corners, z = 0
        along = np.stack([np.arange(-3.0, 5.0, 0.125), np.full(64, o[1]), np.full(64, o[2])], 1)
        d = rng.normal(size=(1500, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rand = np.asarray(o) + d * rng.uniform(0.3, 4.0, (1500, 1))
        pts = np.concatenate([corners, along, rand]).astype(np.float32)
        scans.append(Scan(i * 100_000_000, o, [0, 0, 0, 1], pts))
    return scans


def test_one_worker_and_points_on_tile_borders(tmp_path, capsys):
    from mapqual.formats.recordings.scanlog import write_scanlog

    log = write_scanlog(tmp_path / "border.mcap", border_scans())
    whole, tiles = tmp_path / "whole.ot", tmp_path / "b.tiles"
    common = ["--res", "0.125", "--max-range", "2.5"]
    run(["build-map", str(log), *common, "-o", str(whole)], capsys)
    run(["build-map", str(log), *common, "--tile", "2", "--workers", "1", "-o", str(tiles)], capsys)
    keys = assert_same_map(whole, tiles)
    # a scan log is re-read in time windows around each tile's runs of scans (a bag from its start)
    index = json.loads((tiles / "index.json").read_text())
    assert max(t["source_reads"] for t in index["tiles"]) >= 2
    # the corner point (2, 2, 0), 1.12 m from the third origin, is an occupied voxel of tile (1, 1)
    corner = np.array([16, 16, 0]) + KEY_OFFSET  # floor(2 / 0.125) = 16: the first key of tile 1
    lv = read_octree_leaves(tiles / "tile_x1_y1.ot")
    hit = np.flatnonzero(np.all(lv.keys == corner, axis=1))
    assert len(hit) == 1 and lv.values[hit[0]] > 0
    assert np.any((keys[:, 0] - KEY_OFFSET) % 16 == 15) and np.any((keys[:, 0] - KEY_OFFSET) % 16 == 0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--tile", "0.15"], "--tile must be a whole multiple of 8 voxels of res 0.1 m"),
        (["--tile", "-1.6"], "--tile must be a positive length in metres"),
        (["--workers", "2"], "--workers and --scheduler apply to a tiled map: add --tile M"),
        (["--tile", "1.6", "--sparse"], "--sparse: not with --tile"),
        (["--tile", "1.6", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "exclude each other"),
    ],
)
def test_bad_tiled_options_are_one_line(tmp_path, capsys, args, message):
    from mapqual.formats.recordings.scanlog import write_scanlog

    log = write_scanlog(tmp_path / "r.mcap", border_scans()[:1])
    code, _, err = run_cli(["build-map", str(log), *args, "-o", str(tmp_path / "m.tiles")], capsys)
    assert code == 1 and message in error_line(err)
    assert not (tmp_path / "m.tiles").exists()


def test_a_tiled_map_missing_a_tile_is_refused(tmp_path, capsys):
    from mapqual.formats.products.maps import read_map

    d = tmp_path / "m.tiles"
    d.mkdir()
    entry = {"tile": "tile_x0_y0", "file": "tile_x0_y0.ot", "known": 3}
    index = {"format": "mapqual-tiled-map", "format_version": 1, "res": 0.1, "tile_m": 1.6, "tiles": [entry]}
    (d / "index.json").write_text(json.dumps(index))
    with pytest.raises(Exception, match="tile_x0_y0.ot: a tile listed in .* is missing"):
        read_map(d, "--map")
    (d / "index.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(Exception, match="not a mapqual tiled map's index"):
        read_map(d, "--map")


def test_a_failing_tile_leaves_nothing_and_names_the_tile(tmp_path, monkeypatch):
    """A tile's own error is one line naming the tile; the folder is not written (no resume note)."""
    from distributed import Client

    import mapqual.core.mapping.tiles as tiles
    from mapqual.core.base.errors import MappingError
    from mapqual.formats.recordings.scanlog import write_scanlog
    from mapqual.tiled_maps import build_tiled_map

    def broken(scans, grid, tile, mapper):
        if tile == (1, 1):
            raise MappingError("the mapper ran out of luck")
        return real(scans, grid, tile, mapper)

    real = tiles.map_tile
    monkeypatch.setattr(tiles, "map_tile", broken)  # the tasks run in this process's threads
    log = write_scanlog(tmp_path / "border.mcap", border_scans())
    out = tmp_path / "b.tiles"
    kw = {"dashboard_address": "127.0.0.1:0"}  # this machine only, no fixed port (8787 may be taken)
    with Client(processes=False, n_workers=1, threads_per_worker=1, **kw) as client:
        with pytest.raises(MappingError) as err:
            build_tiled_map(log, out, tile=2.0, res=0.125, max_range=2.5, scheduler=client)
    assert str(err.value) == f"{out}: tile_x1_y1 failed: the mapper ran out of luck; nothing written"
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".b.tiles")]
