"""The Python API (`import mapqual`) against the CLI that calls it.

* ``evaluate`` on a small hand-built map and reference gives the table that
  ``mapqual eval-metrics`` writes for the same files (compared column by column, read back
  from cuboids.csv);
* ``build_map`` gives the map that ``mapqual build-map`` writes as ``.ot`` (read back);
* ``viewpoint_stats`` gives the grid ``mapqual stats`` writes;
* no API function prints (stdout and stderr stay empty), warnings reach ``on_warning``
  and the result; progress reports each stage from 0 to its total;
* ``import mapqual`` alone imports neither numba nor open3d, and the API is not importable
  as ``mapqual_cli.api`` (its source folder);
* examples/api_walkthrough.py runs end to end (small).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import mapqual
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.base.scan import Scan
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual_cli.main import cli

RES = 0.1


def read_csv_table(path) -> dict[str, list[str]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))  # the header row first; the provenance in NAME.csv.json
    assert json.loads(Path(str(path) + ".json").read_text())["columns"] == rows[0]
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(rows[0])}


@pytest.fixture
def grids(tmp_path, rng):
    """A 3 x 2 x 2 m binary reference with random walks of occupied voxels (x >= 2 m empty),
    and a probability map over x in [0.5, 3) m that saw most of it (one cuboid unknown)."""
    ref = np.zeros((30, 20, 20), np.float32)
    for _ in range(6):
        p = rng.integers(0, 20, 3)
        for _ in range(25):
            p = np.clip(p + rng.integers(-1, 2, 3), 0, [29, 19, 19])
            ref[tuple(p)] = 1
    ref[20:] = 0
    mp = np.full((25, 20, 20), np.nan, np.float32)
    sub = ref[5:30]
    mp[rng.random(sub.shape) < 0.8] = 0.15
    mp[(sub > 0) & (rng.random(sub.shape) < 0.85)] = 0.95
    mp[:5, :10, :10] = np.nan
    save_grid_npz(VoxelGrid(ref, RES, np.array([KEY_OFFSET] * 3), kind="binary"), tmp_path / "ref.npz")
    save_grid_npz(
        VoxelGrid(mp, RES, np.array([KEY_OFFSET + 5, KEY_OFFSET, KEY_OFFSET]), kind="probability"),
        tmp_path / "map.npz",
    )
    return tmp_path


def make_scans(rng, n=4, pts=900):
    """Scans from a few origins above a ground plane at z = 0 (rays down end on it)."""
    scans = []
    for i in range(n):
        o = np.array([0.3 * i, -0.2 * i, 1.0]) + rng.uniform(-0.1, 0.1, 3)
        d = rng.normal(size=(pts, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = rng.uniform(0.5, 6.0, pts)
        down = d[:, 2] < -0.05
        r[down] = np.minimum(r[down], o[2] / -d[down, 2])
        scans.append(Scan(i * 100_000_000, o, [0, 0, 0, 1], (o + d * r[:, None]).astype(np.float32)))
    return scans


@pytest.fixture
def scanlog(tmp_path, rng):
    from mapqual.formats.recordings.scanlog import write_scanlog

    return write_scanlog(tmp_path / "run.mcap", make_scans(rng))


def _same_column(api: np.ndarray, csv_col: list[str], name: str) -> None:
    a = np.asarray(api)
    if a.dtype.kind == "b":
        assert [str(bool(v)) for v in a] == csv_col, name
    elif a.dtype.kind in "iu":
        assert a.tolist() == [int(v) for v in csv_col], name
    elif a.dtype.kind == "f":
        b = np.array([float(v) if v else np.nan for v in csv_col])
        np.testing.assert_array_equal(a, b, err_msg=name)  # CSV keeps repr(float): exact
    else:
        assert [str(v) for v in a] == csv_col, name


def test_evaluate_equals_eval_metrics(grids, capsys):
    tmp = grids
    res = mapqual.evaluate(
        tmp / "map.npz", tmp / "ref.npz", cuboid=0.5, occ_thresholds=(0.8, 0.6), metrics="all"
    )
    assert capsys.readouterr() == ("", "")  # the API prints nothing
    out = tmp / "res"
    r = CliRunner().invoke(
        cli,
        ["-q", "eval-metrics", "--map", str(tmp / "map.npz"), "--reference", str(tmp / "ref.npz")]
        + ["-o", str(out), "--cuboid", "0.5", "--occ-threshold", "0.8,0.6", "--metrics", "all", "--no-plots"],
        catch_exceptions=False,
    )
    assert r.exit_code == 0, r.output
    table = read_csv_table(out / "cuboids.csv")
    assert list(res.table) == list(table)  # same columns, same order
    for name, col in res.table.items():
        _same_column(col, table[name], name)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"] == res.counts
    assert summary["statistics"] == json.loads(json.dumps(res.statistics))
    assert len(res.table["cuboid_id"]) == res.counts["cuboids"] > 0
    assert set(res.columns) <= set(res.table)
    rec = res.to_records()
    assert (
        rec.shape == (res.counts["cuboids"],) and rec["cuboid_id"].tolist() == res.table["cuboid_id"].tolist()
    )
    medians = res.medians()
    assert set(medians) == set(res.statistics)
    assert res.provenance["parameters"]["cuboid"] == 0.5


def test_evaluate_takes_grids_in_memory(grids):
    from mapqual.formats.products.grid_npz import load_grid_npz

    from_files = mapqual.evaluate(grids / "map.npz", grids / "ref.npz", cuboid=0.5, metrics="cov,ahd,l1")
    in_memory = mapqual.evaluate(
        load_grid_npz(grids / "map.npz"), load_grid_npz(grids / "ref.npz"), cuboid=0.5, metrics="cov,ahd,l1"
    )
    for k, v in from_files.table.items():
        np.testing.assert_array_equal(np.asarray(in_memory.table[k]), np.asarray(v), err_msg=k)
    assert in_memory.parameters["map"] is None and in_memory.inputs["reference"] is None


def test_evaluate_warnings_go_to_the_callback_not_the_terminal(grids, capsys):
    """An occupancy map given as the reference: one warning, told and kept, nothing printed."""
    told, stages = [], []
    res = mapqual.evaluate(
        grids / "map.npz",
        grids / "map.npz",
        cuboid=0.5,
        metrics="cov",
        on_warning=told.append,
        progress=lambda stage, done, total: stages.append((stage, done, total)),
    )
    assert capsys.readouterr() == ("", "")
    assert len(told) == 1 and "is an occupancy map" in told[0]
    assert res.warnings == told
    k = res.counts["cuboids"]
    assert stages[0] == ("metrics per cuboid", 0, k) and stages[-1] == ("metrics per cuboid", k, k)


def test_to_pandas(grids):
    pd = pytest.importorskip("pandas")
    res = mapqual.evaluate(grids / "map.npz", grids / "ref.npz", cuboid=0.5, metrics="cov")
    df = res.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == list(res.table)
    assert len(df) == res.counts["cuboids"]


def test_to_pandas_without_pandas_and_with_a_stand_in(monkeypatch):
    """No pandas: a clear ImportError; with one, DataFrame gets every column as an array."""
    import types

    res = mapqual.QualityResult(
        {"cuboid_id": [3, 5], "set": ["U_occ", "U_empty"]}, [], {"statistics": {}}, {}, {}, {}
    )
    monkeypatch.setitem(sys.modules, "pandas", None)  # import pandas -> ImportError
    with pytest.raises(ImportError, match="to_pandas needs pandas"):
        res.to_pandas()
    fake = types.SimpleNamespace(DataFrame=lambda data: data)
    monkeypatch.setitem(sys.modules, "pandas", fake)
    frame = res.to_pandas()
    assert list(frame) == ["cuboid_id", "set"] and frame["cuboid_id"].tolist() == [3, 5]
    assert res.to_records()["set"].tolist() == ["U_occ", "U_empty"]


def test_build_map_equals_the_ot_build_map_writes(tmp_path, scanlog, capsys):
    from mapqual.formats.octomap.tree_files import read_octree

    built = mapqual.build_map(scanlog, res=RES, max_range=4.0, threads=2)
    assert capsys.readouterr() == ("", "")
    out = tmp_path / "map.ot"
    r = CliRunner().invoke(
        cli, ["-q", "build-map", str(scanlog), "-o", str(out), "--max-range", "4", "--threads", "2"]
    )
    assert r.exit_code == 0, r.output
    written = read_octree(out)
    grid = built.to_grid()

    # the same voxels with the same log-odds: compare the known voxels by key
    def known(g):
        idx = np.argwhere(~np.isnan(g.values))
        keys = idx + g.origin_key
        order = np.lexsort(keys.T[::-1])
        return keys[order], g.values[tuple(idx[order].T)]

    k1, v1 = known(grid)
    k2, v2 = known(written)
    np.testing.assert_array_equal(k1, k2)
    np.testing.assert_array_equal(v1, v2)
    assert built.counts() == {k: written.counts()[k] for k in built.counts()}
    assert built.stats.scans == 4 and built.provenance["source"] == str(scanlog)


def test_viewpoint_stats_equals_stats(tmp_path, scanlog, capsys):
    from mapqual.formats.products.stats_file import load_stats_npz

    res = mapqual.viewpoint_stats(scanlog, cuboid=0.5, max_range=4.0)
    assert capsys.readouterr() == ("", "")
    out = tmp_path / "stats.npz"
    r = CliRunner().invoke(
        cli,
        ["-q", "stats", str(scanlog), "-o", str(out), "--cuboid", "0.5", "--max-range", "4", "--no-plots"],
    )
    assert r.exit_code == 0, r.output
    written = load_stats_npz(out).to_table()
    mine = res.to_table()
    assert list(mine) == list(written)
    for k in mine:
        np.testing.assert_array_equal(np.asarray(mine[k]), np.asarray(written[k]), err_msg=k)


def test_errors_are_raised_not_printed(tmp_path, capsys):
    from mapqual.core.base.errors import ConfigError

    with pytest.raises(ConfigError, match="eval-metrics needs --map"):
        mapqual.evaluate(None, tmp_path / "world")
    with pytest.raises(ConfigError, match="--good-fraction"):
        mapqual.degrade_study([tmp_path / "ref.npz"], tmp_path / "study", good_fraction=1.5)
    assert capsys.readouterr() == ("", "")


def test_import_is_lazy():
    probe = (
        "import sys, mapqual, mapqual.core.base.errors\n"
        "assert 'numba' not in sys.modules and 'open3d' not in sys.modules, 'heavy import'\n"
        "assert sorted(mapqual.__all__) == mapqual.__all__ and 'evaluate' in dir(mapqual)\n"
        "print(mapqual.__version__)\n"
    )
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == mapqual.__version__


def test_not_importable_as_mapqual_cli_api():
    with pytest.raises(ImportError, match="imported as `mapqual`"):
        import mapqual_cli.api  # noqa: F401


def test_api_walkthrough_runs(tmp_path):
    """examples/api_walkthrough.py end to end, small: it prints one median per metric."""
    script = Path(__file__).resolve().parents[1] / "examples" / "api_walkthrough.py"
    env = {**os.environ, "WORLD_SIZE": "20", "WORLD_COUNT": "3", "STOPS": "4"}
    res = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert any(ln.split()[:1] == ["ahd@0.8"] for ln in lines), res.stdout
    assert any(ln.startswith("table: ") for ln in lines)
    assert (tmp_path / "out" / "run.mcap").is_file() and (tmp_path / "out" / "world" / "world.json").is_file()
