"""eval-metrics, extract-cuboids and show-cuboid end to end on generated grids."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial import cKDTree

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual_cli.main import cli, main

RES = 0.1


def read_table(path):
    """cuboids.csv as typed columns (the header row first), and the provenance its sidecar
    cuboids.csv.json records."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    side = json.loads(open(str(path) + ".json").read())
    assert side["format"] == "mapqual-table" and side["columns"] == rows[0]
    assert side["table_rows"] == len(rows) - 1
    cols = {}
    for i, h in enumerate(rows[0]):
        vals = [r[i] for r in rows[1:]]
        if set(vals) <= {"True", "False"}:
            cols[h] = np.array([v == "True" for v in vals])
        else:
            try:
                cols[h] = np.array([float(v) if v else np.nan for v in vals])
            except ValueError:
                cols[h] = np.array(vals)
    return cols, {**side["meta"], "table_rows": side["table_rows"]}


@pytest.fixture
def grids(tmp_path, rng):
    """A 3 x 2 x 2 m reference with a few 'branches' (empty beyond x = 2 m), a map over x in [0.5, 3) m."""
    ref = np.zeros((30, 20, 20), np.float32)
    for _ in range(6):
        p = rng.integers(0, 20, 3)
        for _ in range(25):
            p = np.clip(p + rng.integers(-1, 2, 3), 0, [29, 19, 19])
            ref[tuple(p)] = 1
    ref[20:, :, :] = 0  # x >= 2 m empty (U_empty cuboids)
    mp = np.full((25, 20, 20), np.nan, np.float32)
    sub = ref[5:30]
    seen = rng.random(sub.shape) < 0.8
    mp[seen] = 0.15
    hit = (sub > 0) & (rng.random(sub.shape) < 0.85)
    mp[hit] = 0.95
    mp[:5, :10, :10] = np.nan  # an unknown cuboid
    save_grid_npz(VoxelGrid(ref, RES, np.array([KEY_OFFSET] * 3), kind="binary"), tmp_path / "ref.npz")
    save_grid_npz(
        VoxelGrid(mp, RES, np.array([KEY_OFFSET + 5, KEY_OFFSET, KEY_OFFSET]), kind="probability"),
        tmp_path / "map.npz",
    )
    return tmp_path, ref, mp


def run(args):
    r = CliRunner().invoke(cli, ["-q", *args], catch_exceptions=False)
    return r


