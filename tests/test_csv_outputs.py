"""Every CSV mapqual writes opens in pandas with default arguments; its provenance is in the
sidecar NAME.csv.json; mapqual's older CSVs (a ``# mapqual: {json}`` first line) still read.

References: pandas' own CSV parser (default arguments), the counts the commands report in
their summaries and the other files they write (the stats grid's observed cells read with
plain numpy, the Parquet copy read with pyarrow, the world's --count), and hand-written
old-style tables.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.formats.files.ownership import check_replaceable, file_kind
from mapqual.formats.products.stats_file import read_table
from mapqual.formats.products.study_table import is_table_csv, read_table_csv, write_table_csv
from mapqual_cli import main as cli_main

pd = pytest.importorskip("pandas")
pq = pytest.importorskip("pyarrow.parquet")

# every CSV the pipeline below writes: (folder, name)
EXPECTED = {
    ("world", "placements.csv"),
    ("explore", "steps.csv"),
    ("metrics", "cuboids.csv"),
    ("stats", "stats.csv"),
    ("indicators", "dataset.csv"),
    ("indicators", "ratios.csv"),
    ("indicators", "tests.csv"),
    ("predictor", "r2.csv"),
    ("predictor", "importance.csv"),
    ("predictor", "spearman.csv"),
    ("predictor", "confusion.csv"),
    ("prediction", "predicted.csv"),
    ("nbv", "candidates_step0.csv"),
    ("degrade", "metrics.csv"),
    ("degrade", "curves.csv"),
    ("degrade", "precision_recall.csv"),
    ("degrade", "sensitivity.csv"),
    ("degrade", "sensitivity_rule.csv"),
    ("policies", "runs.csv"),
    ("policies", "curves.csv"),
    ("policies", "path_curves.csv"),
    ("policies", "tests.csv"),
    ("policies", "policy_table.csv"),
    ("policies", "alpha_sweep.csv"),
}


def run(args):
    try:
        cli_main.main(["-q", *args])
    except SystemExit as exc:
        assert exc.code == 0, args


def _tiny_reference(path, seed):
    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
    from mapqual.formats.products.grid_npz import save_grid_npz

    rng = np.random.default_rng(seed)
    v = np.zeros((8, 8, 8), np.float32)
    v[:, :, 0] = 1
    v[rng.random(v.shape) < 0.04] = 1
    save_grid_npz(VoxelGrid(v, 0.1, np.full(3, KEY_OFFSET), kind="binary"), path)
    return str(path)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """The quick demo (world, explore, map, reference, metrics, stats, indicators, predictor,
    prediction, plan-nbv, report), a tiny degrade-study with --csv and a tiny compare-policies."""
    root = tmp_path_factory.mktemp("csv")
    demo = root / "demo"
    run(["demo", "--quick", "-o", str(demo)])
    refs = [_tiny_reference(root / "a.npz", 1), _tiny_reference(root / "b.npz", 2)]
    study = ["--samples", "4", "--iterations", "12", "--cuboid", "0.4", "--seed", "3", "--no-plots"]
    run(["degrade-study", *refs, *study, "--serial", "--csv", "-o", str(demo / "degrade")])
    policies = ["--policies", "nobs,closest-frontier", "--noise-levels", "0", "--runs", "1"]
    policies += ["--alpha-sweep", "0,1", "--alpha", "1", "--max-goals", "2", "--discovered", "0.99"]
    run(
        [
            "compare-policies",
            "--world",
            str(demo / "world"),
            *policies,
            "--serial",
            "-o",
            str(demo / "policies"),
        ]
    )
    return demo


def _provenance(record) -> dict | None:
    queue = [record]
    while queue:
        item = queue.pop()
        if isinstance(item, dict):
            if str(item.get("producer", "")).startswith("mapqual") and isinstance(item.get("command"), str):
                return item
            queue.extend(v for v in item.values() if isinstance(v, dict))
    return None


def test_pandas_reads_every_csv_mapqual_writes_with_default_arguments(outputs):
    found = sorted(p for p in outputs.rglob("*.csv") if not any(q.startswith(".") for q in p.parts))
    assert {(p.parent.name, p.name) for p in found} == EXPECTED
    for path in found:
        frame = pd.read_csv(path)  # default arguments: the first line is the header
        side = json.loads(Path(str(path) + ".json").read_text())
        assert side["format"] == "mapqual-table" and side["table"] == path.name, path
        assert list(frame.columns) == side["columns"], path
        assert not str(frame.columns[0]).startswith("#") and "Unnamed" not in " ".join(
            map(str, frame.columns)
        )
        assert len(frame) == side["table_rows"], path
        prov = _provenance(side["meta"])
        assert prov is not None and prov["command"].split()[1:2] != [], path
        cols, meta = read_table_csv(path)  # mapqual's own reader agrees with pandas
        assert list(cols) == list(frame.columns) and meta["table_rows"] == len(frame)


def test_row_counts_are_what_the_commands_report(outputs):
    rows = {(p.parent.name, p.name): len(pd.read_csv(p)) for p in outputs.rglob("*.csv")}
    metrics = json.loads((outputs / "metrics" / "summary.json").read_text())
    assert rows["metrics", "cuboids.csv"] == metrics["counts"]["cuboids"]
    assert rows["metrics", "cuboids.csv"] == pq.read_table(outputs / "metrics" / "cuboids.parquet").num_rows
    with np.load(outputs / "stats" / "stats.npz") as z:
        observed = int((z["n_obs"] > 0).sum())
    assert rows["stats", "stats.csv"] == observed
    assert (
        rows["prediction", "predicted.csv"]
        == json.loads((outputs / "prediction" / "report.json").read_text())["cells"]
    )
    world = json.loads((outputs / "world" / "world.json").read_text())
    assert rows["world", "placements.csv"] == world["parameters"]["count"] == 3
    explore = json.loads((outputs / "explore" / "summary.json").read_text())
    assert rows["explore", "steps.csv"] == explore["goals"] + 1  # the start, then one row per goal
    degrade = json.loads((outputs / "degrade" / "summary.json").read_text())
    assert rows["degrade", "metrics.csv"] == degrade["rows"]
    assert rows["degrade", "metrics.csv"] == pq.read_table(outputs / "degrade" / "metrics.parquet").num_rows
    policies = json.loads((outputs / "policies" / "summary.json").read_text())
    assert rows["policies", "runs.csv"] == policies["runs"] == 3


def test_pandas_reads_numbers_and_missing_values_as_written(tmp_path):
    table = {
        "name": np.array(["a", "b,c", 'say "x"']),
        "v": np.array([0.1, np.nan, 1e-300]),
        "n": np.arange(3),
    }
    path = write_table_csv(table, tmp_path / "t.csv", {"provenance": {"producer": "mapqual", "command": "x"}})
    frame = pd.read_csv(path)
    assert list(frame["name"]) == ["a", "b,c", 'say "x"']
    assert frame["v"][0] == 0.1 and np.isnan(frame["v"][1]) and frame["v"][2] == 1e-300
    assert list(frame["n"]) == [0, 1, 2] and frame["n"].dtype.kind == "i"


def test_report_shows_the_provenance_of_csv_tables(outputs):
    html = (outputs / "report.html").read_text()
    for name in ("cuboids.csv", "stats.csv", "placements.csv", "ratios.csv", "predicted.csv"):
        assert f'<span class="note">({name},' in html, name  # its command, from the sidecar
    assert '<span class="note">(cuboids.csv.json,' not in html  # the sidecar is not a second record


OLD = (  # the first line of a table written by mapqual before the sidecar
    '# mapqual: {"producer": "mapqual 0.1 eval-metrics", "command": "mapqual eval-metrics m r -o x", '
    '"table_rows": 2}\n'
)


def test_older_tables_with_the_comment_line_still_read(tmp_path):
    from mapqual_cli.report.files import csv_meta
    from mapqual_cli.report.model import file_record

    old = tmp_path / "cuboids.csv"
    old.write_text(OLD + "cuboid_id,cov\n0,0.5\n1,\n")
    cols, meta = read_table_csv(old)
    assert cols == {"cuboid_id": ["0", "1"], "cov": ["0.5", ""]} and meta["table_rows"] == 2
    typed, _ = read_table(old)
    assert typed["cov"][0] == 0.5 and np.isnan(typed["cov"][1])
    assert file_kind(old) == "mapqual-table" and is_table_csv(old)
    check_replaceable(old, "-o", "mapqual-table")
    assert csv_meta(old)["command"] == "mapqual eval-metrics m r -o x"
    assert file_record(old).command == "mapqual eval-metrics m r -o x"
    old.write_text(OLD + "cuboid_id,cov\n0,0.5\n")  # one row, two announced
    with pytest.raises(FormatError, match=r"cuboids\.csv: 1 rows, the header announces 2"):
        read_table_csv(old)
    # a new table over the old one: header first, the record moves to the sidecar
    write_table_csv({"cuboid_id": np.arange(2)}, old, {"producer": "mapqual", "command": "mapqual y"})
    assert old.read_text().splitlines()[0] == "cuboid_id"
    assert csv_meta(old)["command"] == "mapqual y" and read_table_csv(old)[1]["table_rows"] == 2


def test_ownership_goes_by_the_sidecar(tmp_path):
    mine = write_table_csv({"a": np.arange(3)}, tmp_path / "t.csv", {"producer": "mapqual"})
    assert file_kind(mine) == "mapqual-table"
    check_replaceable(mine, "-o", "mapqual-table")
    theirs = tmp_path / "user.csv"
    theirs.write_text("a,b\n1,2\n")
    assert file_kind(theirs) is None  # no sidecar
    with pytest.raises(ConfigError, match=r"user\.csv: exists and was not written by mapqual"):
        check_replaceable(theirs, "-o", "mapqual-table")
    Path(str(theirs) + ".json").write_text(Path(str(mine) + ".json").read_text())
    assert file_kind(theirs) is None  # a mapqual sidecar naming other columns: not this table's
    mine.write_text("a,b\n1,2\n")  # someone wrote over mapqual's table
    assert file_kind(mine) is None
    foreign = tmp_path / "new.csv"  # nothing at the table's place, but someone's file at its sidecar's
    Path(str(foreign) + ".json").write_text('{"notes": "mine"}')
    with pytest.raises(ConfigError, match=r"new\.csv\.json exists and was not written by mapqual"):
        check_replaceable(foreign, "-o", "mapqual-table")
    check_replaceable(tmp_path / "free.csv", "-o", "mapqual-table")


def test_table_and_sidecar_are_published_together(tmp_path, monkeypatch):
    from mapqual.formats.products import study_table

    path = write_table_csv({"a": np.arange(3.0)}, tmp_path / "t.csv", {"run": 1})
    before = (path.read_bytes(), Path(str(path) + ".json").read_bytes())
    calls = []

    def failing(x):
        calls.append(x)
        if len(calls) > 2:
            raise OSError("disk full")
        return repr(x)

    monkeypatch.setattr(study_table, "_fmt", failing)
    with pytest.raises(OSError, match="disk full"):
        write_table_csv({"a": np.arange(5.0)}, path, {"run": 2})
    assert (path.read_bytes(), Path(str(path) + ".json").read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv", "t.csv.json"]  # no staging left
    monkeypatch.undo()
    Path(str(path) + ".json").write_text(
        json.dumps({"format": "mapqual-table", "columns": ["b"], "meta": {}})
    )
    with pytest.raises(
        FormatError, match=r"t\.csv: header \['a'\] differs from the columns \['b'\].*delete t\.csv\.json"
    ):
        read_table_csv(path)
    Path(str(path) + ".json").write_text("{")
    with pytest.raises(FormatError, match=r"t\.csv\.json: the table sidecar is not valid JSON"):
        read_table_csv(path)


def test_cloud_csv_starts_with_its_header_row(tmp_path):
    from mapqual.formats.clouds.reader import read_cloud, write_cloud

    pts = np.array([[0.0, 1.0, 2.0], [3.5, -4.25, 5.0]])
    path = write_cloud(tmp_path / "c.csv", pts, {"intensity": np.array([0.5, 1.0])})
    frame = pd.read_csv(path)
    assert list(frame.columns) == ["x", "y", "z", "intensity"]
    np.testing.assert_array_equal(frame[["x", "y", "z"]].to_numpy(), pts)
    assert json.loads(Path(str(path) + ".json").read_text())["producer"].startswith("mapqual")
    (st,) = read_cloud(path)
    np.testing.assert_array_equal(st.points, pts)
    np.testing.assert_array_equal(st.fields["intensity"], [0.5, 1.0])
