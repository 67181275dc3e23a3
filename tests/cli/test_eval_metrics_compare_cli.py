"""eval-metrics --map A --map B: several maps scored on ONE cuboid set (the reference's
cuboids inside the union of the maps' grids, or the --crop box), one table with a `map`
column, the side-by-side medians; the same through `mapqual.evaluate` given a list."""

import json

import numpy as np
import pytest
from cli_helpers import run_cli

import mapqual
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.base.transforms import make_pose
from mapqual.formats.clouds.reader import write_cloud
from mapqual.formats.products.grid_npz import load_grid_npz
from mapqual.formats.products.study_table import read_table_csv

RES = "0.25"
SKIP = ("map", "cuboid_id", "ix", "iy", "iz", "x", "y", "z", "set")  # identification columns


@pytest.fixture
def scene(tmp_path, capsys):
    """A floor and a wall (0.25 m lattice) as reference; run1/map.npz sees all of it from one
    scan, run2/map.npz a scan of the floor's half x < 0 only (a smaller grid)."""
    g = np.arange(-16, 17) / 4.0
    X, Y = np.meshgrid(g, g)
    floor = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    wall = np.c_[np.full(X.size, 4.0), X.ravel(), (Y.ravel() + 4) / 2]
    pts = np.r_[floor, wall]
    write_cloud(tmp_path / "ref.ply", pts)
    write_cloud(tmp_path / "a.pcd", pts, transform=make_pose([0, 0, 1.0], [0, 0, 0, 1]))
    half = floor[floor[:, 0] < -0.1]
    write_cloud(tmp_path / "b.pcd", half, transform=make_pose([-1.0, 0, 1.0], [0, 0, 0, 1]))
    (tmp_path / "run1").mkdir()
    (tmp_path / "run2").mkdir()
    for args in (
        ["build-reference", tmp_path / "ref.ply", "-o", tmp_path / "ref.npz", "--res", RES],
        ["build-map", tmp_path / "a.pcd", "-o", tmp_path / "run1" / "map.npz", "--res", RES],
        ["build-map", tmp_path / "b.pcd", "-o", tmp_path / "run2" / "map.npz", "--res", RES],
    ):
        code, _, err = run_cli(args, capsys)
        assert code == 0, err
    return tmp_path


def _table(path):
    cols, _ = read_table_csv(path)
    return cols


def _rows(cols, name=None):
    sel = [i for i in range(len(cols["cuboid_id"])) if name is None or cols["map"][i] == name]
    return {k: [v[i] for i in sel] for k, v in cols.items()}


def _by_id(cols):
    return {cid: i for i, cid in enumerate(cols["cuboid_id"])}


def _eval(capsys, out, *args):
    code, _, err = run_cli(["eval-metrics", *args, "-o", out, "--occ-threshold", "0.5"], capsys)
    assert code == 0, err
    return _table(out / "cuboids.csv"), err


def test_two_maps_share_one_cuboid_set(scene, capsys):
    a, b, ref = scene / "run1" / "map.npz", scene / "run2" / "map.npz", scene / "ref.npz"
    both, err = _eval(capsys, scene / "ab", "--map", a, "--map", b, "--reference", ref)
    assert list(both)[0] == "map"
    assert set(both["map"]) == {"run1/map.npz", "run2/map.npz"}  # equal file names: their folders added
    ra, rb = _rows(both, "run1/map.npz"), _rows(both, "run2/map.npz")
    assert ra["cuboid_id"] == rb["cuboid_id"] and ra["set"] == rb["set"] and len(ra["cuboid_id"]) > 20

    # map A's grid holds B's: the union is A's, and A scored alone gets the same cuboids and values
    alone_a, _ = _eval(capsys, scene / "a", "--map", a, "--reference", ref, "--no-plots")
    assert {k: v for k, v in ra.items() if k != "map"} == alone_a

    # B alone: fewer cuboids; on those, the same values as in the comparison
    alone_b, _ = _eval(capsys, scene / "b", "--map", b, "--reference", ref, "--no-plots")
    out = len(ra["cuboid_id"]) - len(alone_b["cuboid_id"])
    assert out > 0
    idx = _by_id(rb)
    for i, cid in enumerate(alone_b["cuboid_id"]):
        for k in alone_b:
            assert rb[k][idx[cid]] == alone_b[k][i], (k, cid)
    # the warning says how many cuboids B's grid does not wholly cover, and that they are kept
    assert f"--map run2/map.npz: {out} of the {len(ra['cuboid_id'])} common cuboids" in err
    assert "kept for it with the voxels outside its grid unknown (p 0.5)" in err
    assert "--map run1/map.npz:" not in err

    # independently: B's grid padded by hand with unknown voxels to A's box, scored alone
    ga, gb = load_grid_npz(a), load_grid_npz(b)
    lo = gb.origin_key - ga.origin_key
    v = np.full(ga.shape, np.nan, np.float32)
    v[lo[0] : lo[0] + gb.shape[0], lo[1] : lo[1] + gb.shape[1], lo[2] : lo[2] + gb.shape[2]] = gb.values
    padded = VoxelGrid(v, gb.res, ga.origin_key, gb.kind, gb.frame_id, dict(gb.metadata))
    res = mapqual.evaluate(padded, str(ref), occ_thresholds=(0.5,))
    assert list(map(str, res.table["cuboid_id"])) == rb["cuboid_id"]
    for k, col in res.table.items():
        if k in SKIP or np.asarray(col).dtype.kind not in "fi":
            continue
        got = np.array([float(x) if x != "" else np.nan for x in rb[k]])
        np.testing.assert_allclose(got, np.asarray(col, np.float64), rtol=1e-6, err_msg=k)

    # summary.json: side-by-side medians over each map's observed U_occ cuboids
    s = json.loads((scene / "ab" / "summary.json").read_text())
    assert s["maps"] == ["run1/map.npz", "run2/map.npz"]
    assert s["outside_map_grid"] == {"run1/map.npz": 0, "run2/map.npz": out}
    for name, rows in (("run1/map.npz", ra), ("run2/map.npz", rb)):
        sel = [
            i for i, (st, ob) in enumerate(zip(rows["set"], rows["observed"])) if st == "occ" and ob == "True"
        ]
        ahd = np.median([float(rows["ahd@0.5"][i]) for i in sel])
        assert s["medians"]["ahd@0.5"][name] == pytest.approx(ahd)
        assert s["counts"][name]["observed_u_occ"] == len(sel)
    assert "comparison.png" in s["files"] and (scene / "ab" / "comparison.png").is_file()
    assert (scene / "ab" / "cuboids_ahd_at_0.5_run2_map.npz.ply").is_file()