def test_eval_metrics_writes_the_result_folder(grids):
    tmp, ref, mp = grids
    out = tmp / "res"
    r = run(
        [
            "eval-metrics",
            "--map",
            str(tmp / "map.npz"),
            "--reference",
            str(tmp / "ref.npz"),
            "-o",
            str(out),
            "--cuboid",
            "0.5",
            "--occ-threshold",
            "0.7",
            "--occ-threshold",
            "0.8",
            "--reg-dist",
            "0.05,0.15",
            "--metrics",
            "cov,ahd,wd,l1",
            "--ply-metric",
            "cov@0.8@0.15",
            "--save-cuboids",
        ]
    )
    assert r.exit_code == 0, r.output
    for f in (
        "cuboids.csv",
        "cuboids.parquet",
        "summary.json",
        "distributions.png",
        "correlation.png",
        "heatmap_ahd_at_0.7.png",
        "cuboids_cov_at_0.8_at_0.15.ply",
        "cuboids.npz",
    ):
        assert (out / f).is_file(), f
    table, meta = read_table(out / "cuboids.csv")
    assert meta["parameters"]["occ_thresholds"] == [0.7, 0.8]
    # intersection x [0.5, 3) y [0, 2) z [0, 2) in 0.5 m cuboids
    assert len(table["ix"]) == 5 * 4 * 4 and sorted(set(table["ix"].astype(int))) == [1, 2, 3, 4, 5]
    assert list(table)[:10] == ["cuboid_id", "ix", "iy", "iz", "x", "y", "z", "set", "observed", "n_gt"]
    assert set(table["set"]) == {"occ", "empty"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["cuboids"] == 80 and summary["inputs"]["map"].endswith("map.npz")
    assert summary["provenance"]["producer"] == "mapqual"
    occ_obs = (table["set"] == "occ") & table["observed"].astype(bool)
    assert (table["wd_occ_iter"][occ_obs] >= 1).all() and (table["wd_occ_iter"][~occ_obs] == 0).all()
    assert summary["counts"]["observed_u_occ_wd_occ_at_iteration_cap"] == int(
        (table["wd_occ_iter"][occ_obs] >= 1000).sum()
    )
    # one U_occ cuboid checked independently with cKDTree on voxel centres
    occ = np.flatnonzero((table["set"] == "occ") & table["observed"].astype(bool) & (table["n_rec@0.8"] > 0))
    i = occ[0]
    x0, y0, z0 = (int(round(table[k][i] / RES)) for k in ("x", "y", "z"))
    g = ref[x0 : x0 + 5, y0 : y0 + 5, z0 : z0 + 5]
    m = np.nan_to_num(mp[x0 - 5 : x0, y0 : y0 + 5, z0 : z0 + 5], nan=0.5)  # map array starts at x = 0.5 m
    G, R = (np.argwhere(g > 0.5) + 0.5) * RES, (np.argwhere(m > 0.8) + 0.5) * RES
    dsp = cKDTree(R).query(G)[0]
    assert table["cov@0.8@0.15"][i] == pytest.approx(np.mean(dsp <= 0.15))
    assert table["ahd@0.8"][i] == pytest.approx(max(dsp.mean(), cKDTree(G).query(R)[0].mean()))
    assert np.isnan(table["l1"][i])
    unknown = (table["ix"] == 1) & (table["iy"] == 0) & (table["iz"] == 0)
    assert not table["observed"][unknown].any()
    ply = (out / "cuboids_cov_at_0.8_at_0.15.ply").read_bytes()
    assert b"comment mapqual {" in ply and b"property uchar red" in ply


def test_extract_then_eval_and_show(grids):
    tmp, _, _ = grids
    c = tmp / "c.npz"
    assert (
        run(
            [
                "extract-cuboids",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(tmp / "ref.npz"),
                "--cuboid",
                "0.5",
                "-o",
                str(c),
            ]
        ).exit_code
        == 0
    )
    with np.load(c) as z:
        assert z["gt"].shape == (80, 5, 5, 5) and z["rec"].dtype == np.float32
    refonly = tmp / "refonly.npz"
    assert (
        run(
            ["extract-cuboids", "--reference", str(tmp / "ref.npz"), "--cuboid", "0.5", "-o", str(refonly)]
        ).exit_code
        == 0
    )
    with np.load(refonly) as z:
        assert (
            "rec" not in z.files
            and z["occ"].all()
            and len(z["gt"]) == int(z["gt"].reshape(len(z["gt"]), -1).max(1).sum())
        )
    out = tmp / "res2"
    assert run(["eval-metrics", "--reference", str(c), "-o", str(out), "--no-plots"]).exit_code == 0
    a = read_table(out / "cuboids.csv")[0]
    assert not (out / "cuboids.npz").exists()  # only with --save-cuboids
    assert "cuboids.npz" not in json.loads((out / "summary.json").read_text())["files"]
    out3 = tmp / "res3"  # reference-only cuboids + the map
    assert (
        run(
            [
                "eval-metrics",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(refonly),
                "-o",
                str(out3),
                "--no-plots",
            ]
        ).exit_code
        == 0
    )
    b = read_table(out3 / "cuboids.csv")[0]
    rows = {tuple(v): i for i, v in enumerate(zip(a["ix"], a["iy"], a["iz"]))}
    # as with the grids: only the cuboids wholly inside the map's x range [0.5, 3) m, i.e. the
    # U_occ ones of `a`
    assert (b["ix"] >= 1).all() and sorted(zip(b["ix"], b["iy"], b["iz"])) == sorted(
        t for t, s_ in zip(zip(a["ix"], a["iy"], a["iz"]), a["set"]) if s_ == "occ"
    )
    j = [rows[t] for t in zip(b["ix"], b["iy"], b["iz"])]
    for col in ("ahd@0.8", "wd_occ", "observed", "n_gt", "n_rec@0.8"):
        np.testing.assert_allclose(b[col].astype(float), a[col][j].astype(float))
    png = tmp / "cub.png"
    r = run(
        [
            "show-cuboid",
            str(tmp / "res2"),
            "--at",
            "1.2",
            "0.3",
            "0.7",
            "-o",
            str(png),
            "--map",
            str(tmp / "map.npz"),
            "--reference",
            str(tmp / "ref.npz"),
        ]
    )
    assert r.exit_code == 0, r.output
    assert png.stat().st_size > 1000
    png2 = tmp / "cub2.png"
    assert run(["show-cuboid", str(c), "--at", "1.2", "0.3", "0.7", "-o", str(png2)]).exit_code == 0


def test_show_cuboid_uses_the_recorded_inputs(grids):
    tmp, _, _ = grids
    out = tmp / "res"
    assert (
        run(
            [
                "eval-metrics",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(tmp / "ref.npz"),
                "-o",
                str(out),
                "--cuboid",
                "0.5",
                "--no-plots",
                "--metrics",
                "ahd,l1",
            ]
        ).exit_code
        == 0
    )
    assert (
        run(["show-cuboid", str(out), "--at", "0.7", "0.2", "0.2", "-o", str(tmp / "s.png")]).exit_code == 0
    )
    assert (tmp / "s.png").is_file()


def test_show_cuboid_rebuilds_with_the_recorded_options_and_checks_its_inputs(grids, capsys):
    import re

    from cli_helpers import run_cli

    tmp, _, _ = grids
    pts = [(1.05 + 0.1 * i, 0.55 + 0.1 * j, 0.55) for i in range(5) for j in range(5)]
    pts += [(x + 0.01, y, z) for k, (x, y, z) in enumerate(pts) if k % 2 == 0]  # 13 voxels hold two points
    pts += [(1.01, 0.51, 0.51), (1.49, 0.99, 0.99)]  # the cloud spans one whole 0.5 m cuboid
    cloud = tmp / "tls.xyz"
    cloud.write_text("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts))
    out = tmp / "res_cloud"
    assert (
        run(
            [
                "eval-metrics",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(cloud),
                "--min-points",
                "2",
                "--cuboid",
                "0.5",
                "--metrics",
                "cov",
                "--no-plots",
                "-o",
                str(out),
            ]
        ).exit_code
        == 0
    )
    table, _ = read_table(out / "cuboids.csv")
    assert list(table["n_gt"]) == [13]
    code, _, err = run_cli(
        ["show-cuboid", out, "--at", "1.2", "0.7", "0.6", "-o", tmp / "c.png"], capsys, quiet=False
    )
    assert code == 0, err
    assert re.search(r"n_gt\s*\S\s*13\b", err), (
        err
    )  # --min-points 2 as recorded, not the default 1 (27); rich on stderr
    line = error_line(
        capsys, ["show-cuboid", str(out), "--at", "2.2", "0.7", "0.6", "-o", str(tmp / "c2.png")]
    )
    assert "--at 2.2 0.7 0.6: no cuboid of" in line and "its 1 cuboids span" in line
    with cloud.open("a") as fh:  # the reference changed since
        fh.write("1.3 0.8 0.8\n")
    line = error_line(
        capsys, ["show-cuboid", str(out), "--at", "1.2", "0.7", "0.6", "-o", str(tmp / "c3.png")]
    )
    assert "tls.xyz: the reference of" in line and "changed since eval-metrics ran" in line
    assert not (tmp / "c2.png").exists() and not (tmp / "c3.png").exists()
    assert (
        run(
            [
                "show-cuboid",
                str(out),
                "--at",
                "1.2",
                "0.7",
                "0.6",
                "--reference",
                str(cloud),
                "-o",
                str(tmp / "c4.png"),
            ]
        ).exit_code
        == 0
    )  # given explicitly: drawn with it
    cloud.rename(tmp / "moved.xyz")
    line = error_line(
        capsys, ["show-cuboid", str(out), "--at", "1.2", "0.7", "0.6", "-o", str(tmp / "c5.png")]
    )
    assert "tls.xyz: the reference of" in line and "no longer exists" in line


def error_line(capsys, args):
    with pytest.raises(SystemExit) as e:
        main(args)
    assert e.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    return err[0]


def test_bad_inputs_give_one_line(grids, capsys):
    tmp, ref, _ = grids
    coarse = tmp / "coarse.npz"
    save_grid_npz(VoxelGrid(ref[::2, ::2, ::2], 0.2, np.array([KEY_OFFSET] * 3), kind="binary"), coarse)
    far = tmp / "far.npz"
    save_grid_npz(
        VoxelGrid(ref, RES, np.array([KEY_OFFSET + 28, KEY_OFFSET, KEY_OFFSET]), kind="binary"), far
    )
    base = ["eval-metrics", "--map", str(tmp / "map.npz"), "-o", str(tmp / "bad")]
    assert "resolutions differ" in error_line(capsys, [*base, "--reference", str(coarse)])
    assert "less than one whole" in error_line(capsys, [*base, "--reference", str(far)])
    assert "not a whole number of voxels" in error_line(
        capsys, [*base, "--reference", str(tmp / "ref.npz"), "--cuboid", "0.25"]
    )
    assert "unknown metric" in error_line(
        capsys, [*base, "--reference", str(tmp / "ref.npz"), "--metrics", "cov,foo"]
    )
    assert "file not found" in error_line(capsys, [*base, "--reference", str(tmp / "nope.npz")])
    (tmp / "broken.npz").write_bytes(b"PK\x03\x04 not really")
    assert "corrupt or truncated" in error_line(capsys, [*base, "--reference", str(tmp / "broken.npz")])
    assert not (tmp / "bad").exists()
    wrong = np.nan_to_num(ref.copy()) * 255.0  # a 0/255 image saved as a probability grid
    save_grid_npz(VoxelGrid(wrong, RES, np.array([KEY_OFFSET] * 3), kind="probability"), tmp / "wrong.npz")
    line = error_line(capsys, [*base, "--reference", str(tmp / "wrong.npz")])
    assert "wrong.npz" in line and "outside [0, 1]" in line
    assert not (tmp / "bad").exists()
    assert "--ply-metric" in error_line(
        capsys, [*base, "--reference", str(tmp / "ref.npz"), "--cuboid", "0.5", "--ply-metric", "nope"]
    )
    assert not (tmp / "bad").exists()


def test_show_cuboid_of_a_result_built_from_a_cuboids_file(grids):
    tmp, _, _ = grids
    c = tmp / "c.npz"
    assert (
        run(
            [
                "extract-cuboids",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(tmp / "ref.npz"),
                "--cuboid",
                "0.5",
                "-o",
                str(c),
            ]
        ).exit_code
        == 0
    )
    out = tmp / "r"
    assert (
        run(
            ["eval-metrics", "--reference", str(c), "-o", str(out), "--no-plots", "--metrics", "ahd"]
        ).exit_code
        == 0
    )
    r = run(["show-cuboid", str(out), "--at", "1.2", "0.3", "0.7", "-o", str(tmp / "x.png")])
    assert r.exit_code == 0, r.output
    assert (tmp / "x.png").is_file()


def test_mesh_reference_is_voxelised_on_the_fly(grids):
    """An OBJ box face at x = 1.25 m: the reference voxels on it are occupied, the ones inside empty."""
    tmp, _, _ = grids
    lo, hi = (1.25, 0.25, 0.25), (1.75, 1.55, 1.45)
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    faces = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    obj = tmp / "box.obj"
    obj.write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in corners)
        + "".join("f " + " ".join(map(str, f)) + "\n" for f in faces)
    )
    c = tmp / "box_cuboids.npz"
    r = run(
        [
            "extract-cuboids",
            "--map",
            str(tmp / "map.npz"),
            "--reference",
            str(obj),
            "--cuboid",
            "0.5",
            "-o",
            str(c),
        ]
    )
    assert r.exit_code == 0, r.output
    from mapqual.formats.products.cuboid_file import load_cuboids

    cs = load_cuboids(c)
    face = cs.gt[cs.find((1.3, 0.8, 0.8))]  # cuboid [1.0, 1.5) x [0.5, 1.0) x [0.5, 1.0)
    assert face[2].all()  # voxel layer x in [1.2, 1.3): the face x = 1.25
    assert not face[3:].any() and not face[:2].any()


