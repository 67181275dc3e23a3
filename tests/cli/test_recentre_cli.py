"""``--recentre`` on geo-referenced surveys (formats/clouds/georef.py): a LAZ reference in UTM, PCD
scans and a bag in the same UTM coordinates, the stored shift reused, mismatches refused.

Every coordinate is a multiple of 1/64 m, so a survey and the same survey shifted by hand by whole
metres hold exactly the same numbers after the shift: the recentred results must equal the
results of the hand-shifted files bit for bit (an independent check of the whole chain)."""

from __future__ import annotations

import json
import struct

import laspy
import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.formats.clouds.georef import read_stored_georef
from mapqual.formats.octomap.tree_files import read_octree
from mapqual.formats.products.grid_npz import load_grid_npz
from mapqual.formats.recordings.bag_writer import BagWriter
from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2

Q = 1 / 64  # coordinate lattice (exact in binary)
UTM = np.array([551152.0, 5800300.0, 230.0])  # the scene's corner (x ≈ 551 152 m, y ≈ 5.8e6 m)
OFFSET = np.array([551000.0, 5800000.0, 200.0])  # the LAZ header's offset
SHIFT = np.array([551000.0, 5800000.0, 0.0])  # what auto subtracts: the offset on x, y (z ≈ 230 m stays)
WKT_UTM33N = (
    'PROJCS["WGS 84 / UTM zone 33N",GEOGCS["WGS 84",AUTHORITY["EPSG","4326"]],AUTHORITY["EPSG","32633"]]'
)
WKT_UTM32N = (
    'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",AUTHORITY["EPSG","4326"]],AUTHORITY["EPSG","32632"]]'
)


def scene(rng, n: int, corner) -> np.ndarray:
    """Ground (20 x 20 m at the corner's z) and a wall 8 m along x, 3 m high: points on the lattice."""
    cx, cy, cz = corner
    ground = np.c_[cx + rng.integers(0, 20 * 64, n) * Q, cy + rng.integers(0, 20 * 64, n) * Q, np.full(n, cz)]
    wall = np.c_[
        np.full(n, cx + 8.0), cy + rng.integers(0, 20 * 64, n) * Q, cz + rng.integers(0, 3 * 64, n) * Q
    ]
    return np.vstack([ground, wall])


def write_laz(path, points, offset, wkt=WKT_UTM33N):
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([Q, Q, Q])
    header.offsets = np.asarray(offset, dtype=np.float64)
    if wkt:
        header.vlrs.append(laspy.VLR("LASF_Projection", 2112, "OGC WKT", wkt.encode() + b"\0"))
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.write(str(path))
    return path


def write_pcd(path, points, viewpoint):
    """An ASCII float64 PCD written by hand (repr keeps every digit), VIEWPOINT = the sensor."""
    head = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT {' '.join(repr(float(v)) for v in viewpoint)} 1 0 0 0\n"
        f"POINTS {len(points)}\nDATA ascii\n"
    )
    rows = "".join(" ".join(repr(float(v)) for v in p) + "\n" for p in points)
    path.write_text(head + rows)
    return path


def survey(folder, corner, offset, wkt=WKT_UTM33N):
    """The reference LAZ and a folder of two PCD scans of the same scene, at ``corner``."""
    rng = np.random.default_rng(7)
    folder.mkdir()
    laz = write_laz(folder / "survey.laz", scene(rng, 6000, corner), offset, wkt)
    scans = folder / "scans"
    scans.mkdir()
    for i, (dx, dy) in enumerate([(3.5, 5.5), (4.5, 14.5)]):
        origin = np.asarray(corner) + [dx, dy, 1.5]
        pts = scene(rng, 1500, corner)
        pts = pts[np.linalg.norm(pts[:, :2] - origin[:2], axis=1) < 9.0]
        write_pcd(scans / f"{i}.pcd", pts, origin)
    return laz, scans


def ok(args, capsys):
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    return err


def table(folder):
    return (folder / "cuboids.csv").read_text()


@pytest.fixture
def utm(tmp_path):
    return survey(tmp_path / "utm", UTM, OFFSET)


