"""`convert MAP cloud.las|.laz|.ply|.pcd` of a map recentred from UTM (`--recentre`): the cloud is
written back in the survey's coordinates with the stored CRS (default ``--recentre restore``), or
in the map's own coordinates with the shift on record (``keep``); a local map is unchanged.

The expected voxels are computed here from the survey points alone: the voxel of a point p is
floor((p - S) / res) with S the shift auto takes from the LAS offset (whole metres on x, y), and
its centre in UTM is (key + 1/2) res + S."""

from __future__ import annotations

import json

import laspy
import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.formats.clouds.reader import read_cloud

RES = 0.1
OFFSET = np.array([551000.0, 5800000.0, 200.0])  # the LAZ header's offset
SHIFT = np.array([551000.0, 5800000.0, 0.0])  # what auto subtracts (z ≈ 230 m needs no shift)
WKT = 'PROJCS["WGS 84 / UTM zone 33N",GEOGCS["WGS 84",AUTHORITY["EPSG","4326"]],AUTHORITY["EPSG","32633"]]'


def survey_points(rng) -> np.ndarray:
    """A wall and a ground patch near x ≈ 551 152 m, y ≈ 5 800 300 m; no point near a voxel face."""
    keys = np.unique(
        np.vstack(
            [
                np.c_[rng.integers(1520, 1560, 400), rng.integers(3000, 3040, 400), np.full(400, 2300)],
                np.c_[np.full(300, 1530), rng.integers(3000, 3040, 300), rng.integers(2300, 2320, 300)],
            ]
        ),
        axis=0,
    )
    inside = rng.uniform(0.2, 0.8, keys.shape)  # within the voxel, away from its faces
    return (keys + inside) * RES + SHIFT, keys


def write_laz(path, points, wkt=WKT, geokeys=None):
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    header.offsets = OFFSET
    if wkt:
        header.vlrs.append(laspy.VLR("LASF_Projection", 2112, "OGC WKT", wkt.encode() + b"\0"))
    if geokeys:  # GeoKeyDirectoryTag: header (1, 1, 0, n) + (id, location 0, count 1, value)
        words = [1, 1, 0, len(geokeys)] + [w for k, v in geokeys.items() for w in (k, 0, 1, v)]
        header.vlrs.append(laspy.VLR("LASF_Projection", 34735, "GeoKeys", np.array(words, "<u2").tobytes()))
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    las.write(str(path))
    return path


def ok(args, capsys, quiet=True):
    code, out, err = run_cli(args, capsys, quiet=quiet)
    assert code == 0, err
    return out + err


def sorted_points(p):
    return p[np.lexsort(np.round(p / (RES / 4)).T[::-1])]


@pytest.fixture
def utm_ref(tmp_path, rng, capsys):
    pts, keys = survey_points(rng)
    laz = write_laz(tmp_path / "survey.laz", pts)
    for name in ("ref.npz", "ref.ot"):
        ok(["build-reference", laz, "-o", tmp_path / name, "--res", RES, "--recentre", "auto"], capsys)
    return tmp_path, pts, keys