def test_an_on_the_fly_reference_off_the_map_names_the_map_box(grids, capsys):
    tmp, _, _ = grids
    xyz = tmp / "tls_mm.xyz"  # a cloud in millimetres: nowhere near the map's 3 m box
    xyz.write_text("".join(f"{1000.0 * x} {1000.0 * y} 2500.0\n" for x in (10, 11) for y in (10, 11)))
    line = error_line(
        capsys,
        ["eval-metrics", "--map", str(tmp / "map.npz"), "--reference", str(xyz), "-o", str(tmp / "bad")],
    )
    assert "tls_mm.xyz" in line and "nothing of it lies in the map's box" in line and "units" in line
    assert "--crop" not in line and not (tmp / "bad").exists()


def test_an_octomap_with_bytes_after_its_tree_is_named_in_a_warning(grids, capsys):
    from cli_helpers import run_cli

    from mapqual.formats.octomap.tree_files import write_ot
    from mapqual.formats.products.grid_npz import load_grid_npz

    tmp, _, _ = grids
    ot = tmp / "map.ot"
    write_ot(ot, load_grid_npz(tmp / "map.npz"))
    args = [
        "eval-metrics",
        "--map",
        ot,
        "--reference",
        tmp / "ref.npz",
        "--cuboid",
        "0.5",
        "--metrics",
        "cov",
        "--no-plots",
    ]
    code, _, err = run_cli([*args, "-o", tmp / "r1"], capsys)
    assert code == 0 and "bytes after the OctoMap tree" not in err
    with ot.open("ab") as fh:
        fh.write(b"garbage!")
    code, _, err = run_cli([*args, "-o", tmp / "r2"], capsys)
    assert code == 0 and "map.ot: 8 bytes after the OctoMap tree ignored" in err
    # the same table (the provenance, which differs, is in the sidecar)
    assert (tmp / "r1" / "cuboids.csv").read_text() == (tmp / "r2" / "cuboids.csv").read_text()


