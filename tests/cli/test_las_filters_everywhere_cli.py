"""--classes / --returns on every command that reads a survey cloud: eval-metrics with a LAS/LAZ
--map or --reference, ingest and stats on a LAS file or a folder of them (build-reference and
build-map: tests/cli/test_las_survey_cli.py)."""

from __future__ import annotations

import laspy
import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.formats.products.stats_file import read_table
from mapqual.formats.products.study_table import read_table_csv
from mapqual.formats.sources.registry import open_scan_source

RES = 0.25


def _scene():
    """Ground (class 2) on a 0.25 m lattice at z = 0.1, a wall (class 6) at x = 3.875 up to
    z = 2 m, both single returns, and a bush (class 5) above x, y in [1, 1.5): per column one
    first return on top, then a 2nd and a last one below. Voxels: 256 ground, 112 more of the
    wall (its lowest row shares the ground's), 12 bush (4 of them first returns)."""
    g = np.arange(0, 16) * RES + RES / 2
    X, Y = np.meshgrid(g, g)
    ground = np.c_[X.ravel(), Y.ravel(), np.full(X.size, 0.1)]
    Y, Z = np.meshgrid(g, g[:8])
    wall = np.c_[np.full(Y.size, 3.875), Y.ravel(), Z.ravel()]
    cols = [(x, y) for x in (1.125, 1.375) for y in (1.125, 1.375)]
    bush = np.array([(x, y, z) for x, y in cols for z in (1.375, 0.875, 0.625)])
    pts = np.r_[ground, wall, bush]
    cls = np.r_[np.full(len(ground), 2), np.full(len(wall), 6), np.full(len(bush), 5)]
    rn = np.r_[np.ones(len(ground) + len(wall)), np.tile([1, 2, 3], len(cols))]
    nr = np.r_[np.ones(len(ground) + len(wall)), np.full(len(bush), 3)]
    return pts, cls.astype(np.uint8), rn.astype(np.uint8), nr.astype(np.uint8)


def _write_las(path, pts, cls, rn, nr):
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.zeros(3)
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.classification = cls
    las.return_number = rn
    las.number_of_returns = nr
    las.write(str(path))
    return path


def _voxels(pts) -> set:
    return {tuple(k) for k in np.floor(pts / RES).astype(np.int64).tolist()}


@pytest.fixture
def survey(tmp_path, capsys):
    pts, cls, rn, nr = _scene()
    las = _write_las(tmp_path / "s.las", pts, cls, rn, nr)
    # a map seeing the whole scene from above, and reference grids built by build-reference
    for args in (
        ["build-map", las, "--origin", "2", "2", "3", "-o", tmp_path / "map.npz", "--res", RES],
        ["build-reference", las, "-o", tmp_path / "ground.npz", "--res", RES, "--classes", "2,6"],
        ["build-reference", las, "-o", tmp_path / "all.npz", "--res", RES],
    ):
        code, _, err = run_cli(args, capsys)
        assert code == 0, err
    return tmp_path, (pts, cls, rn, nr)


def _eval(capsys, out, *args):
    code, _, err = run_cli(["eval-metrics", *args, "-o", out, "--no-plots", "--occ-threshold", "0.5"], capsys)
    assert code == 0, err
    cols, _ = read_table_csv(out / "cuboids.csv")
    return cols


def _sum(cols, key):
    return sum(int(v) for v in cols[key])


def test_eval_metrics_filters_a_las_reference(survey, capsys):
    d, (pts, cls, _, _) = survey
    ground = _eval(capsys, d / "g", "--map", d / "map.npz", "--reference", d / "s.las", "--classes", "2,6")
    whole = _eval(capsys, d / "w", "--map", d / "map.npz", "--reference", d / "s.las")
    assert ground["cuboid_id"] == whole["cuboid_id"]
    # hand count: the reference voxels of the ground points alone, of every point
    assert _sum(ground, "n_gt") == len(_voxels(pts[cls != 5])) == 368
    assert _sum(whole, "n_gt") == len(_voxels(pts)) == 380
    # the same as build-reference --classes 2,6 as the reference
    built = _eval(capsys, d / "b", "--map", d / "map.npz", "--reference", d / "ground.npz")
    assert built == ground
    # -- the record says what was kept
    import json

    par = json.loads((d / "g" / "summary.json").read_text())["parameters"]
    assert par["classes"] == [2, 6] and par["returns"] == "all"
    assert "classes" not in json.loads((d / "w" / "summary.json").read_text())["parameters"]


