"""The kinds table: every reader's suffixes are in it, content decides the shared ones,
`mapqual info`, the scan-source registry, the reference builder and `read_map` all ask it."""

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.grid import VoxelGrid
from mapqual.formats import kinds
from mapqual.formats.kinds import KINDS, detect

SNIFFED = {".ply": {"mesh", "cloud"}, ".mcap": {"scanlog", "bag"}}  # documented in formats/kinds.py


def test_cloud_reader_suffixes_are_the_tables():
    from mapqual.formats.clouds import reader

    assert set(KINDS["cloud"].suffixes) == set(reader._SUFFIXES)
    assert set(reader._SUFFIXES.values()) <= set(reader._FORMATS)  # every suffix names a real format
    for suffix in KINDS["cloud"].suffixes:
        assert reader.cloud_format(f"x{suffix}") == kinds.CLOUD_SUFFIX_FORMATS[suffix]
    assert ".asc" in KINDS["cloud"].suffixes
    for fmt in kinds.CLOUD_FORMATS.values():  # each row names functions that exist
        assert callable(kinds.load(fmt.reader)) and callable(kinds.load(fmt.writer)), fmt.name
        assert fmt.pose is None or callable(kinds.load(fmt.pose)), fmt.name
        assert reader.cloud_format("x", format=fmt.name) == fmt.name


def test_mesh_octomap_and_source_suffixes_are_in_the_table():
    from mapqual.formats.clouds import meshes
    from mapqual.formats.sources import folder_source

    assert set(KINDS["mesh"].suffixes) == set(meshes._READERS)
    assert set(KINDS["octomap"].suffixes) == {".ot", ".bt"}
    assert set(kinds.MAP_SUFFIXES) == set(KINDS["octomap"].suffixes) | set(KINDS["grid"].suffixes)
    assert set(folder_source.CLOUD_FILE_SUFFIXES) <= set(KINDS["cloud"].suffixes)
    for suffix in (".bag", ".db3", ".mcap"):
        assert suffix in KINDS["bag"].suffixes
    assert set(KINDS["graph"].suffixes) == {".graph", ".log"}


def test_no_suffix_has_two_kinds_unless_content_decides():
    owners: dict[str, set] = {}
    for k in KINDS.values():
        assert len(set(k.suffixes)) == len(k.suffixes), k.name
        assert all(s == s.lower() and s.startswith(".") for s in k.suffixes), k.name
        for s in k.suffixes:
            owners.setdefault(s, set()).add(k.name)
    shared = {s: names for s, names in owners.items() if len(names) > 1}
    assert shared == SNIFFED
    for suffix, names in shared.items():
        sniffing = [k for k in KINDS.values() if k.name in names and k.sniff is not None]
        assert len(sniffing) == 1 and sniffing[0].sniff[0] == suffix  # one decides, the other is the fallback


def test_every_named_function_exists():
    for k in KINDS.values():
        assert k.describer is not None, k.name
        for spec in (k.reader, k.describer, k.opener, k.sniff[1] if k.sniff else None):
            if spec is not None:
                assert callable(kinds.load(spec)), spec
    from mapqual.formats.sources.registry import OPENERS

    assert set(OPENERS) == {"scanlog", "bag", "graph", "folder", "cloud"}
    assert kinds.load("mapqual.formats.no_such_module:f") is None


