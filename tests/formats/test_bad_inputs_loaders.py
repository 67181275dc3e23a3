"""Bad input to the file loaders: one `MapqualError` naming the file and the problem, never
a Python exception (ValueError, AttributeError, IndexError, UnicodeDecodeError, YAML errors)."""

import json

import numpy as np
import pytest

from mapqual.core.base.errors import BagError, ConfigError, FormatError, MapqualError
from mapqual.core.base.grid import VoxelGrid
from mapqual.core.stats.viewpoint_stats import ViewpointStats
from mapqual.formats.files.text_file import read_json_file, read_text_file
from mapqual.formats.products.grid_npz import load_grid_npz, save_grid_npz
from mapqual.formats.products.stats_file import load_stats_npz, read_table, save_stats_npz
from mapqual.formats.products.study_table import read_table_csv, write_table_csv

PNG = (
    b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x01\x00\x00\x00\x01\x08\x02\x00\x00\x00"
    b"\x90wS\xde\xff\xfe"
)


def _npz_dict(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# ------------------------------------------------------------------------------ grid .npz
@pytest.fixture
def grid_arrays(tmp_path):
    v = np.full((4, 5, 6), np.nan, np.float32)
    v[1:3, 1:4, 2:5] = 0.8
    g = VoxelGrid(v, 0.1, [32760, 32761, 32762], kind="probability", frame_id="map", metadata={"source": "t"})
    return _npz_dict(save_grid_npz(g, tmp_path / "good.npz"))


def _write_grid(tmp_path, arrays, name="bad.npz", **changes):
    d = {**arrays, **changes}
    d = {k: v for k, v in d.items() if v is not None}
    path = tmp_path / name
    np.savez_compressed(path, **d)
    return path


def _meta(arrays, **changes):
    m = json.loads(str(arrays["meta"]))
    m.update(changes)
    return np.array(json.dumps(m))


@pytest.mark.parametrize(
    "changes, problem",
    [
        ({"origin_key": np.array([1, 2])}, r"grid 'origin_key' must be 3 integer OctoMap keys.*shape \(2,\)"),
        (
            {"origin_key": np.array([[32760, 32761, 32762]])},
            r"grid 'origin_key' must be 3 integer OctoMap keys.*shape \(1, 3\)",
        ),
        (
            {"origin_key": np.array([32760.5, 32761, 32762])},
            r"grid 'origin_key' must be 3 integer OctoMap keys",
        ),
        ({"origin_key": np.array(["a", "b", "c"])}, r"grid 'origin_key' must be 3 integer OctoMap keys"),
        ({"meta": np.array("[1, 2]")}, r"grid metadata 'meta' must be a JSON object; got a list"),
        ({"meta": np.array("not json{")}, r"grid metadata 'meta' is not valid JSON"),
        ({"meta": np.array([1.0, 2.0])}, r"grid metadata 'meta' must be a JSON string"),
        (
            {"values": np.zeros((162, 162), np.float32)},
            r"grid values must be 3D \(nx, ny, nz\); got shape \(162, 162\)",
        ),
        ({"values": np.array([["a"]])}, r"grid 'values' must be a numeric array"),
        ({"res": np.float64(0)}, r"grid resolution must be a positive finite length in metres; got 0\.0"),
        ({"res": np.float64(-0.1)}, r"grid resolution must be a positive finite length in metres; got -0\.1"),
        ({"res": np.float64(np.nan)}, r"grid resolution must be a positive finite length in metres; got nan"),
        ({"res": np.array([0.1, 0.2])}, r"grid 'res' must be one number"),
        ({"res": np.array("0.1")}, r"grid 'res' must be one number"),
        ({"origin_key": np.array([-100000, 0, 0])}, r"voxel keys outside OctoMap's key range"),
        (
            {"origin_key": np.array([65534, 0, 0])},
            r"voxel keys outside OctoMap's key range.*shape \[4, 5, 6\]",
        ),
    ],
)
def test_malformed_grid_names_file_and_problem(tmp_path, grid_arrays, changes, problem):
    path = _write_grid(tmp_path, grid_arrays, **changes)
    with pytest.raises(FormatError, match=r"bad\.npz: " + problem):
        load_grid_npz(path)


def test_grid_kind_error_from_voxelgrid_is_prefixed_with_the_file(tmp_path, grid_arrays):
    path = _write_grid(tmp_path, grid_arrays, meta=_meta(grid_arrays, kind="foo"))
    with pytest.raises(FormatError, match=r"bad\.npz: grid kind 'foo'; expected one of"):
        load_grid_npz(path)
    path = _write_grid(tmp_path, grid_arrays, meta=_meta(grid_arrays, kind=3))
    with pytest.raises(FormatError, match=r"bad\.npz: grid kind must be a string; got 3"):
        load_grid_npz(path)


def test_grid_loader_still_accepts_valid_edge_cases(tmp_path, grid_arrays):
    g = load_grid_npz(tmp_path / "good.npz")
    assert g.shape == (4, 5, 6) and g.res == 0.1 and g.metadata["source"] == "t"
    # the block may touch both ends of the key range; int32 keys and integral float keys are fine
    for key in (np.array([0, 0, 0], np.int32), np.array([65532.0, 65531.0, 65530.0])):
        h = load_grid_npz(_write_grid(tmp_path, grid_arrays, "edge.npz", origin_key=key))
        np.testing.assert_array_equal(h.origin_key, key.astype(np.int64))
        assert h.origin_key.dtype == np.int64


def test_cli_prints_one_error_line_for_a_bad_grid(tmp_path, grid_arrays, capsys):
    from mapqual_cli.main import main

    path = _write_grid(tmp_path, grid_arrays, "okey2.npz", origin_key=np.array([1, 2]))
    with pytest.raises(SystemExit) as exc:
        main(["info", str(path)])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("mapqual: error: ") and "okey2.npz" in lines[0]


# ------------------------------------------------------------------------------ stats .npz
@pytest.fixture
def stats_arrays(tmp_path, rng):
    vs = ViewpointStats(cuboid=0.5, sectors=16, max_range=9.0)
    o = np.zeros(3)
    vs.update_points(o, rng.uniform(-2, 2, (200, 3)))
    return _npz_dict(save_stats_npz(vs.result(), tmp_path / "good_stats.npz"))


def _stats_meta(arrays, drop=(), **changes):
    m = json.loads(str(arrays["meta"]))
    m.update(changes)
    for k in drop:
        m.pop(k)
    return np.array(json.dumps(m))


@pytest.mark.parametrize(
    "make, problem",
    [
        (
            lambda a: {"origin_cell": np.array([1, 2])},
            r"'origin_cell' must be 3 integer cell indices.*shape \(2,\)",
        ),
        (lambda a: {"meta": np.array("[1, 2]")}, r"stats metadata 'meta' must be a JSON object; got a list"),
        (lambda a: {"meta": np.array("{oops")}, r"stats metadata 'meta' is not valid JSON"),
        (
            lambda a: {"cuboid": np.float64(0)},
            r"'cuboid' must be a positive finite length in metres; got 0\.0",
        ),
        (lambda a: {"cuboid": np.array([0.5, 0.5])}, r"'cuboid' must be one number"),
        (lambda a: {"meta": _stats_meta(a, drop=("sectors",))}, r"stats metadata lacks 'sectors'"),
        (
            lambda a: {"meta": _stats_meta(a, sectors=100)},
            r"stats metadata 'sectors' must be an integer in \[1, 64\]; got 100",
        ),
        (
            lambda a: {"meta": _stats_meta(a, sectors="many")},
            r"stats metadata 'sectors' must be an integer in \[1, 64\]",
        ),
        (lambda a: {"meta": _stats_meta(a, max_range="far")}, r"bad value in the stats metadata"),
        (
            lambda a: {"meta": _stats_meta(a, max_range=-1)},
            r"stats metadata 'max_range' must be a positive finite length",
        ),
        (
            lambda a: {"meta": _stats_meta(a, scans=-2)},
            r"stats metadata 'scans' must be an integer >= 0; got -2",
        ),
        (lambda a: {"sum_u": a["sum_u"][..., :2]}, r"inconsistent array shapes in \['sum_u'\]"),
        (lambda a: {"r_min": a["r_min"].astype(str)}, r"non-numeric arrays \['r_min'\]"),
    ],
)
def test_malformed_stats_file_names_file_and_problem(tmp_path, stats_arrays, make, problem):
    path = tmp_path / "bad_stats.npz"
    np.savez_compressed(path, **{**stats_arrays, **make(stats_arrays)})
    with pytest.raises(FormatError, match=r"bad_stats\.npz: " + problem):
        load_stats_npz(path)


def test_stats_loader_accepts_integers_written_as_strings(tmp_path, stats_arrays):
    path = tmp_path / "s.npz"
    np.savez_compressed(path, **{**stats_arrays, "meta": _stats_meta(stats_arrays, scans="1", sectors=16.0)})
    g = load_stats_npz(path)
    assert (g.scans, g.sectors) == (1, 16)


# ------------------------------------------------------------------------------ CSV tables
def _table(tmp_path, n=50):
    cols = {
        "cuboid_id": np.arange(n),
        "x": np.linspace(0, 1, n),
        "name": np.array([f"c{i}" for i in range(n)]),
    }
    return write_table_csv(cols, tmp_path / "cuboids.csv", {"format": "test", "cuboid": 1.0})


def test_csv_cut_mid_line_names_file_and_line(tmp_path):
    path = _table(tmp_path)
    lines = path.read_bytes().splitlines(keepends=True)
    # keep the header and 10 rows, then the start of the 11th row (file line 12)
    assert lines[11].startswith(b"10,")
    path.write_bytes(b"".join(lines[:11]) + lines[11][:1])
    with pytest.raises(
        FormatError, match=r"cuboids\.csv: line 12 has 1 fields, the header has 3 \(truncated file\?\)"
    ):
        read_table_csv(path)
    with pytest.raises(FormatError, match=r"cuboids\.csv: line 12 has 1 fields"):
        read_table(path)  # the typed reader used by test-indicators / train-predictor


def test_csv_cut_inside_the_last_field_is_caught_by_the_missing_newline(tmp_path):
    path = _table(tmp_path)
    raw = path.read_bytes()
    path.write_bytes(raw[: raw.rindex(b"c49") + 2])  # "...,c4" - right field count, wrong value
    with pytest.raises(
        FormatError, match=r"cuboids\.csv: line 51 does not end with a newline.*truncated file"
    ):
        read_table_csv(path)


def test_csv_row_with_extra_fields_and_untagged_hand_written_tables(tmp_path):
    p = tmp_path / "hand.csv"
    p.write_text("a,b\n1,2\n\n3,4,5\n")
    with pytest.raises(FormatError, match=r"hand\.csv: line 4 has 3 fields, the header has 2"):
        read_table_csv(p)
    p.write_text("a,b\n1,2\n\n3,4")  # no mapqual tag: blank lines and a missing final newline are fine
    cols, meta = read_table_csv(p)
    assert cols == {"a": ["1", "3"], "b": ["2", "4"]} and meta == {}
    cols, meta = read_table_csv(_table(tmp_path))
    assert len(cols["x"]) == 50 and meta["cuboid"] == 1.0


def test_csv_binary_file_and_bad_metadata_line(tmp_path):
    p = tmp_path / "image.csv"
    p.write_bytes(PNG)
    with pytest.raises(FormatError, match=r"image\.csv: not a UTF-8 text file"):
        read_table_csv(p)
    p.write_text('# mapqual: [1, 2]\na\n1\n')
    with pytest.raises(
        FormatError, match=r"image\.csv: the '# mapqual:' metadata on line 1 must be a JSON object"
    ):
        read_table_csv(p)
    p.write_text('# mapqual: {"a": \na\n1\n')
    with pytest.raises(
        FormatError, match=r"image\.csv: the '# mapqual:' metadata on line 1 is not valid JSON"
    ):
        read_table_csv(p)


def test_parquet_with_damaged_metadata(tmp_path):
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    from mapqual.formats.products.study_table import read_table_parquet

    t = pa.table({"a": [1, 2]}).replace_schema_metadata({"mapqual": "{not json"})
    pq.write_table(t, tmp_path / "t.parquet")
    with pytest.raises(FormatError, match=r"t\.parquet: the 'mapqual' schema metadata is not valid JSON"):
        read_table_parquet(tmp_path / "t.parquet")


# ------------------------------------------------------------------------------ ROS 2 bag folders
@pytest.mark.parametrize(
    "content, problem",
    [
        (b"garbage: [\n", r"not valid YAML at line 2, column 1"),
        (b"- 1\n- 2\n", r"not ROS 2 bag metadata \(expected a YAML mapping; got a list\)"),
        (b"", r"empty file"),
        (b"foo: 1\n", r"not ROS 2 bag metadata \(no 'rosbag2_bagfile_information' mapping\)"),
        (PNG, r"not a UTF-8 text file"),
    ],
)
def test_ros2_bag_folder_with_damaged_metadata(tmp_path, content, problem):
    from mapqual.formats.recordings.bags import describe_bag, open_bag
    from mapqual.formats.sources.registry import IngestOptions, open_scan_source

    bag = tmp_path / "run"
    bag.mkdir()
    (bag / "metadata.yaml").write_bytes(content)
    (bag / "run_0.mcap").write_bytes(b"")
    match = r"run[/\\]metadata\.yaml: " + problem
    with pytest.raises(BagError, match=match):
        open_bag(bag)
    with pytest.raises(BagError, match=match):
        describe_bag(bag)  # mapqual info
    with pytest.raises(BagError, match=match):
        open_scan_source(bag, IngestOptions())  # mapqual build-map / ingest


# ------------------------------------------------------------------------------ text / JSON files
def test_read_text_and_json_file_errors(tmp_path):
    png = tmp_path / "some.png"
    png.write_bytes(PNG)
    with pytest.raises(FormatError, match=r"some\.png: not a UTF-8 text file; expected a pairs file"):
        read_text_file(png, "pairs file")
    with pytest.raises(ConfigError, match=r"some\.png: not a UTF-8 text file"):
        read_text_file(png, "pairs file", ConfigError)
    with pytest.raises(FormatError, match=r"nothere\.txt: waypoint file not found"):
        read_text_file(tmp_path / "nothere.txt", "waypoint file")
    with pytest.raises(FormatError, match=r"is a folder; expected a text file"):
        read_text_file(tmp_path)
    (tmp_path / "ok.txt").write_bytes(b"\xef\xbb\xbfa b\n")
    assert read_text_file(tmp_path / "ok.txt") == "a b\n"
    s = tmp_path / "summary.json"
    for text, problem in (
        ("", r"not valid JSON at line 1, column 1.*\(empty or truncated file\?\)"),
        ('{"a": [1, 2', r"not valid JSON.*\(empty or truncated file\?\)"),
        ("{'a': 1}", r"not valid JSON at line 1, column 2"),
        ("[1]", r"expected a JSON object in this eval-metrics summary; got a list"),
    ):
        s.write_text(text)
        with pytest.raises(FormatError, match=r"summary\.json: " + problem):
            read_json_file(s, "eval-metrics summary")
    s.write_text('{"a": 1}')
    assert read_json_file(s) == {"a": 1}


def test_world_folder_with_a_json_list(tmp_path):
    from mapqual.formats.sources.folder_source import describe_folder

    (tmp_path / "world.json").write_text("[1, 2]")
    with pytest.raises(FormatError, match=r"world\.json: expected a JSON object"):
        describe_folder(tmp_path)
    (tmp_path / "world.json").write_bytes(PNG)
    with pytest.raises(MapqualError, match=r"world\.json: not a UTF-8 text file"):
        describe_folder(tmp_path)


def test_csv_cut_at_a_line_end_is_caught_by_its_row_count(tmp_path):
    """A table cut exactly after a row still has whole rows and a final newline; the row
    count in its sidecar (or an older table's `# mapqual:` first line) tells it apart."""
    path = write_table_csv(
        {"a": np.arange(10.0), "b": np.arange(10)}, tmp_path / "t.csv", {"producer": "test"}
    )
    cols, meta = read_table_csv(path)
    assert len(cols["a"]) == 10 and meta["table_rows"] == 10 and meta["producer"] == "test"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:6]))  # column names, 5 rows; the sidecar still says 10
    with pytest.raises(
        FormatError, match=r"t\.csv: 5 rows, its sidecar t\.csv\.json announces 10 \(truncated file\?\)"
    ):
        read_table_csv(path)
    old = tmp_path / "old.csv"  # an older mapqual table: the record on a comment first line
    old.write_text('# mapqual: {"producer": "test", "table_rows": 10}\n' + "".join(lines[:6]))
    with pytest.raises(FormatError, match=r"old\.csv: 5 rows, the header announces 10 \(truncated file\?\)"):
        read_table_csv(old)