def test_a_reference_in_millimetres_is_named_in_a_warning(grids, capsys):
    from cli_helpers import run_cli

    tmp, _, _ = grids
    # a ground quad and a 0.5 m box, written in millimetres: only the ground (z = 0) meets the map's box
    quad = [(0, 0, 0.0), (3000, 0, 0.0), (3000, 2000, 0.0), (0, 2000, 0.0)]
    box = [(x, y, z) for x in (1250, 1750) for y in (250, 1550) for z in (250, 1450)]
    faces = [(1, 2, 3), (1, 3, 4)] + [
        tuple(4 + i for i in f) for f in ((1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6))
    ]
    obj = tmp / "scan_mm.obj"
    obj.write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in quad + box)
        + "".join(f"f {a} {b} {c}\n" for a, b, c in faces)
    )
    code, _, err = run_cli(
        [
            "eval-metrics",
            "--map",
            tmp / "map.npz",
            "--reference",
            obj,
            "--cuboid",
            "0.5",
            "--metrics",
            "cov",
            "--no-plots",
            "-o",
            tmp / "mm",
        ],
        capsys,
    )
    assert code == 0, err
    assert "scan_mm.obj spans 3000 m, the map 2.5 m (1.2e+03x): different units" in err
    code, _, err = run_cli(
        [
            "eval-metrics",
            "--map",
            tmp / "map.npz",
            "--reference",
            tmp / "ref.npz",
            "--cuboid",
            "0.5",
            "--metrics",
            "cov",
            "--no-plots",
            "-o",
            tmp / "m",
        ],
        capsys,
    )
    assert code == 0 and "different units" not in err


