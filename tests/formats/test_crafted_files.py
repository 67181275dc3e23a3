"""Crafted and damaged input files refused with one clear line (issue 21, "Crafted files").

Each case starts from a valid file written by the format's own library (laspy for LAS/LAZ,
the project's bag writer and PointCloud2 encoder) and corrupts the bytes or fields the
format's specification defines (the ASPRS LAS public header: byte offsets by hand below).
"""

import contextlib
import signal
import struct
import warnings

import numpy as np
import pytest

from mapqual.core.base.errors import BagError, FormatError, PointCloudError
from mapqual.formats.clouds.reader import describe_cloud, read_cloud, write_cloud
from mapqual.formats.error_detail import error_detail

laspy = pytest.importorskip("laspy")


@contextlib.contextmanager
def within(seconds):
    """Fail instead of hanging: the header checks answer at once; laspy looped for minutes."""

    def expire(*_):
        raise TimeoutError(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def write_las(path, version="1.2", point_format=3, n=40, vlr=False, evlr=False):
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = np.array([0.01, 0.01, 0.01])
    if vlr:
        header.vlrs.append(laspy.VLR(user_id="test", record_id=1, description="d", record_data=b"v" * 10))
    las = laspy.LasData(header)
    xyz = np.random.default_rng(0).uniform(0, 10, (n, 3))
    las.x, las.y, las.z = xyz.T
    if evlr:
        from laspy.vlrs.vlrlist import VLRList

        las.evlrs = VLRList([laspy.VLR(user_id="test", record_id=7, description="e", record_data=b"e" * 100)])
    las.write(str(path))
    return path


def patch(path, offset, fmt, *values):
    data = bytearray(path.read_bytes())
    struct.pack_into(fmt, data, offset, *values)
    path.write_bytes(bytes(data))


def refused(path, match):
    with within(10), pytest.raises(FormatError, match=match) as err:
        read_cloud(path)
    line = str(err.value)
    assert "\n" not in line and line.startswith(f"{path}: cannot read LAS/LAZ file: ")
    return line


# LAS public header: 94 header size u16, 96 offset to point data u32, 100 number of VLRs u32,
# 104 point data format u8, 105 record length u16, 107 legacy point count u32, 131/139/147
# x/y/z scale f64; LAS 1.4: 235 start of first EVLR u64, 243 number of EVLRs u32, 247 point
# count u64. A VLR header is 54 bytes, its record length the u16 at +20.
@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_four_billion_vlrs_in_a_2kb_file(tmp_path, suffix):
    f = write_las(tmp_path / f"vlrs{suffix}")
    patch(f, 100, "<I", 0xFFFFFFFF)
    line = refused(f, r"number of variable length records 4294967295 needs at least 231928233930 bytes")
    assert "the point data (offset" in line


@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.parametrize("seed", range(8))
def test_lasf_and_random_bytes(tmp_path, suffix, seed):
    rng = np.random.default_rng(seed)
    f = tmp_path / f"random{suffix}"
    f.write_bytes(b"LASF" + rng.bytes(400))
    refused(f, r"version \d+\.\d+ \(header byte 24\) is not a LAS version")
    # the same bytes with a real version, so the checks behind the version answer
    data = bytearray(f.read_bytes())
    data[24:26] = bytes([1, 2 if seed % 2 else 4])
    f.write_bytes(bytes(data))
    refused(f, None)


@pytest.mark.parametrize(
    "offset, fmt, value, problem",
    [
        (94, "<H", 100, r"header size 100 is smaller than the LAS 1\.2 header \(227 bytes\)"),
        (
            96,
            "<I",
            10**6,
            r"offset to point data 1000000 is past the end of the file \(\d+ bytes; truncated\?\)",
        ),
        (96, "<I", 100, r"offset to point data 100 lies inside the public header \(227 bytes\)"),
        (104, "<B", 11, r"point data format 11 \(header byte 104\) is not a LAS point format"),
        (105, "<H", 20, r"point data record length 20 is shorter than point format 3 \(34 bytes\)"),
        (
            107,
            "<I",
            41,
            r"number of point records 41 × point data record length 34 = 1394 bytes, but only 1360",
        ),
        (131, "<d", 0.0, r"x scale factor 0\.0 must be finite and non-zero"),
        (139, "<d", float("nan"), r"y scale factor nan must be finite and non-zero"),
        (147, "<d", float("inf"), r"z scale factor inf must be finite and non-zero"),
        (171, "<d", float("nan"), r"z offset nan must be finite"),
        (24, "<B", 2, r"version 2\.2 \(header byte 24\) is not a LAS version"),
    ],
)
def test_lying_las_header_fields(tmp_path, offset, fmt, value, problem):
    f = write_las(tmp_path / "lie.las")
    assert len(read_cloud(f)[0]) == 40  # valid before the patch
    patch(f, offset, fmt, value)
    refused(f, problem)


def test_vlr_record_length_past_the_point_data(tmp_path):
    f = write_las(tmp_path / "vlr.las", vlr=True)
    assert len(read_cloud(f)[0]) == 40
    patch(f, 227 + 20, "<H", 5000)  # the first (only) VLR's record length
    refused(f, r"variable length record 1 of 1 \(at byte 227\) has record length 5000, which runs past")


def test_las14_point_count_and_evlrs(tmp_path):
    f = write_las(tmp_path / "e.las", version="1.4", point_format=6, evlr=True)
    assert len(read_cloud(f)[0]) == 40  # 375 + 40 x 30 = 1575: the EVLR starts there
    good = f.read_bytes()
    assert struct.unpack_from("<QIQ", good, 235) == (1575, 1, 40)
    patch(f, 247, "<Q", 2**40)
    refused(f, r"number of point records 1099511627776 × point data record length 30")
    for value, problem in [
        ((1575, 10**6), r"number of extended VLRs 1000000 needs at least 60000000 bytes, but only 160"),
        ((10**9, 1), r"start of the first extended VLR 1000000000 lies outside the point data"),
    ]:
        f.write_bytes(good)
        patch(f, 235, "<QI", *value)
        refused(f, problem)
    f.write_bytes(good)
    patch(f, 1575 + 20, "<Q", 10**6)  # the EVLR's record length
    refused(f, r"extended VLR 1 of 1 \(at byte 1575\) has record length 1000000, which runs past the end")


def test_laz_point_count_sanity_bound(tmp_path):
    f = write_las(tmp_path / "n.laz")
    size = f.stat().st_size
    offset = struct.unpack_from("<I", f.read_bytes(), 96)[0]
    patch(f, 107, "<I", 0xFFFFFFFF)
    refused(f, rf"number of point records 4294967295 cannot be compressed into the {size - offset} bytes")


def _laszip_vlr_start(data):
    """Byte where the LASzip VLR's record starts (the VLR walk, by hand)."""
    header_size, _, n_vlrs = struct.unpack_from("<HII", data, 94)
    pos = header_size
    for _ in range(n_vlrs):
        user, (rid, length) = (
            data[pos + 2 : pos + 18].rstrip(b"\0"),
            struct.unpack_from("<HH", data, pos + 18),
        )
        if user == b"laszip encoded" and rid == 22204:
            return pos + 54
        pos += 54 + length
    raise AssertionError("no LASzip VLR")


@pytest.mark.parametrize("version, point_format", [("1.2", 3), ("1.4", 6)])
def test_laz_chunk_fields_that_made_lazrs_abort(tmp_path, version, point_format):
    """Each of these made lazrs allocate gigabytes and abort the process (found by byte flips)."""
    f = write_las(tmp_path / "c.laz", version=version, point_format=point_format, n=50)
    good = f.read_bytes()
    assert len(read_cloud(f)[0]) == 50
    offset = struct.unpack_from("<I", good, 96)[0]
    (table,) = struct.unpack_from("<q", good, offset)  # the chunk table's offset opens the point data
    assert struct.unpack_from("<II", good, table) == (0, 1)  # version 0, one chunk
    vlr = _laszip_vlr_start(good)
    patch(f, vlr + 12, "<I", 855688016)  # chunk size
    refused(f, r"LASzip chunk size 855688016 exceeds the 50 point records")
    f.write_bytes(good)
    patch(f, offset, "<q", offset + 60)  # the chunk table offset, pointing into the points
    refused(f, r"LAZ chunk table (at byte|offset)")
    f.write_bytes(good)
    patch(f, table + 4, "<I", 10**8)  # chunk count
    refused(f, r"LAZ chunk table at byte \d+ \(version 0, 100000000 chunks\) cannot describe")
    if point_format == 6:  # layered: the raw first point (30 bytes), the point count, 9 layer sizes
        f.write_bytes(good)
        patch(f, offset + 8 + 30 + 4, "<I", 0xE0000054)
        refused(f, r"LAZ chunk 1 of 1 \(byte \d+, \d+ bytes\) claims 50 points and \d+ bytes of layers")


@pytest.mark.parametrize("suffix", [".las", ".laz"])
@pytest.mark.parametrize("version, point_format, n", [("1.2", 3, 0), ("1.3", 1, 1), ("1.4", 7, 120000)])
def test_valid_files_still_read(tmp_path, suffix, version, point_format, n):
    f = write_las(tmp_path / f"ok{suffix}", version=version, point_format=point_format, n=n, vlr=True)
    assert len(read_cloud(f)[0]) == n
    f = write_las(tmp_path / f"ev{suffix}", version="1.4", point_format=6, evlr=True)
    assert len(read_cloud(f)[0]) == 40


def test_las_cut_mid_header_names_the_cause(tmp_path):
    f = write_las(tmp_path / "cut.las", version="1.4", point_format=6)
    data = f.read_bytes()
    f.write_bytes(data[:100])
    refused(
        f, r"the file is 100 bytes, shorter than the smallest LAS public header \(227 bytes; truncated\?\)"
    )
    f.write_bytes(data[:300])
    refused(f, r"the file is 300 bytes, shorter than the LAS 1\.4 header \(375 bytes; truncated\?\)")


def test_a_library_error_without_a_message_still_names_the_cause(tmp_path, monkeypatch):
    f = write_las(tmp_path / "quiet.las")

    def fails(*_a, **_k):
        raise ValueError()

    monkeypatch.setattr(laspy, "open", fails)
    line = refused(f, r"ValueError raised without a message in ")
    assert line.endswith("(reading the header and variable length records)")


def test_error_detail():
    assert error_detail(KeyError("")).startswith("KeyError raised without a message")
    assert error_detail(ValueError("bad x")) == "bad x"
    try:
        raise AssertionError()
    except AssertionError as err:
        assert (
            error_detail(err) == f"AssertionError raised without a message in {__name__}.test_error_detail()"
        )


# bags ------------------------------------------------------------------------------------
def _ros1_bag(tmp_path):
    from mapqual.formats.recordings.bag_writer import write_scan_bag
    from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2

    xyz = np.random.default_rng(1).uniform(-1, 1, (100, 3)).astype(np.float32)
    msgs = [("/points", 10**9 * k, encode_pointcloud2(xyz, "lidar", 10**9 * k)) for k in (1, 2, 3)]
    return write_scan_bag(tmp_path / "a.bag", msgs, format="ros1")


def test_bag_index_assertion_names_its_cause(tmp_path):
    """rosbags asserts (no message) on a damaged index record; the line once read
    ``cannot read bag:  (truncated or corrupt?)``."""
    from mapqual.formats.recordings.bags import describe_bag

    bag = _ros1_bag(tmp_path)
    data = bytearray(bag.read_bytes())
    # an index-data record header: 47 bytes of fields, one of them op=0x04
    at = [
        i
        for i in range(len(data) - 60)
        if data[i : i + 4] == struct.pack("<I", 47) and b"op=\x04" in data[i : i + 55]
    ]
    assert at
    struct.pack_into("<I", data, at[0], 48)
    bag.write_bytes(bytes(data))
    with pytest.raises(BagError) as err:
        describe_bag(bag)
    line = str(err.value)
    assert line.startswith(f"{bag}: cannot read bag: AssertionError raised without a message in rosbags.")
    assert "reading its header and index" in line


def test_truncated_bag_message_is_never_empty(tmp_path):
    from mapqual.formats.recordings.bags import describe_bag

    bag = _ros1_bag(tmp_path)
    data = bag.read_bytes()
    for cut in (13, 86, len(data) // 2, len(data) - 5):
        bag.write_bytes(data[:cut])
        with pytest.raises(BagError) as err:
            describe_bag(bag)
        detail = str(err.value).split("cannot read ", 1)[1].split(": ", 1)[1]
        assert detail and not detail.startswith(" ("), str(err.value)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_cut_ros2_bag_folders_give_bag_errors_not_tracebacks(tmp_path, storage):
    """Cut 8 bytes into its MCAP rosbags raised TypeError (ord() of b""); cut inside a sqlite3
    page, apsw's CorruptError while reading the messages."""
    from mapqual.formats.recordings.bag_writer import write_scan_bag
    from mapqual.formats.recordings.bags import describe_bag
    from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2

    xyz = np.random.default_rng(1).uniform(-1, 1, (100, 3)).astype(np.float32)
    msgs = [("/points", 10**9 * k, encode_pointcloud2(xyz, "lidar", 10**9 * k)) for k in (1, 2, 3)]
    bag = write_scan_bag(tmp_path / "b", msgs, storage=storage)
    inner = next(f for f in bag.iterdir() if f.name != "metadata.yaml")
    data = inner.read_bytes()
    cuts = [8, 21, len(data) // 2] if storage == "mcap" else [5, (len(data) // 4096 - 1) * 4096 + 5]
    for cut in cuts:
        inner.write_bytes(data[:cut])
        with pytest.raises(BagError, match=r"cannot read (bag|messages): \S"):
            describe_bag(bag)


# PointCloud2 --------------------------------------------------------------------------
def test_pointfield_count_zero_is_refused(tmp_path):
    from mapqual.formats.recordings.pointcloud2 import decode_pointcloud2, decode_xyz_fast, encode_pointcloud2

    xyz = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], np.float32)
    msg = encode_pointcloud2(xyz, "lidar", 5, fields={"intensity": np.array([1.0, 2.0], np.float32)})
    assert decode_pointcloud2(msg)[0].shape == (2, 3)
    for name in ("y", "intensity"):
        f = next(f for f in msg.fields if f.name == name)
        f.count = 0
        for decode in (decode_pointcloud2, decode_xyz_fast):
            with pytest.raises(
                PointCloudError, match=rf"/points at 0\.000 s: field '{name}' has PointField count 0"
            ):
                decode(msg, "/points at 0.000 s")
        f.count = 1
    assert decode_xyz_fast(msg)[0].shape == (2, 3)


def test_pointfield_count_zero_in_a_bag_names_the_topic(tmp_path):
    from mapqual.formats.recordings.bag_writer import write_scan_bag
    from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2
    from mapqual.formats.sources.registry import IngestOptions, open_scan_source

    msg = encode_pointcloud2(np.ones((4, 3), np.float32), "lidar", 10**9)
    next(f for f in msg.fields if f.name == "z").count = 0
    bag = write_scan_bag(tmp_path / "c.mcap", [("/ouster/points", 10**9, msg)])
    tum = tmp_path / "poses.tum"
    tum.write_text("0.5 0 0 0 0 0 0 1\n1.5 0 0 0 0 0 0 1\n")
    with pytest.raises(
        PointCloudError, match=r"c\.mcap /ouster/points at 1\.000 s: field 'z' has PointField count 0"
    ):
        list(open_scan_source(bag, IngestOptions(pose=f"tum:{tum}")))


# PCD ------------------------------------------------------------------------------------
PCD_HEAD = (
    "VERSION 0.7\nFIELDS x y z\nSIZE {s} {s} {s}\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n"
    "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n"
)


@pytest.mark.parametrize("size", [4, 8])
def test_huge_coordinate_pcd_reports_its_real_extent_without_warnings(tmp_path, size):
    f = tmp_path / "huge.pcd"
    f.write_text(PCD_HEAD.format(s=size) + "1e30 -1e30 0\n2e30 5 1e39\n-3e38 3e38 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "overflow encountered in cast" was printed
        desc = describe_cloud(f)
    assert desc["points"] == 3
    lo, hi = np.array(desc["bbox"]["min"]), np.array(desc["bbox"]["max"])
    np.testing.assert_allclose(lo, [-3e38, -1e30, 0.0], rtol=1e-7)
    np.testing.assert_allclose(hi, [2e30, 3e38, 1e39], rtol=1e-7)  # 1e39 > float32 max: kept, not inf
    g = tmp_path / "huge_binary.pcd"
    write_cloud(g, np.array([[1e30, -1e30, 0.0], [2e30, 5.0, 1e30]]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        desc = describe_cloud(g)
    assert desc["bbox"] == {"min": [1e30, -1e30, 0.0], "max": [2e30, 5.0, 1e30]}


def test_pcd_ascii_integer_field_out_of_range_is_refused(tmp_path):
    f = tmp_path / "ring.pcd"
    text = PCD_HEAD.format(s=4).replace("FIELDS x y z", "FIELDS x y z ring")
    text = text.replace("SIZE 4 4 4", "SIZE 4 4 4 1").replace("TYPE F F F", "TYPE F F F U")
    f.write_text(text.replace("COUNT 1 1 1", "COUNT 1 1 1 1") + "1 2 3 7\n4 5 6 300\n7 8 9 0\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(
            FormatError, match=r"ring\.pcd: PCD ascii field 'ring' is uint8 \(0\.\.255\) but holds 300"
        ):
            read_cloud(f)