@pytest.mark.parametrize("source", ["ref.npz", "ref.ot"])
@pytest.mark.parametrize("suffix", [".laz", ".las"])
def test_a_recentred_reference_exports_its_voxels_in_utm_with_the_crs_vlr(utm_ref, capsys, source, suffix):
    tmp, pts, keys = utm_ref
    out = tmp / f"occ{suffix}"
    err = ok(["convert", tmp / source, out], capsys, quiet=False)
    assert "551000, 5800000, 0" in err and "added back" in err and "32633" in err, err
    las = laspy.read(str(out))
    got = sorted_points(np.c_[np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    want = sorted_points((keys + 0.5) * RES + SHIFT)  # every voxel holding a survey point, in UTM
    assert len(got) == len(want) > 500
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)  # 1 mm LAS lattice: centres exact
    # each survey point lies in the voxel of one exported centre (within res/2 on every axis)
    tree_idx = {tuple(k) for k in np.round((got - SHIFT) / RES - 0.5).astype(np.int64)}
    assert all(tuple(k) in tree_idx for k in np.floor((pts - SHIFT) / RES).astype(np.int64))
    assert np.asarray(las.header.offsets).tolist() == SHIFT.tolist()  # the offset is the shift added back
    (wkt,) = las.header.vlrs.get("WktCoordinateSystemVlr")
    assert 'AUTHORITY["EPSG","32633"]' in wkt.string and las.header.global_encoding.wkt
    prov = json.loads(las.header.vlrs.get_by_id("mapqual", (1,))[0].record_data.decode())
    assert prov["georef"]["shift"] == [0.0, 0.0, 0.0] and prov["georef"]["restored_shift"] == SHIFT.tolist()
    # the cloud as a --recentre source: shift 0, coordinates as surveyed (no double shift)
    from mapqual.formats.clouds.georef import stored_georef

    assert stored_georef(prov)["shift"] == [0.0, 0.0, 0.0]
    # ... so --recentre auto on the export takes the survey's shift again: the same voxels
    ok(["build-reference", out, "-o", tmp / "again.npz", "--res", RES], capsys)
    from mapqual.formats.clouds.georef import read_stored_georef
    from mapqual.formats.products.maps import occupied_voxels

    assert read_stored_georef(tmp / "again.npz")["shift"] == SHIFT.tolist()
    assert read_stored_georef(tmp / "again.npz")["crs"]["epsg"] == 32633
    assert np.array_equal(occupied_voxels(tmp / "again.npz")[0], np.unique(keys + 32768, axis=0))


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz"])
def test_ply_pcd_and_xyz_get_float64_survey_coordinates(utm_ref, capsys, suffix):
    tmp, _, keys = utm_ref
    out = tmp / f"occ{suffix}"
    ok(["convert", tmp / "ref.npz", out], capsys)
    head = out.read_bytes()[:4000].decode("latin-1")
    if suffix == ".ply":
        assert "property double x" in head and "property double y" in head
    elif suffix == ".pcd":
        assert "SIZE 8 8 8 4" in head and "TYPE F F F F" in head  # x y z float64, probability float32
    else:
        assert "# columns: x y z probability" in head  # 17 significant digits per coordinate
    (st,) = read_cloud(out)
    np.testing.assert_array_equal(sorted_points(st.points), sorted_points((keys + 0.5) * RES + SHIFT))
    assert np.asarray(st.fields["probability"]).min() > 0.5
    ok(["convert", tmp / "ref.npz", out], capsys)  # its own export is replaced


def test_keep_writes_map_coordinates_and_keeps_the_shift_on_record(utm_ref, capsys):
    tmp, _, keys = utm_ref
    out = tmp / "local.laz"
    err = ok(["convert", tmp / "ref.npz", out, "--recentre", "keep"], capsys, quiet=False)
    assert "kept (map coordinates)" in err, err
    las = laspy.read(str(out))
    got = sorted_points(np.c_[np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    np.testing.assert_allclose(got, sorted_points((keys + 0.5) * RES), rtol=0, atol=1e-6)
    assert not las.header.vlrs.get("WktCoordinateSystemVlr")  # shifted coordinates declare no CRS
    prov = json.loads(las.header.vlrs.get_by_id("mapqual", (1,))[0].record_data.decode())
    assert prov["georef"]["shift"] == SHIFT.tolist() and prov["georef"]["crs"]["epsg"] == 32633


def test_geotiff_keys_are_written_back_as_stored(tmp_path, capsys, rng):
    pts, keys = survey_points(rng)
    laz = write_laz(tmp_path / "survey.laz", pts, wkt=None, geokeys={1024: 1, 3072: 32633})
    ok(["build-reference", laz, "-o", tmp_path / "ref.npz", "--res", RES], capsys)
    ok(["convert", tmp_path / "ref.npz", tmp_path / "occ.las"], capsys)
    las = laspy.read(str(tmp_path / "occ.las"))
    (vlr,) = las.header.vlrs.get("GeoKeyDirectoryVlr")
    assert {int(k.id): int(k.value_offset) for k in vlr.geo_keys} == {1024: 1, 3072: 32633}
    assert float(np.min(las.x)) > 551000  # restored


def test_a_local_map_is_unchanged_and_recentre_needs_a_cloud_out(tmp_path, capsys, rng):
    pts, keys = survey_points(rng)
    local = pts - SHIFT  # the same scene near the origin: auto shifts nothing
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets = np.zeros(3)
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    las = laspy.LasData(header)
    las.x, las.y, las.z = local[:, 0], local[:, 1], local[:, 2]
    las.write(str(tmp_path / "local.las"))
    ok(["build-reference", tmp_path / "local.las", "-o", tmp_path / "ref.npz", "--res", RES], capsys)
    for mode in ("restore", "keep"):
        out = tmp_path / f"{mode}.ply"
        err = ok(["convert", tmp_path / "ref.npz", out, "--recentre", mode], capsys, quiet=False)
        assert "recentring shift" not in err
        (st,) = read_cloud(out)
        np.testing.assert_allclose(
            sorted_points(st.points), sorted_points((keys + 0.5) * RES), rtol=0, atol=1e-9
        )
    code, _, err = run_cli(["convert", tmp_path / "ref.npz", tmp_path / "x.ot", "--recentre", "keep"], capsys)
    assert code == 1 and "--recentre applies to a cloud OUT" in error_line(err)
    assert not (tmp_path / "x.ot").exists()


def test_a_local_map_against_a_utm_reference_names_the_rebuild_not_a_move(utm_ref, capsys, rng):
    """Frames farther apart than the whole key range cannot be moved onto each other: the error
    names the map to rebuild and the shift to take, and --recentre FILE is refused the same way."""
    tmp, pts, _ = utm_ref
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets, header.scales = np.zeros(3), np.array([1e-4, 1e-4, 1e-4])
    las = laspy.LasData(header)
    local = pts - SHIFT
    las.x, las.y, las.z = local[:, 0], local[:, 1], local[:, 2]
    las.write(str(tmp / "local.las"))
    ok(["build-reference", tmp / "local.las", "-o", tmp / "local.npz", "--res", RES], capsys)
    base = ["eval-metrics", "--map", tmp / "local.npz", "--reference", tmp / "ref.npz", "--metrics", "cov"]
    code, _, err = run_cli([*base, "-o", tmp / "e1"], capsys)
    line = error_line(err, ignore=("warning",))
    assert code == 1 and "too far apart to move one onto the other" in line, err
    assert f"rebuild {tmp / 'local.npz'} from poses in the survey's coordinates" in line
    assert f"--recentre {tmp / 'ref.npz'}" in line
    code, _, err = run_cli([*base, "-o", tmp / "e2", "--recentre", tmp / "ref.npz"], capsys)
    line = error_line(err, ignore=("warning",))
    assert code == 1 and "beyond OctoMap's key range at 0.1 m" in line and "local.npz" in line, err
    assert not (tmp / "e1").exists() and not (tmp / "e2").exists()