def test_cuboids_files_and_tiling_options_give_one_line(grids, capsys):
    tmp, ref, mp = grids
    base = [
        "eval-metrics",
        "--map",
        str(tmp / "map.npz"),
        "--reference",
        str(tmp / "ref.npz"),
        "-o",
        str(tmp / "bad"),
    ]
    assert "must lie in (0, 1); got [0.0]" in error_line(
        capsys, [*base, "--occ-threshold", "0"]
    )  # free would count
    for z in ("nan", "inf", "1e9"):
        line = error_line(capsys, [*base, "--z-offset", z])
        assert line.startswith("mapqual: error: --z-offset") and ("finite" in line or "beyond" in line), line
        assert error_line(
            capsys,
            [
                "extract-cuboids",
                "--reference",
                str(tmp / "ref.npz"),
                "--z-offset",
                z,
                "-o",
                str(tmp / "z.npz"),
            ],
        ).startswith("mapqual: error: --z-offset")
    refonly = tmp / "refonly.npz"
    assert (
        run(
            ["extract-cuboids", "--reference", str(tmp / "ref.npz"), "--cuboid", "0.5", "-o", str(refonly)]
        ).exit_code
        == 0
    )
    line = error_line(capsys, ["extract-cuboids", "--reference", str(refonly), "-o", str(tmp / "again.npz")])
    assert "already a cuboids file" in line and not (tmp / "again.npz").exists()
    line = error_line(
        capsys,
        [
            "extract-cuboids",
            "--reference",
            str(tmp / "ref.npz"),
            "--cuboid",
            "0.5",
            "--crop",
            "2",
            "0",
            "0",
            "3",
            "2",
            "2",
            "-o",
            str(tmp / "none.npz"),
        ],
    )
    assert "no U_occ cuboid" in line and not (tmp / "none.npz").exists()  # x >= 2 m is empty
    with_file = [
        "eval-metrics",
        "--map",
        str(tmp / "map.npz"),
        "--reference",
        str(refonly),
        "-o",
        str(tmp / "bad"),
    ]
    line = error_line(capsys, [*with_file, "--cuboid", "1.0", "--crop", "0", "0", "0", "2", "2", "2"])
    assert "keeps its own tiling (cuboid 0.5 m" in line and "--cuboid 1, --crop cannot apply" in line
    assert run([*with_file, "--cuboid", "0.5", "--no-plots"]).exit_code == 0  # agreeing: fine
    far = tmp / "far_map.npz"
    save_grid_npz(
        VoxelGrid(mp, RES, np.array([KEY_OFFSET + 3000, KEY_OFFSET, KEY_OFFSET]), kind="probability"), far
    )
    line = error_line(
        capsys, ["eval-metrics", "--map", str(far), "--reference", str(refonly), "-o", str(tmp / "bad2")]
    )
    assert "far_map.npz" in line and "covers none of the" in line and not (tmp / "bad2").exists()
    # swapped arguments: the map as reference is named in a warning; a "binary" grid of
    # probabilities is refused
    from cli_helpers import run_cli

    code, _, err = run_cli(
        [
            "eval-metrics",
            "--map",
            tmp / "map.npz",
            "--reference",
            tmp / "map.npz",
            "--cuboid",
            "0.5",
            "--metrics",
            "cov",
            "--no-plots",
            "-o",
            tmp / "swapped",
        ],
        capsys,
    )
    assert code == 0 and "is an occupancy map (kind 'probability')" in err and "swapped?" in err
    save_grid_npz(
        VoxelGrid(
            np.where(ref > 0, 1.0, 0.3).astype(np.float32), RES, np.array([KEY_OFFSET] * 3), kind="binary"
        ),
        tmp / "notbinary.npz",
    )
    line = error_line(capsys, [*base[:4], str(tmp / "notbinary.npz"), *base[5:]])
    assert "notbinary.npz" in line and "neither 0 nor 1 in a binary grid (first 0.3" in line
    # a resolution stored as float32 is the same resolution
    save_grid_npz(
        VoxelGrid(ref, float(np.float32(RES)), np.array([KEY_OFFSET] * 3), kind="binary"), tmp / "ref32.npz"
    )
    assert (
        run(
            [
                "eval-metrics",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(tmp / "ref32.npz"),
                "--cuboid",
                "0.5",
                "--metrics",
                "cov",
                "--no-plots",
                "-o",
                str(tmp / "r32"),
            ]
        ).exit_code
        == 0
    )


