"""LAS/LAZ class and return filters, `info`'s LAS details, float intensity in LAS, and the
float32 quantisation warning (formats/clouds/survey.py, formats/clouds/precision.py)."""

from __future__ import annotations

import struct

import laspy
import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError
from mapqual.formats.clouds.precision import coordinate_dtype, coordinate_step, quantisation_warning
from mapqual.formats.clouds.reader import describe_cloud, read_cloud, write_cloud
from mapqual.formats.clouds.reference_sources import reference_from_path
from mapqual.formats.clouds.survey import parse_classes, read_las

# ten points at x = 0..9: class, return number, number of returns (hand-made)
CLASSES = [2, 2, 2, 3, 3, 5, 5, 5, 5, 6]
RETURN_NUMBER = [1, 1, 2, 1, 2, 1, 2, 3, 1, 1]
NUMBER_OF_RETURNS = [1, 2, 2, 2, 2, 3, 3, 3, 1, 1]


def write_survey(path, point_format, classes=CLASSES, rn=RETURN_NUMBER, nr=NUMBER_OF_RETURNS, vlrs=()):
    header = laspy.LasHeader(point_format=point_format, version="1.2" if point_format < 6 else "1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([100.0, 200.0, 0.0])
    for vlr in vlrs:
        header.vlrs.append(vlr)
    las = laspy.LasData(header)
    n = len(classes)
    las.x = 100.0 + np.arange(n, dtype=np.float64)
    las.y = np.full(n, 200.5)
    las.z = np.full(n, 1.25)
    las.classification = np.asarray(classes, dtype=np.uint8)
    las.return_number = np.asarray(rn, dtype=np.uint8)
    las.number_of_returns = np.asarray(nr, dtype=np.uint8)
    las.write(str(path))
    return path


def kept_x(stations):
    (st,) = stations
    return [int(round(x - 100.0)) for x in st.points[:, 0]]


@pytest.mark.parametrize("point_format", [1, 3, 6, 7])  # 0-5: 5/3-bit fields; 6-10: 8/4-bit fields
@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.parametrize(
    ("classes", "returns", "expected"),
    [
        (None, "all", list(range(10))),
        ((2, 3), "all", [0, 1, 2, 3, 4]),
        (None, "first", [0, 1, 3, 5, 8, 9]),
        (None, "last", [0, 2, 4, 7, 8, 9]),
        ((2, 3), "first", [0, 1, 3]),
        ((2, 3), "last", [0, 2, 4]),
        ((5,), "last", [7, 8]),
        ((2, 3, 4, 5), "all", [0, 1, 2, 3, 4, 5, 6, 7, 8]),
    ],
)
def test_filters_keep_exactly_the_hand_counted_points(
    tmp_path, point_format, suffix, classes, returns, expected
):
    path = write_survey(tmp_path / f"s{suffix}", point_format)
    stations = read_cloud(path, classes=classes, returns=returns)
    assert kept_x(stations) == expected
    st = stations[0]
    assert list(st.fields["classification"]) == [CLASSES[i] for i in expected]
    # the removed points are counted per filter, classes first
    after_classes = sum(c in classes for c in CLASSES) if classes is not None else 10
    if classes is not None:
        assert st.dropped["classes"] == 10 - after_classes
    if returns != "all":
        assert st.dropped["returns"] == after_classes - len(expected)
    if classes is None and returns == "all":
        assert st.dropped == {}


def test_point_format_6_return_fields_hold_four_bits_and_classes_eight(tmp_path):
    path = write_survey(tmp_path / "wide.las", 6, classes=[200, 200, 2], rn=[10, 12, 1], nr=[12, 12, 1])
    assert kept_x(read_las(path, returns="last")) == [1, 2]
    assert kept_x(read_las(path, returns="first")) == [2]
    assert kept_x(read_las(path, classes=(200,))) == [0, 1]


def test_zero_return_fields_count_as_single_returns(tmp_path):
    path = write_survey(tmp_path / "z.las", 1, classes=[1, 1], rn=[0, 0], nr=[0, 0])
    assert kept_x(read_las(path, returns="first")) == [0, 1]
    assert kept_x(read_las(path, returns="last")) == [0, 1]


def test_a_filter_keeping_nothing_names_the_option_and_what_is_present(tmp_path):
    path = write_survey(tmp_path / "s.las", 6)
    with pytest.raises(ConfigError) as err:
        read_las(path, classes=(7, 9))
    assert err.value.parameter == "classes"
    assert err.value.naming("--classes") == (
        f"{path}: --classes 7,9 keeps none of the 10 points; the classes present (points): "
        "2 (3), 3 (2), 5 (4), 6 (1)"
    )
    # class 6 is one single return: first and last; a second-return-only file has no first
    path2 = write_survey(tmp_path / "second.las", 6, classes=[2, 2], rn=[2, 2], nr=[2, 2])
    with pytest.raises(ConfigError) as err:
        read_las(path2, returns="first")
    assert err.value.parameter == "returns"
    assert err.value.naming("--returns") == (
        f"{path2}: --returns first keeps none of the 2 points; the return numbers present (points): 2 (2)"
    )


def test_filter_options_are_parsed_and_refused_for_other_formats(tmp_path):
    assert parse_classes("2,3, 4,5") == (2, 3, 4, 5)
    assert parse_classes(None) is None and parse_classes("") is None
    for bad in ("2,x", "256", "-1"):
        with pytest.raises(ConfigError) as err:
            parse_classes(bad)
        assert err.value.parameter == "classes"
    with pytest.raises(ConfigError, match="returns must be one of all, first, last"):
        read_las(write_survey(tmp_path / "s.las", 1), returns="middle")
    pcd = write_cloud(tmp_path / "c.pcd", np.zeros((2, 3)))
    with pytest.raises(ConfigError, match=r"c\.pcd: classes filters LAS/LAZ points .* a pcd file"):
        read_cloud(pcd, classes=(2,))


def test_reference_from_las_records_what_each_filter_kept(tmp_path):
    path = write_survey(tmp_path / "s.laz", 6)
    grid = reference_from_path(path, 0.5, classes=(2, 3), returns="last")
    info = grid.metadata["reference"]
    assert info["points_used"] == 3
    assert info["las_filters"] == {
        "classes": [2, 3],
        "returns": "last",
        "files": [{"file": "s.laz:s", "points": 10, "kept_by_classes": 5, "kept_by_returns": 3}],
    }
    # x = 0, 2, 4 (+100 m) -> voxel columns 200, 204, 208 at 0.5 m
    occ = np.argwhere(grid.values > 0.5)[:, 0] + grid.origin_key[0] - 32768
    assert sorted(occ.tolist()) == [200, 204, 208]
    pcd = write_cloud(tmp_path / "c.pcd", np.ones((2, 3)))
    with pytest.raises(ConfigError, match="none of the sources is a LAS/LAZ file"):
        reference_from_path(pcd, 0.5, returns="first")


WKT_UTM32N = (
    'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,'
    '298.257223563,AUTHORITY["EPSG","7030"]],AUTHORITY["EPSG","6326"]],PRIMEM["Greenwich",0],'
    'UNIT["degree",0.0174532925199433],AUTHORITY["EPSG","4326"]],PROJECTION["Transverse_Mercator"],'
    'PARAMETER["central_meridian",9],UNIT["metre",1],AUTHORITY["EPSG","32632"]]'
)


def test_describe_las_shows_format_scale_offset_crs_classes_and_returns(tmp_path):
    wkt = laspy.VLR("LASF_Projection", 2112, "OGC WKT", WKT_UTM32N.encode() + b"\0")
    path = write_survey(tmp_path / "s.las", 6, vlrs=[wkt])
    d = describe_cloud(path)
    assert d["format"] == "las" and d["point_format"] == 6 and d["las_version"] == "1.4"
    assert d["scale"] == [0.001, 0.001, 0.001] and d["offset"] == [100.0, 200.0, 0.0]
    assert d["classes"] == {"2": 3, "3": 2, "5": 4, "6": 1}
    assert d["returns"] == {"first": 6, "last": 6}
    assert d["return_numbers"] == {"1": 6, "2": 3, "3": 1}
    assert d["numbers_of_returns"] == {"1": 3, "2": 4, "3": 3}
    assert d["crs"]["vlr"] == "OGC WKT" and d["crs"]["epsg"] == 32632
    assert d["crs"]["wkt"] == WKT_UTM32N
    # GeoTIFF keys, packed by hand: header (1, 1, 0, 2 keys), GTModelType = 1, ProjectedCSType = 32633
    keys = struct.pack("<12H", 1, 1, 0, 2, 1024, 0, 1, 1, 3072, 0, 1, 32633)
    path = write_survey(tmp_path / "g.las", 1, vlrs=[laspy.VLR("LASF_Projection", 34735, "GeoKeys", keys)])
    d = describe_cloud(path)
    assert d["point_format"] == 1 and d["las_version"] == "1.2"
    assert d["crs"]["vlr"] == "GeoTIFF keys" and d["crs"]["epsg"] == 32633
    assert d["crs"]["geokeys"] == {"1024": 1, "3072": 32633}
    assert describe_cloud(write_survey(tmp_path / "n.las", 6))["crs"] is None


def test_float_intensity_round_trips_through_las(tmp_path):
    pts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]])
    inten = np.array([0.0, 0.25, 17.5], dtype=np.float32)
    for suffix in (".las", ".laz"):
        path = write_cloud(tmp_path / f"f{suffix}", pts, {"intensity": inten})
        st = read_cloud(path)[0]
        assert st.fields["intensity"].dtype == np.float32
        np.testing.assert_array_equal(st.fields["intensity"], inten)
        assert "intensity_float" not in st.fields
        raw = laspy.read(str(path))  # what other LAS tools see: exact extra dim + scaled uint16
        np.testing.assert_array_equal(raw["intensity_float"], inten)
        assert raw.intensity.tolist() == [0, round(0.25 * 65535 / 17.5), 65535]
        prov = next(v for v in raw.vlrs if v.user_id == "mapqual").record_data.decode()
        assert f'"intensity_scale":{65535 / 17.5!r}' in prov
    # float64 values float32 cannot hold stay float64
    f64 = np.array([0.1, 0.2, 1e-9])
    st = read_cloud(write_cloud(tmp_path / "d.las", pts, {"intensity": f64}))[0]
    np.testing.assert_array_equal(st.fields["intensity"], f64)
    # integer intensity stays in the standard field, no extra dimension
    path = write_cloud(tmp_path / "i.las", pts, {"intensity": np.array([3, 700, 65535], dtype=np.uint16)})
    raw = laspy.read(str(path))
    assert raw.intensity.tolist() == [3, 700, 65535]
    assert [d.name for d in raw.point_format.extra_dimensions] == []
    # an 'intensity_float' extra dimension of another tool is left alone
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dim(laspy.ExtraBytesParams(name="intensity_float", type=np.float32))
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.intensity = np.array([1, 2, 3], dtype=np.uint16)
    las["intensity_float"] = inten
    las.write(str(tmp_path / "other.las"))
    st = read_cloud(tmp_path / "other.las")[0]
    assert st.fields["intensity"].tolist() == [1, 2, 3]
    np.testing.assert_array_equal(st.fields["intensity_float"], inten)