def test_extract_cuboids_filters_a_las_reference(survey, capsys):
    from mapqual.formats.products.cuboid_file import load_cuboids

    d, (pts, cls, _, _) = survey
    out = d / "c.npz"
    args = [
        "extract-cuboids",
        "--map",
        d / "map.npz",
        "--reference",
        d / "s.las",
        "-o",
        out,
        "--classes",
        "2,6",
    ]
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    assert int(load_cuboids(out).gt.sum()) == len(_voxels(pts[cls != 5])) == 368


def test_eval_metrics_filters_a_las_map(survey, capsys):
    d, (pts, _, rn, _) = survey
    first = _eval(capsys, d / "f", "--map", d / "s.las", "--reference", d / "all.npz", "--returns", "first")
    every = _eval(capsys, d / "a", "--map", d / "s.las", "--reference", d / "all.npz")
    # a cloud as the map is voxelised 0/1: n_rec counts its occupied voxels
    assert _sum(first, "n_rec@0.5") == len(_voxels(pts[rn == 1])) == 372
    assert _sum(every, "n_rec@0.5") == len(_voxels(pts)) == 380
    assert _sum(first, "n_gt") == _sum(every, "n_gt") == 380  # the reference is not filtered


def test_eval_metrics_filters_need_a_las_input(survey, capsys):
    d, _ = survey
    code, _, err = run_cli(
        [
            "eval-metrics",
            "--map",
            d / "map.npz",
            "--reference",
            d / "all.npz",
            "-o",
            d / "x",
            "--classes",
            "2",
        ],
        capsys,
    )
    line = error_line(err)
    assert code == 1 and line.startswith("mapqual: error: --classes filters LAS/LAZ points")
    assert "neither the map nor the reference is a LAS/LAZ file" in line and not (d / "x").exists()
    code, _, err = run_cli(
        ["eval-metrics", "--map", d / "map.npz", "--reference", d / "s.las", "-o", d / "x", "--classes", "7"],
        capsys,
    )
    assert code == 1 and "--classes 7 keeps none of the 396 points; the classes present" in error_line(err)


def test_ingest_and_stats_filter_las_files_and_folders(survey, capsys):
    d, (pts, cls, rn, nr) = survey
    folder = d / "tiles"
    folder.mkdir()
    left = pts[:, 0] < 2
    for name, sel in (("a.las", left), ("b.las", ~left)):
        _write_las(folder / name, pts[sel], cls[sel], rn[sel], nr[sel])
    origin = ["--origin", "2", "2", "3"]
    for src in (d / "s.las", folder):
        log = d / f"{src.stem}.mcap"
        code, _, err = run_cli(
            ["ingest", src, "-o", log, *origin, "--classes", "5", "--returns", "last"], capsys
        )
        assert code == 0, err
        got = np.concatenate([s.points for s in open_scan_source(log)])
        want = pts[(cls == 5) & (rn == nr)]  # the bush's last returns: 4 points
        assert len(want) == 4
        np.testing.assert_allclose(np.sort(got, axis=0), np.sort(want, axis=0), atol=1e-3)
    # in the folder, b.las holds no bush: its scan is empty, its points counted as dropped
    code, _, err = run_cli(
        ["ingest", folder, "-o", d / "f2.mcap", *origin, "--classes", "5"], capsys, quiet=False
    )
    assert code == 0, err
    assert "not in --classes" in err and "empty" in err
    # a class no tile holds is still an error
    code, _, err = run_cli(["ingest", folder, "-o", d / "f3.mcap", *origin, "--classes", "9"], capsys)
    assert code == 1 and "--classes 9 keeps none of the" in error_line(err)
    # stats: the cuboids hit (1 m, the default) are those holding a point kept
    for extra, sel in ((["--classes", "5"], cls == 5), ([], np.ones(len(pts), bool))):
        out = d / f"st{int(sel.sum())}" / "stats.npz"
        code, _, err = run_cli(["stats", folder, *origin, "-o", out, "--no-plots", *extra], capsys)
        assert code == 0, err
        cols, _ = read_table(out.with_suffix(".csv"))
        hit = {
            (int(i), int(j), int(k))
            for i, j, k, h in zip(cols["ix"], cols["iy"], cols["iz"], cols["n_hits"])
            if h
        }
        assert hit == {tuple(c) for c in np.floor(pts[sel]).astype(int).tolist()}