def test_an_output_folder_holding_other_files_is_never_replaced(grids, capsys):
    """-o into a folder with the user's files: refused before any work, nothing lost; a
    previous result folder of mapqual is replaced (rerun), unless files were added to it."""
    tmp, _, _ = grids
    out = tmp / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("precious")
    base = [
        "eval-metrics",
        "--map",
        str(tmp / "map.npz"),
        "--reference",
        str(tmp / "ref.npz"),
        "--cuboid",
        "0.5",
        "--metrics",
        "cov",
        "--no-plots",
    ]
    line = error_line(capsys, [*base, "-o", str(out)])
    assert "mine" in line and "not a mapqual result folder" in line
    assert (out / "notes.txt").read_text() == "precious" and (out / "sub").is_dir()
    size = (tmp / "map.npz").stat().st_size
    r = CliRunner().invoke(cli, ["-q", *base, "-o", str(tmp / "map.npz")])  # a file: click refuses it
    assert r.exit_code == 2 and "is a file" in r.output and (tmp / "map.npz").stat().st_size == size
    res = tmp / "res"
    assert run([*base, "-o", str(res)]).exit_code == 0
    first = (res / "summary.json").read_text()
    assert run([*base, "-o", str(res)]).exit_code == 0  # a rerun replaces its own result
    assert (res / "summary.json").exists() and json.loads(first)["counts"] == json.loads(
        (res / "summary.json").read_text()
    )["counts"]
    (res / "my_plot.png").write_bytes(b"mine")
    line = error_line(capsys, [*base, "-o", str(res)])
    assert "my_plot.png" in line and "did not write" in line and (res / "my_plot.png").read_bytes() == b"mine"
    assert sorted(p.name for p in tmp.iterdir() if p.name.startswith(".")) == []  # no temporaries left
    # another command's result folder, holding the very map evaluated: refused, nothing lost
    import shutil

    from mapqual.formats.files.atomic import atomic_dir

    run_dir = tmp / "explore_run"
    with atomic_dir(run_dir, command="explore") as d:
        shutil.copy(tmp / "map.npz", d / "map.npz")
        (d / "run.mcap").write_bytes(b"the bag")
    inside = [*base[:2], str(run_dir / "map.npz"), *base[3:]]
    line = error_line(capsys, [*inside, "-o", str(run_dir)])
    assert "map.npz: an input of this run lies inside the output folder" in line
    line = error_line(capsys, [*base, "-o", str(run_dir)])
    assert "holds a result of `mapqual explore`, not of eval-metrics" in line
    assert (run_dir / "run.mcap").read_bytes() == b"the bag" and (run_dir / "map.npz").stat().st_size == size


