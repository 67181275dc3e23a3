"""PCD and PLY clouds, the LZF codec and the common cloud API.

References: open3d (reads our files, writes files we read), hand-built byte layouts and
hand-written headers with hand-computed answers.
"""

import json
import struct

import numpy as np
import pytest

from mapqual.core.base.errors import FormatError
from mapqual.formats.clouds.lzf import lzf_compress, lzf_decompress
from mapqual.formats.clouds.ply import read_ply
from mapqual.formats.clouds.reader import (
    Station,
    describe_cloud,
    read_cloud,
    read_points,
    write_cloud,
    write_stations,
)

o3d = pytest.importorskip("open3d")


def _pts(rng, n=500):
    return rng.normal(scale=5.0, size=(n, 3)).astype(np.float32).astype(np.float64)


# LZF ------------------------------------------------------------------------------------
def test_lzf_decodes_hand_made_streams():
    # literal "abc" then a back-reference of length 3, distance 3 -> "abcabc"
    assert lzf_decompress(bytes([2]) + b"abc" + bytes([0x20, 2]), 6) == b"abcabc"
    # literal "a" then an overlapping reference of length 7 at distance 1 -> "a" * 8
    assert lzf_decompress(bytes([0]) + b"a" + bytes([5 << 5, 0]), 8) == b"a" * 8
    # long match: code 7 + extra byte 3 -> length 12
    assert lzf_decompress(bytes([0]) + b"z" + bytes([7 << 5, 3, 0]), 13) == b"z" * 13


def test_lzf_rejects_corrupt_streams():
    with pytest.raises(FormatError, match="before the start"):
        lzf_decompress(bytes([0]) + b"a" + bytes([0x20, 5]), 4)
    with pytest.raises(FormatError, match="truncated"):
        lzf_decompress(bytes([4]) + b"ab", 5)
    with pytest.raises(FormatError, match="more than the announced"):
        lzf_decompress(bytes([2]) + b"abc", 2)
    with pytest.raises(FormatError, match="expands to 3 bytes"):
        lzf_decompress(bytes([2]) + b"abc", 10)


def test_lzf_round_trip_compresses_repetitive_data(rng):
    for data in (
        b"x",
        rng.integers(0, 3, 20000).astype(np.uint8).tobytes(),
        np.arange(5000, dtype=np.float32).tobytes(),
        rng.bytes(3000),
    ):
        comp = lzf_compress(data)
        assert lzf_decompress(comp, len(data)) == data
    assert len(lzf_compress(b"abcd" * 1000)) < 100


# PCD ------------------------------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_written_by_mapqual_is_read_by_open3d(tmp_path, rng, encoding):
    pts = _pts(rng)
    col = rng.integers(0, 256, (len(pts), 3)).astype(np.uint8)
    f = tmp_path / f"c_{encoding}.pcd"
    fields = {
        "intensity": rng.random(len(pts)).astype(np.float32),
        "red": col[:, 0],
        "green": col[:, 1],
        "blue": col[:, 2],
    }
    write_cloud(f, pts, fields, encoding=encoding)
    pc = o3d.io.read_point_cloud(str(f))
    # open3d parses ascii float32 columns as double, without rounding them to float32
    np.testing.assert_allclose(np.asarray(pc.points), pts, rtol=1e-8 if encoding == "ascii" else 0, atol=0)
    np.testing.assert_array_equal(np.round(np.asarray(pc.colors) * 255).astype(np.uint8), col)
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.points, pts)
    np.testing.assert_array_equal(st.fields["intensity"], fields["intensity"])
    np.testing.assert_array_equal(st.fields["green"], col[:, 1])
    assert "provenance" in f.read_bytes()[:2000].decode("ascii", "replace")


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_written_by_open3d_is_read(tmp_path, rng, encoding):
    pts = _pts(rng)
    col = rng.integers(0, 256, (len(pts), 3))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(col / 255.0)
    f = tmp_path / "o.pcd"
    o3d.io.write_point_cloud(
        str(f), pc, write_ascii=encoding == "ascii", compressed=encoding == "binary_compressed"
    )
    assert f"DATA {encoding}".encode() in f.read_bytes()[:400]
    st = read_cloud(f)[0]
    np.testing.assert_allclose(st.points, pts, rtol=0, atol=1e-6 if encoding == "ascii" else 0)
    np.testing.assert_array_equal(st.fields["red"], col[:, 0])
    np.testing.assert_array_equal(st.fields["blue"], col[:, 2])