def test_a_laz_reference_in_utm_stores_its_las_offset_and_crs(utm, tmp_path, capsys):
    laz, _ = utm
    for name in ("ref.npz", "ref.ot"):
        ok(["build-reference", laz, "-o", tmp_path / name, "--res", 0.1], capsys)
        geo = read_stored_georef(tmp_path / name)
        assert geo["shift"] == SHIFT.tolist()  # z (230 m) is within the limit: not shifted
        assert geo["crs"]["epsg"] == 32633 and "LAS offset" in geo["how"]
    grid = load_grid_npz(tmp_path / "ref.npz")
    assert np.allclose(grid.bbox_min, UTM - SHIFT, atol=0.1)  # 152, 300, 230: the shifted scene
    tree = read_octree(tmp_path / "ref.ot")
    assert tree.bbox_min.tolist() == grid.bbox_min.tolist()
    for name in ("ref.npz", "ref.ot"):  # info shows the shift
        code, out, err = run_cli(["info", tmp_path / name], capsys, quiet=False)
        assert code == 0 and "recentred_by" in out and "551000, 5800000, 0" in out, out + err


def test_scans_of_the_survey_reuse_the_reference_shift_and_score_as_hand_shifted_files(utm, tmp_path, capsys):
    laz, scans = utm
    ref, mp, out = tmp_path / "ref.npz", tmp_path / "map.ot", tmp_path / "eval"
    ok(["build-reference", laz, "-o", ref, "--res", 0.1], capsys)
    ok(["build-map", scans, "-o", mp, "--res", 0.1, "--recentre", ref], capsys)
    assert read_stored_georef(mp)["shift"] == SHIFT.tolist()
    ok(
        ["eval-metrics", "--map", mp, "--reference", ref, "-o", out, "--no-plots", "--occ-threshold", 0.5],
        capsys,
    )
    meta = json.loads((out / "cuboids.csv.json").read_text())["meta"]
    assert meta["georef"]["shift"] == SHIFT.tolist() and meta["georef"]["crs"]["epsg"] == 32633
    # the same survey shifted by hand (the same numbers minus SHIFT), read as stored
    laz0, scans0 = survey(tmp_path / "local", UTM - SHIFT, OFFSET - SHIFT)
    ref0, mp0, out0 = tmp_path / "ref0.npz", tmp_path / "map0.ot", tmp_path / "eval0"
    ok(["build-reference", laz0, "-o", ref0, "--res", 0.1, "--recentre", "none"], capsys)
    ok(["build-map", scans0, "-o", mp0, "--res", 0.1, "--recentre", "none"], capsys)
    ok(
        ["eval-metrics", "--map", mp0, "--reference", ref0, "-o", out0, "--no-plots", "--occ-threshold", 0.5],
        capsys,
    )
    a, b = load_grid_npz(ref), load_grid_npz(ref0)
    assert np.array_equal(a.origin_key, b.origin_key) and np.array_equal(a.values, b.values)
    m, m0 = read_octree(mp), read_octree(mp0)
    assert np.array_equal(m.origin_key, m0.origin_key) and np.array_equal(m.values, m0.values, equal_nan=True)
    assert table(out) == table(out0) and table(out).count("\n") > 100


def test_different_shifts_are_refused_naming_both_files_and_recentre(utm, tmp_path, capsys):
    laz, scans = utm
    ref, mp = tmp_path / "ref.npz", tmp_path / "map.ot"
    ok(["build-reference", laz, "-o", ref, "--res", 0.1], capsys)
    ok(["build-map", scans, "-o", mp, "--res", 0.1], capsys)  # auto alone: its own box minimum
    own = read_stored_georef(mp)["shift"]
    assert own == [551152.0, 5800300.0, 0.0] and "bounding-box minimum" in read_stored_georef(mp)["how"]
    code, _, err = run_cli(["eval-metrics", "--map", mp, "--reference", ref, "-o", tmp_path / "e"], capsys)
    line = error_line(err)
    assert code == 1 and str(mp) in line and str(ref) in line and f"--recentre {ref}" in line
    assert not (tmp_path / "e").exists()
    # --recentre REF moves the map into the reference's frame by whole voxels: it then scores
    ok(
        [
            "eval-metrics",
            "--map",
            mp,
            "--reference",
            ref,
            "-o",
            tmp_path / "e",
            "--no-plots",
            "--recentre",
            ref,
        ],
        capsys,
    )
    moved = json.loads((tmp_path / "e" / "cuboids.csv.json").read_text())["meta"]["georef"]
    assert moved["shift"] == SHIFT.tolist()