def test_show_cuboid_refuses_bad_parameters_before_drawing(grids, capsys):
    tmp, _, _ = grids
    out = tmp / "res"
    assert (
        run(
            [
                "eval-metrics",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(tmp / "ref.npz"),
                "-o",
                str(out),
                "--cuboid",
                "0.5",
                "--no-plots",
                "--metrics",
                "ahd",
            ]
        ).exit_code
        == 0
    )
    base = ["show-cuboid", str(out), "--at", "0.7", "0.2", "0.2"]
    assert "--occ-threshold: occupancy thresholds must lie in" in error_line(
        capsys, [*base, "--occ-threshold", "1.5", "-o", str(tmp / "s.png")]
    )
    assert "must be finite" in error_line(
        capsys, ["show-cuboid", str(out), "--at", "nan", "0", "0", "-o", str(tmp / "s.png")]
    )
    assert "unsupported picture suffix '.txt'" in error_line(capsys, [*base, "-o", str(tmp / "s.txt")])
    (tmp / "plain").write_text("x")
    assert "cannot make its folder" in error_line(capsys, [*base, "-o", str(tmp / "plain" / "s.png")])
    assert not (tmp / "s.png").exists() and not (tmp / "s.txt").exists()


def test_show_cuboid_with_a_damaged_summary_names_it(grids, capsys):
    tmp, _, _ = grids
    out = tmp / "res"
    assert (
        run(
            [
                "eval-metrics",
                "--map",
                str(tmp / "map.npz"),
                "--reference",
                str(tmp / "ref.npz"),
                "-o",
                str(out),
                "--cuboid",
                "0.5",
                "--no-plots",
                "--metrics",
                "ahd",
            ]
        ).exit_code
        == 0
    )
    (out / "summary.json").write_text("garbage")
    line = error_line(
        capsys, ["show-cuboid", str(out), "--at", "0.7", "0.2", "0.2", "-o", str(tmp / "s.png")]
    )
    assert "summary.json: not valid JSON" in line
    (out / "summary.json").write_text('{"parameters": {"cuboid": "big"}}')
    line = error_line(
        capsys, ["show-cuboid", str(out), "--at", "0.7", "0.2", "0.2", "-o", str(tmp / "s.png")]
    )
    assert "summary.json" in line and "numeric cuboid" in line


def test_frames_that_differ_are_named_in_a_warning(grids, capsys):
    tmp, _, mp = grids
    save_grid_npz(
        VoxelGrid(
            mp, RES, np.array([KEY_OFFSET + 5, KEY_OFFSET, KEY_OFFSET]), kind="probability", frame_id="odom"
        ),
        tmp / "odom.npz",
    )
    main_args = [
        "-q",
        "eval-metrics",
        "--map",
        str(tmp / "odom.npz"),
        "--reference",
        str(tmp / "ref.npz"),
        "--cuboid",
        "0.5",
        "--metrics",
        "cov",
        "--no-plots",
        "-o",
        str(tmp / "o"),
    ]
    with pytest.raises(SystemExit) as e:
        main(main_args)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 0 and err == [
        f"mapqual: warning: --map {tmp / 'odom.npz'} is in frame 'odom', --reference "
        f"{tmp / 'ref.npz'} in 'map'; compared as if they were the same frame"
    ]