def test_pcd_ascii_header_fields_counts_viewpoint_and_nan(tmp_path):
    text = (
        "# hand-written\nVERSION 0.7\nFIELDS x y z normal _ label\nSIZE 4 4 4 4 1 2\nTYPE F F F F U U\n"
        "COUNT 1 1 1 3 1 1\nWIDTH 2\nHEIGHT 2\nVIEWPOINT 1 2 3 0 0 0 1\nPOINTS 4\nDATA ascii\n"
        "1 2 3 0 0 1 9 7\nnan nan nan 0 0 1 9 8\n4 5 6 1 0 0 9 9\n-1 -2 -3.5 0 1 0 9 10\n"
    )
    f = tmp_path / "h.pcd"
    f.write_text(text)
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.points, [[1, 2, 3], [4, 5, 6], [-1, -2, -3.5]])
    assert st.dropped == {"non_finite": 1}
    np.testing.assert_array_equal(st.fields["normal"], [[0, 0, 1], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(st.fields["label"], [7, 9, 10])
    assert st.fields["label"].dtype == np.uint16 and "_" not in st.fields
    # VIEWPOINT tx ty tz qw qx qy qz with q = (w=0, x=0, y=0, z=1): rotation of pi about z
    np.testing.assert_allclose(
        st.transform, [[-1, 0, 0, 1], [0, -1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], atol=1e-12
    )


def _binary_pcd(n, rng):
    rec = np.zeros(
        n,
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("ring", "<u2"), ("pad", "u1", (2,)), ("t", "<f8")],
    )
    for a in "xyz":
        rec[a] = rng.normal(size=n)
    rec["ring"] = rng.integers(0, 16, n)
    rec["t"] = rng.random(n)
    head = (
        f"VERSION 0.7\nFIELDS x y z ring _ t\nSIZE 4 4 4 2 1 8\nTYPE F F F U U F\nCOUNT 1 1 1 1 2 1\n"
        f"WIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA binary\n"
    )
    return head.encode() + rec.tobytes(), rec


def test_pcd_binary_hand_built_layout(tmp_path, rng):
    raw, rec = _binary_pcd(40, rng)
    f = tmp_path / "b.pcd"
    f.write_bytes(raw)
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.points, np.stack([rec[a] for a in "xyz"], axis=1).astype(np.float64))
    np.testing.assert_array_equal(st.fields["ring"], rec["ring"])
    np.testing.assert_array_equal(st.fields["t"], rec["t"])


def test_pcd_binary_truncated_is_refused(tmp_path, rng):
    raw, _ = _binary_pcd(40, rng)
    f = tmp_path / "cut.pcd"
    f.write_bytes(raw[:-7])
    with pytest.raises(FormatError, match=r"cut\.pcd.*binary data is truncated"):
        read_cloud(f)


def test_pcd_compressed_with_wrong_size_is_refused(tmp_path, rng):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(_pts(rng, 100)))
    f = tmp_path / "z.pcd"
    o3d.io.write_point_cloud(str(f), pc, compressed=True)
    raw = f.read_bytes()
    at = raw.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    comp, size = struct.unpack_from("<II", raw, at)
    assert size == 100 * 12
    bad = tmp_path / "wrong_size.pcd"
    bad.write_bytes(raw[:at] + struct.pack("<II", comp, size + 12) + raw[at + 8 :])
    with pytest.raises(FormatError, match=r"wrong_size\.pcd.*uncompressed size 1212"):
        read_cloud(bad)
    cut = tmp_path / "cut_z.pcd"
    cut.write_bytes(raw[: at + 8 + comp // 2])
    with pytest.raises(FormatError, match=r"cut_z\.pcd.*truncated"):
        read_cloud(cut)


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_multi_count_and_integer_fields_round_trip(tmp_path, rng, encoding):
    pts = _pts(rng, 64)
    normals = rng.normal(size=(64, 3)).astype(np.float32)
    label = rng.integers(-5, 5, 64).astype(np.int16)
    stamp = rng.integers(0, 2**40, 64).astype(np.uint64)
    f = tmp_path / "m.pcd"
    write_cloud(f, pts, {"normal": normals, "label": label, "stamp": stamp}, encoding=encoding)
    # the header ends at DATA; the first comment line holds the (possibly long) command line
    raw = f.read_bytes()
    head = raw[: raw.index(b"\nDATA ") + 1].decode("ascii", "replace")
    assert (
        "FIELDS x y z normal label stamp" in head
        and "COUNT 1 1 1 3 1 1" in head
        and "TYPE F F F F I U" in head
    )
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.fields["normal"], normals)
    np.testing.assert_array_equal(st.fields["label"], label)
    np.testing.assert_array_equal(st.fields["stamp"], stamp)
    np.testing.assert_allclose(np.asarray(o3d.io.read_point_cloud(str(f)).points), pts, rtol=1e-8)


def test_pcd_bad_headers(tmp_path):
    f = tmp_path / "bad.pcd"
    f.write_text(
        "VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2\n"
    )
    with pytest.raises(FormatError, match="no 'z' field"):
        read_cloud(f)
    f.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n")
    with pytest.raises(FormatError, match="FIELDS/SIZE/TYPE/COUNT disagree"):
        read_cloud(f)
    f.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nPOINTS 3\nDATA ascii\n1 2 3\n")
    with pytest.raises(FormatError, match="1 rows .* 3 points"):
        read_cloud(f)
    f.write_text("VERSION 0.7\nFIELDS x y z\n")
    with pytest.raises(FormatError, match="no DATA line"):
        read_cloud(f)


# PLY ------------------------------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_cloud_round_trip_with_open3d_cross_check(tmp_path, rng, encoding):
    pts = rng.normal(size=(300, 3))  # float64 values: written as double, exactly
    fields = {
        "intensity": rng.random(300).astype(np.float32),
        "ring": rng.integers(0, 64, 300).astype(np.uint16),
    }
    f = tmp_path / f"p_{encoding}.ply"
    write_cloud(f, pts, fields, encoding=encoding)
    np.testing.assert_array_equal(np.asarray(o3d.io.read_point_cloud(str(f)).points), pts)
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.points, pts)
    np.testing.assert_array_equal(st.fields["ring"], fields["ring"])
    assert st.fields["ring"].dtype == np.uint16
    np.testing.assert_array_equal(st.fields["intensity"], fields["intensity"])
    _, comments = read_ply(f)
    assert any(c.startswith("mapqual provenance {") for c in comments)