def test_a_cloud_map_takes_the_reference_shift_and_a_crs_mismatch_is_refused(utm, tmp_path, capsys):
    laz, _ = utm
    ref = tmp_path / "ref.npz"
    ok(["build-reference", laz, "-o", ref, "--res", 0.1], capsys)
    out = tmp_path / "self"
    ok(["eval-metrics", "--map", laz, "--reference", ref, "-o", out, "--no-plots"], capsys)
    rows = table(out).splitlines()[1:]
    occ = [r for r in rows if ",occ," in r]
    assert occ and all(",True," in r for r in occ)  # the cloud lands on the reference's own voxels
    other = write_laz(tmp_path / "zone32.laz", scene(np.random.default_rng(3), 500, UTM), OFFSET, WKT_UTM32N)
    code, _, err = run_cli(["eval-metrics", "--map", other, "--reference", ref, "-o", tmp_path / "x"], capsys)
    line = error_line(err)
    assert code == 1 and "EPSG:32632" in line and "EPSG:32633" in line and "--recentre" in line


def test_bag_poses_in_utm_are_shifted_with_their_clouds(tmp_path, capsys):
    """map -> lidar TF in UTM: --recentre 'X Y Z' equals the bag whose TF was shifted by hand;
    a scan log ingested with the shift carries it, and build-map from it keeps it."""
    s, epoch = 1_000_000_000, 1_700_000_000_000_000_000
    g = np.arange(-3.0, 3.01, 0.5)
    a, b = (v.ravel() for v in np.meshgrid(g, g, indexing="ij"))
    pts = np.concatenate([np.c_[np.full_like(a, 4.0), a, b / 2], np.c_[a, b, np.full_like(a, -1.25)]]).astype(
        np.float32
    )

    def bag(path, corner):
        with BagWriter(path) as w:
            for k in range(5):
                t = epoch + k * s // 10
                w.write_tf(
                    t,
                    [("map", "lidar", [corner[0] + 0.5 * k, corner[1] + 0.25 * k, corner[2]], [0, 0, 0, 1])],
                )
                if k < 4:
                    w.write("/points", t + s // 20, encode_pointcloud2(pts, "lidar", t + s // 20))
        return path

    shift = "551000 5800000 0"
    utm_bag, local_bag = bag(tmp_path / "utm.mcap", UTM), bag(tmp_path / "local.mcap", UTM - SHIFT)
    args = ["--res", 0.25, "--max-range", 10]
    ok(["build-map", utm_bag, "-o", tmp_path / "u.ot", *args, "--recentre", shift], capsys)
    ok(["build-map", local_bag, "-o", tmp_path / "l.ot", *args, "--recentre", "none"], capsys)
    u, loc = read_octree(tmp_path / "u.ot"), read_octree(tmp_path / "l.ot")
    assert np.array_equal(u.origin_key, loc.origin_key) and np.array_equal(
        u.values, loc.values, equal_nan=True
    )
    assert read_stored_georef(tmp_path / "u.ot")["shift"] == SHIFT.tolist()
    ok(["ingest", utm_bag, "-o", tmp_path / "log.mcap", "--recentre", shift], capsys)
    assert read_stored_georef(tmp_path / "log.mcap")["shift"] == SHIFT.tolist()
    ok(["build-map", tmp_path / "log.mcap", "-o", tmp_path / "g.ot", *args], capsys)  # auto keeps the log's
    assert read_stored_georef(tmp_path / "g.ot")["shift"] == SHIFT.tolist()
    again = read_octree(tmp_path / "g.ot")
    assert np.array_equal(again.origin_key, loc.origin_key) and np.array_equal(
        again.values, loc.values, equal_nan=True
    )


def test_recentre_none_on_utm_names_recentre_in_the_key_range_error(utm, tmp_path, capsys):
    laz, scans = utm
    code, _, err = run_cli(
        ["build-map", scans, "-o", tmp_path / "m.ot", "--res", 0.1, "--recentre", "none"], capsys
    )
    line = error_line(err, ignore=("warning",))
    assert (
        code == 1 and "key range" in line and "--recentre auto" in line and not (tmp_path / "m.ot").exists()
    )
    code, _, err = run_cli(["build-reference", laz, "-o", tmp_path / "r.npz", "--recentre", "none"], capsys)
    line = error_line(err)
    assert code == 1 and "key range" in line and "--recentre auto" in line
    code, _, err = run_cli(["build-map", scans, "-o", tmp_path / "m.ot", "--recentre", "somewhere"], capsys)
    line = error_line(err)
    assert code == 1 and "--recentre must be auto, none" in line and "'somewhere'" in line


def test_auto_leaves_local_coordinates_alone(tmp_path, capsys):
    laz0, scans0 = survey(tmp_path / "local", UTM - SHIFT, OFFSET - SHIFT)
    ok(["build-reference", laz0, "-o", tmp_path / "r.npz", "--res", 0.1], capsys)
    ok(["build-map", scans0, "-o", tmp_path / "m.ot", "--res", 0.1], capsys)
    for f in ("r.npz", "m.ot"):
        geo = read_stored_georef(tmp_path / f)
        assert geo["shift"] == [0.0, 0.0, 0.0] and "not needed" in geo["how"]


def test_geotiff_keys_give_the_crs_too(tmp_path, capsys):
    keys = struct.pack("<12H", 1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 32633)
    path = write_laz(tmp_path / "g.laz", scene(np.random.default_rng(2), 300, UTM), OFFSET, wkt=None)
    las = laspy.read(str(path))
    las.header.vlrs.append(laspy.VLR("LASF_Projection", 34735, "GeoKeys", keys))
    las.write(str(path))
    ok(["build-reference", path, "-o", tmp_path / "g.npz", "--res", 0.1], capsys)
    assert read_stored_georef(tmp_path / "g.npz")["crs"]["epsg"] == 32633


def test_an_e57_in_utm_gives_its_coordinate_metadata_and_its_box_minimum(tmp_path, capsys, monkeypatch):
    import pye57.e57

    from mapqual.formats.clouds.station import make_station
    from mapqual.formats.clouds.survey import write_e57

    plain = pye57.e57.libe57.StringNode  # pye57 writes an empty coordinateMetadata: give it the WKT
    monkeypatch.setattr(pye57.e57.libe57, "StringNode", lambda imf, v: plain(imf, v or WKT_UTM33N))
    pts = scene(np.random.default_rng(4), 400, UTM + [0.25, 0.5, 0.0])
    write_e57(tmp_path / "tls.e57", [make_station(pts, name="s0")], None, {})
    monkeypatch.undo()
    ok(["build-reference", tmp_path / "tls.e57", "-o", tmp_path / "t.npz", "--res", 0.1], capsys)
    geo = read_stored_georef(tmp_path / "t.npz")
    assert geo["crs"]["epsg"] == 32633 and geo["crs"]["vlr"] == "E57 coordinateMetadata"
    assert geo["shift"] == [551152.0, 5800300.0, 0.0] and "bounding-box minimum" in geo["how"]


def test_extract_cuboids_checks_the_shifts_too(utm, tmp_path, capsys):
    laz, scans = utm
    ref, mp = tmp_path / "ref.npz", tmp_path / "map.ot"
    ok(["build-reference", laz, "-o", ref, "--res", 0.1], capsys)
    ok(["build-map", scans, "-o", mp, "--res", 0.1], capsys)  # its own shift
    out = tmp_path / "c.npz"
    code, _, err = run_cli(["extract-cuboids", "--map", mp, "--reference", ref, "-o", out], capsys)
    assert code == 1 and f"--recentre {ref}" in error_line(err) and not out.exists()
    ok(["extract-cuboids", "--map", mp, "--reference", ref, "-o", out, "--recentre", ref], capsys)
    assert read_stored_georef(out)["shift"] == SHIFT.tolist()