def test_show_cuboid_draws_one_of_the_compared_maps(scene, capsys):
    a, b, ref = scene / "run1" / "map.npz", scene / "run2" / "map.npz", scene / "ref.npz"
    _eval(capsys, scene / "ab", "--map", a, "--map", b, "--reference", ref, "--no-plots")
    show = ["show-cuboid", scene / "ab", "--at", "-1.5", "0.5", "0.5", "-o", scene / "c.png"]
    code, _, err = run_cli(show, capsys)
    assert (
        code == 1 and "compares 2 maps (run1/map.npz, run2/map.npz); choose the one to draw with --map" in err
    )
    for given in ("run2/map.npz", b):
        code, _, err = run_cli([*show, "--map", given], capsys)
        assert code == 0, err
        assert (scene / "c.png").is_file()


def test_the_api_and_the_command_agree(scene, capsys):
    a, b, ref = scene / "run1" / "map.npz", scene / "run2" / "map.npz", scene / "ref.npz"
    both, _ = _eval(capsys, scene / "ab", "--map", a, "--map", b, "--reference", ref, "--no-plots")
    warned = []
    cmp = mapqual.evaluate(
        {"A": str(a), "B": str(b)}, str(ref), occ_thresholds=(0.5,), on_warning=warned.append
    )
    assert isinstance(cmp, mapqual.MapComparison) and cmp.names == ["A", "B"]
    t = cmp.table
    assert list(t)[0] == "map" and list(t["map"]).count("B") == len(cmp.cuboids)
    assert list(map(str, t["cuboid_id"])) == both["cuboid_id"]
    np.testing.assert_allclose(
        np.asarray(t["ahd@0.5"], np.float64), [float(x) if x else np.nan for x in both["ahd@0.5"]]
    )
    assert any(w.startswith("--map B: ") and "common cuboids" in w for w in warned)
    assert cmp.medians()["ahd@0.5"]["A"] == cmp.results["A"].medians()["ahd@0.5"]


def test_a_crop_box_fixes_the_set_for_every_map(scene, capsys):
    """With --crop the set is the reference's cuboids inside the box, whatever the maps cover:
    A scored alone with the same box gets the same cuboids where its grid covers them."""
    a, b, ref = scene / "run1" / "map.npz", scene / "run2" / "map.npz", scene / "ref.npz"
    crop = ["--crop", "-2", "-2", "-1", "2", "2", "1"]
    both, err = _eval(capsys, scene / "ab", "--map", a, "--map", b, "--reference", ref, *crop, "--no-plots")
    ra, rb = _rows(both, "run1/map.npz"), _rows(both, "run2/map.npz")
    assert ra["cuboid_id"] == rb["cuboid_id"]
    # every cuboid lies inside the box: 4 x 4 x 2 of them at most
    assert all(-2 <= float(x) and float(x) + 1 <= 2 for x in ra["x"] + ra["y"])
    alone, _ = _eval(capsys, scene / "a", "--map", a, "--reference", ref, *crop, "--no-plots")
    idx = _by_id(ra)
    assert set(alone["cuboid_id"]) <= set(ra["cuboid_id"])
    for i, cid in enumerate(alone["cuboid_id"]):
        assert all(ra[k][idx[cid]] == alone[k][i] for k in alone), cid
    kept = len(ra["cuboid_id"]) - len(alone["cuboid_id"])
    assert (f"--map run1/map.npz: {kept} of" in err) == (kept > 0)


def test_maps_of_different_resolutions_are_refused(scene, capsys):
    code, _, err = run_cli(["build-map", scene / "b.pcd", "-o", scene / "fine.npz", "--res", "0.125"], capsys)
    assert code == 0, err
    code, _, err = run_cli(
        [
            "eval-metrics",
            "--map",
            scene / "run1" / "map.npz",
            "--map",
            scene / "fine.npz",
            "--reference",
            scene / "ref.npz",
            "-o",
            scene / "x",
        ],
        capsys,
    )
    assert code == 1 and "the maps differ in resolution" in err and "fine.npz 0.125 m" in err
    assert not (scene / "x").exists()


def test_map_names_are_made_distinct():
    from mapqual.inputs import map_names

    assert map_names(["a/run1/map.ot", "b/run2/map.ot", "c.ot"]) == ["run1/map.ot", "run2/map.ot", "c.ot"]
    assert map_names(["x/m.npz", "x/m.npz"]) == ["x/m.npz#1", "x/m.npz#2"]
    grid = VoxelGrid(np.zeros((2, 2, 2), np.float32), 0.1, np.full(3, KEY_OFFSET))
    assert map_names([grid, grid]) == ["map1", "map2"]