def _utm_cloud(n=50):
    rng = np.random.default_rng(3)
    return (np.array([551152.0, 100.0, 0.0]) + rng.uniform(0.0, 4.0, (n, 3))).astype(np.float32)


def test_quantisation_warning_for_a_float32_pcd_in_utm(tmp_path):
    assert np.spacing(np.float32(551152.0)) == 0.0625  # 2**(19 - 23): the step the warning reports
    pts = _utm_cloud().astype(np.float64)
    path = write_cloud(tmp_path / "utm.pcd", pts)  # float32 survives: written as float32 (TYPE F SIZE 4)
    assert coordinate_dtype(path, "pcd") == np.float32
    assert coordinate_step(pts, np.dtype(np.float32)) == 0.0625
    shift = np.eye(4)
    shift[0, 3] = -551150.0  # into OctoMap's key range; the lost digits stay lost
    seen = []
    grid = reference_from_path(path, 0.1, frame_transform=shift, warn=seen.append)
    assert len(seen) == 1 and grid.metadata["reference"]["warnings"] == seen
    assert seen[0].startswith(f"{path}: coordinates stored as float32 reach |")
    assert "6.25 cm apart, coarser than res/4 = 2.5 cm" in seen[0] and "recentred" in seen[0]
    # res 0.4: res/4 = 10 cm > 6.25 cm, no warning
    seen.clear()
    reference_from_path(path, 0.4, frame_transform=shift, warn=seen.append)
    assert seen == []
    # the same cloud near the origin, float32: steps of 0.5 micrometre, no warning
    near = write_cloud(tmp_path / "near.pcd", (pts - [551150.0, 0, 0]).astype(np.float32).astype(np.float64))
    assert coordinate_dtype(near, "pcd") == np.float32
    grid = reference_from_path(near, 0.1, warn=seen.append)
    assert seen == [] and "warnings" not in grid.metadata["reference"]
    # a float64 PCD / PLY and LAS at UTM coordinates are exact in the file: no warning
    exact = pts + 1e-3  # not float32-representable: written as float64
    assert coordinate_dtype(write_cloud(tmp_path / "d.pcd", exact), "pcd") == np.float64
    assert coordinate_dtype(write_cloud(tmp_path / "d.ply", exact), "ply") == np.float64
    assert coordinate_dtype(write_cloud(tmp_path / "d.las", exact), "las") is None
    assert quantisation_warning("x", exact, np.dtype(np.float64), 0.1) is None


def test_quantisation_warning_for_float32_ply_and_kitti(tmp_path):
    pts = _utm_cloud().astype(np.float64)
    assert coordinate_dtype(write_cloud(tmp_path / "u.ply", pts), "ply") == np.float32
    kitti = write_cloud(tmp_path / "u.bin", pts, {"intensity": np.zeros(len(pts))})
    assert coordinate_dtype(kitti, "kitti") == np.float32
    text = quantisation_warning(
        str(kitti), read_cloud(kitti)[0].points, coordinate_dtype(kitti, "kitti"), 0.1
    )
    assert text is not None and "6.25 cm apart" in text