def test_ply_big_endian_hand_built_with_faces(tmp_path):
    v = np.array(
        [(0, 0, 0, 7), (1, 0, 0, 8), (0, 1, 0, 9), (0, 0, 1, 10)],
        dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("c", ">i2")],
    )
    faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3, 1)]  # lists of varying length
    body = v.tobytes() + b"".join(struct.pack(">B", len(f)) + struct.pack(f">{len(f)}i", *f) for f in faces)
    head = (
        "ply\nformat binary_big_endian 1.0\ncomment hand made\nelement vertex 4\nproperty float x\nproperty "
        "float y\nproperty float z\nproperty short c\nelement face 3\nproperty list uchar int "
        "vertex_indices\nend_header\n"
    )
    f = tmp_path / "be.ply"
    f.write_bytes(head.encode() + body)
    elements, comments = read_ply(f)
    assert comments == ["hand made"]
    np.testing.assert_array_equal(elements["vertex"]["c"], [7, 8, 9, 10])
    assert [list(x) for x in elements["face"]["vertex_indices"]] == [list(x) for x in faces]
    st = read_cloud(f)[0]
    np.testing.assert_array_equal(st.points, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_ply_errors(tmp_path):
    f = tmp_path / "t.ply"
    f.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float "
        "z\nend_header\n1 2 3\n4 5 6\n"
    )
    with pytest.raises(FormatError, match="announces 3 rows but the file ends after 2"):
        read_cloud(f)
    f.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float "
        b"y\nproperty float z\nend_header\n" + b"\0" * 20
    )
    with pytest.raises(FormatError, match="truncated: 20 of 36 bytes"):
        read_cloud(f)
    f.write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float q\nend_header\n1 2\n"
    )
    with pytest.raises(FormatError, match="no vertex element with x, y, z"):
        read_cloud(f)
    f.write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n1\n")
    with pytest.raises(FormatError, match="line 4: bad PLY property"):
        read_cloud(f)


# API ------------------------------------------------------------------------------------
def test_empty_and_unknown_files(tmp_path):
    for name in ("e.pcd", "e.ply", "e.las", "e.ptx", "e.xyz"):
        (tmp_path / name).write_bytes(b"")
        with pytest.raises(FormatError, match=rf"{name}: file is empty"):
            read_cloud(tmp_path / name)
    (tmp_path / "a.foo").write_text("1 2 3\n")
    with pytest.raises(FormatError, match="unknown point-cloud file type '.foo'"):
        read_cloud(tmp_path / "a.foo")
    with pytest.raises(FormatError, match="no such file"):
        read_cloud(tmp_path / "missing.pcd")


def test_describe_cloud_and_merged_points(tmp_path, rng):
    a, b = _pts(rng, 30), _pts(rng, 20) + 100
    f = tmp_path / "two.pts"
    write_stations(f, [Station(a, {"intensity": np.ones(30)}), Station(b, {"intensity": np.zeros(20)})])
    d = describe_cloud(f)
    both = np.concatenate([a, b])
    assert d["points"] == 50 and len(d["stations"]) == 2 and d["format"] == "pts"
    np.testing.assert_allclose(d["bbox"]["min"], both.min(axis=0))
    np.testing.assert_allclose(d["bbox"]["max"], both.max(axis=0))
    assert "intensity" in d["fields"]
    np.testing.assert_array_equal(read_points(f), both)
    json.dumps(d)  # JSON-ready
    assert json.loads((tmp_path / "two.pts.json").read_text())["producer"] == "mapqual"


def test_failed_write_leaves_nothing(tmp_path, rng):
    f = tmp_path / "x.pcd"
    with pytest.raises(FormatError, match="cannot be stored"):
        write_cloud(f, _pts(rng, 5), {"name": np.array(list("abcde"))})
    assert list(tmp_path.iterdir()) == []