def test_importing_the_table_imports_no_reader():
    code = (
        "import json, sys, mapqual.formats.kinds; "
        "print(json.dumps([m for m in sys.modules if m.startswith('mapqual.formats.') or m == 'numpy']))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    data = {"mapqual.formats.kinds", "mapqual.formats.clouds", "mapqual.formats.clouds.cloud_formats"}
    assert set(json.loads(out)) == data  # the table and its leaf only: no reader, not even numpy


def test_content_decides_ply_and_mcap(tmp_path):
    from mapqual.formats.recordings.scanlog import write_scanlog

    mesh = tmp_path / "m.ply"
    mesh.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nelement face 1\nend_header\n")
    cloud = tmp_path / "c.PLY"
    cloud.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nelement face 0\nend_header\n"
    )
    assert detect(mesh) == "mesh" and detect(cloud) == "cloud"
    assert detect(mesh, ("cloud",)) == "cloud" and detect(cloud, ("mesh",)) is None
    log = write_scanlog(tmp_path / "s.mcap", [])
    other = tmp_path / "b.mcap"
    other.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    assert detect(log) == "scanlog" and detect(other) == "bag"
    assert detect(tmp_path / "x.weird") is None
    (tmp_path / "ros2").mkdir()
    (tmp_path / "ros2" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert detect(tmp_path / "ros2") == "bag" and detect(tmp_path) == "folder"
    assert detect(tmp_path, ("mesh", "cloud")) is None


def test_info_describes_an_asc_cloud(tmp_path):
    from mapqual_cli.main import cli

    pts = np.array([[0.5, -1.25, 2.0], [3.0, 4.0, -5.5], [1.0, 1.0, 1.0], [-2.0, 0.0, 0.25]])
    p = tmp_path / "scan.asc"
    p.write_text("".join(f"{x} {y} {z}\n" for x, y, z in pts))
    r = CliRunner().invoke(cli, ["info", str(p), "--json"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["kind"] == "cloud" and d["format"] == "xyz" and d["points"] == 4
    assert d["bbox"] == {"min": pts.min(axis=0).tolist(), "max": pts.max(axis=0).tolist()}
    r = CliRunner().invoke(cli, ["info", str(p)], catch_exceptions=False)  # and the human tables
    assert r.exit_code == 0 and "cloud: " in r.stdout and "scan.asc" in r.stdout


def test_reference_sources_ask_the_table(tmp_path):
    from mapqual.formats.clouds.reference_sources import reference_from_path, source_kind

    (tmp_path / "a.asc").write_text("0 0 0\n0.25 0.25 0.25\n")
    (tmp_path / "m.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nelement face 2\nend_header\n")
    assert source_kind(tmp_path / "a.asc") == "cloud" and source_kind(tmp_path / "m.ply") == "mesh"
    assert source_kind(tmp_path) == "world"
    (tmp_path / "x.bt").write_bytes(b"")
    with pytest.raises(FormatError, match=r"x\.bt: unknown reference source type '\.bt'; expected a mesh"):
        source_kind(tmp_path / "x.bt")
    with pytest.raises(FormatError, match="no such file"):
        source_kind(tmp_path / "gone.stl")
    grid = reference_from_path(tmp_path / "a.asc", 0.1)
    assert grid.metadata["reference"]["kind"] == "clouds" and int(np.count_nonzero(grid.values)) == 2


def _grid():
    v = np.full((2, 2, 2), np.nan, np.float32)
    v[0, 0, 0], v[1, 1, 1] = 2.0, -1.0
    return VoxelGrid(v, 0.1, np.array([32768, 32768, 32768]), kind="logodds")


def test_read_map_reads_every_map_file(tmp_path):
    from mapqual.formats.octomap.tree_files import write_bt, write_ot
    from mapqual.formats.products.grid_npz import save_grid_npz
    from mapqual.formats.products.maps import read_map

    g = _grid()
    save_grid_npz(g, tmp_path / "m.npz")
    write_ot(tmp_path / "m.ot", g)
    write_bt(tmp_path / "m.BT", g)
    for name in ("m.npz", "m.ot", "m.BT"):
        m = read_map(tmp_path / name)
        assert detect(tmp_path / name) in kinds.MAP_KINDS
        assert np.array_equal(m.origin_key, g.origin_key) and np.array_equal(m.known, g.known), name
        assert np.array_equal(m.occupied(), g.occupied()), name


def test_read_map_errors_name_the_option(tmp_path):
    from mapqual.formats.octomap.tree_files import write_ot
    from mapqual.formats.products.maps import map_suffix, read_map

    (tmp_path / "m.txt").write_text("0 0 0\n")
    with pytest.raises(FormatError, match=r"^--map \S+m\.txt: unknown map format '\.txt'; expected \.ot"):
        read_map(tmp_path / "m.txt", option="--map")
    with pytest.raises(FormatError, match=r"^\S+m\.txt: unknown map format"):
        map_suffix(tmp_path / "m.txt")
    from mapqual.core.quality.cuboids import extract_cuboids
    from mapqual.formats.products.cuboid_file import save_cuboids

    ref = VoxelGrid(np.ones((4, 4, 4), np.float32), 0.1, np.array([32768] * 3), kind="binary")
    rec = VoxelGrid(np.full((4, 4, 4), 0.3, np.float32), 0.1, np.array([32768] * 3), kind="probability")
    save_cuboids(extract_cuboids(rec, ref, 0.2), tmp_path / "c.npz")
    with pytest.raises(ConfigError, match=r"--map \S+c\.npz: is a cuboids file"):
        read_map(tmp_path / "c.npz", option="--map")
    p = write_ot(tmp_path / "t.ot", _grid())
    p.write_bytes(p.read_bytes() + b"\0" * 8)
    warnings: list[str] = []
    read_map(p, option="--map", warn=warnings.append)
    assert len(warnings) == 1 and "t.ot: 8 bytes after the OctoMap tree ignored" in warnings[0]
