"""eval-metrics of a tiled map (build-map --tile) run per tile on Dask, against the untiled run.

The untiled run on the same tiled folder merges the tiles into one grid (the tiles are checked
equal to the single-process map in tests/cli/test_tiled_map.py); run per tile, every row of the
cuboid table, the statistics and the occupancy check must be the same, bit for bit.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.base.scan import Scan


def run(args, capsys):
    code, out, err = run_cli(args, capsys)
    assert code == 0, err
    return out


def scans():
    """Four scans at res 0.125 around the tile corner (2, 2) of 2 m tiles: points on walls and a
    floor, rays crossing tile borders."""
    rng = np.random.default_rng(7)
    out = []
    for i, o in enumerate([(0.6, 0.7, 1.0), (2.4, 0.9, 1.0), (2.2, 2.6, 1.2), (0.9, 3.1, 0.8)]):
        d = rng.normal(size=(3000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = np.asarray(o) + d * rng.uniform(0.5, 2.2, (3000, 1))
        pts[:, 2] = np.clip(pts[:, 2], 0.0, 2.4)  # a floor at z = 0 and a ceiling
        out.append(Scan(i * 100_000_000, o, [0, 0, 0, 1], pts.astype(np.float32)))
    return out


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A tiled map (2 m tiles, 4 and more of them) and a reference grid (.npz) of the scans' points
    that reaches past the map on one side and stops short of it on another."""
    from mapqual.formats.products.grid_npz import save_grid_npz
    from mapqual.formats.recordings.scanlog import write_scanlog
    from mapqual_cli.main import main

    d = tmp_path_factory.mktemp("tiledq")
    ss = scans()
    log = write_scanlog(d / "run.mcap", ss)
    tiles = d / "map.tiles"
    try:
        main(
            ["-q", "build-map", str(log), "--res", "0.125", "--max-range", "2.5", "--tile", "2"]
            + ["--workers", "1", "-o", str(tiles)]
        )
    except SystemExit as exc:
        assert exc.code == 0
    res = 0.125
    pts = np.concatenate([s.points for s in ss]).astype(np.float64)
    keys = np.floor(pts / res).astype(np.int64) + KEY_OFFSET
    lo = np.array([KEY_OFFSET - 12, KEY_OFFSET - 4, KEY_OFFSET - 2])  # from (-1.5, -0.5, -0.25) m
    hi = np.array([KEY_OFFSET + 40, KEY_OFFSET + 30, KEY_OFFSET + 22])
    vals = np.zeros(tuple(hi - lo), np.float32)
    k = keys[np.all((keys >= lo) & (keys < hi), axis=1)] - lo
    vals[k[:, 0], k[:, 1], k[:, 2]] = 1.0
    ref = save_grid_npz(VoxelGrid(vals, res, lo, kind="binary", frame_id="map"), d / "ref.npz")
    # the same map with an inner tile left out: its cuboids are unobserved in the merged map
    holed = d / "holed.tiles"
    shutil.copytree(tiles, holed)
    index = json.loads((holed / "index.json").read_text())
    index["tiles"] = [t for t in index["tiles"] if t["tile"] != "tile_x0_y0"]
    (holed / "index.json").write_text(json.dumps(index))
    (holed / "tile_x0_y0.ot").unlink()
    return {"full": tiles, "holed": holed}, ref


@pytest.mark.parametrize("which", ["full", "holed"])
def test_eval_metrics_per_tile_equals_the_untiled_run(inputs, which, tmp_path, capsys):
    tiles, ref = inputs[0][which], inputs[1]
    index = json.loads((tiles / "index.json").read_text())
    assert len(index["tiles"]) >= 4
    common = ["--reference", str(ref), "--cuboid", "0.5", "--occ-threshold", "0.5,0.8", "--no-plots"]
    common += ["--metrics", "cov,acc,ahd,kap,fscore,dkl,l1,wd"]
    run(["eval-metrics", "--map", str(tiles), *common, "-o", str(tmp_path / "whole")], capsys)
    out = run(
        ["--json", "eval-metrics", "--map", str(tiles), *common, "--workers", "2", "-o", str(tmp_path / "t")],
        capsys,
    )
    a = pd.read_csv(tmp_path / "whole" / "cuboids.csv")
    b = pd.read_csv(tmp_path / "t" / "cuboids.csv")
    sa = json.loads((tmp_path / "whole" / "summary.json").read_text())
    sb = json.loads((tmp_path / "t" / "summary.json").read_text())
    tiled = sb["tiled"]
    assert tiled["tiles_scored"] >= 4 and tiled["workers"] >= 1
    # the untiled table's rows in the tiles scored, every column the same
    tile_of = np.floor_divide(a[["ix", "iy"]].to_numpy(), 4)  # 2 m tiles of 0.5 m cuboids
    scored = {tuple(int(v) for v in t["tile"][len("tile_x") :].split("_y")) for t in index["tiles"]}
    keep = np.array([tuple(t) in scored for t in tile_of])
    skipped = a[~keep]
    assert tiled["cuboids_skipped_no_observation"] == len(skipped)
    assert tiled["tiles_skipped_no_observation"] == (which == "holed")
    assert len(skipped) == (4 * 4 * 5 if which == "holed" else 0)  # 4 x 4 columns of 5 cuboids
    assert not skipped["observed"].any()  # the skipped tiles' cuboids are all unobserved
    # DKL's kernel groups the common probabilities of its batch of cuboids (metric_kernels.dkl_sums):
    # per tile the batches differ, so its sums may round differently in the last bit
    rows = a[keep].reset_index(drop=True)
    np.testing.assert_allclose(rows["dkl"], b["dkl"], rtol=1e-14, atol=0)
    exact = [c for c in a.columns if c != "dkl"]
    pd.testing.assert_frame_equal(rows[exact], b[exact], check_exact=True)
    assert len(b) > 50 and b["observed"].sum() > 10 and (b["set"] == "occ").sum() > 10
    # the statistics (over observed cuboids) and the occupancy check are the untiled run's
    assert {k: v for k, v in sb["statistics"].items() if k != "dkl"} == {
        k: v for k, v in sa["statistics"].items() if k != "dkl"
    }
    assert sb["statistics"]["dkl"]["count"] == sa["statistics"]["dkl"]["count"] > 10
    assert sb["occ_threshold_check"] == sa["occ_threshold_check"]
    for k in ("observed_u_occ", "observed_u_empty", "observed_u_occ_n_rec_0"):
        assert sb["counts"][k] == sa["counts"][k], k
    assert json.loads(out)["counts"]["cuboids"] == len(b)


def test_a_cuboid_that_does_not_divide_the_tile_is_refused(inputs, tmp_path, capsys):
    tiles, ref = inputs[0]["full"], inputs[1]
    args = ["eval-metrics", "--map", str(tiles), "--reference", str(ref), "--cuboid", "0.75"]
    code, _, err = run_cli([*args, "--workers", "1", "-o", str(tmp_path / "o")], capsys)
    assert (
        code == 1
        and "not a whole number of cuboids" in error_line(err)
        and "--cuboid 0.75" in error_line(err)
    )
    assert not (tmp_path / "o").exists()
