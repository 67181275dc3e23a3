"""benchmarks/perf_table.py writes the README's performance table from benchmarks/results/*.json."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _perf_table():
    spec = importlib.util.spec_from_file_location("perf_table", ROOT / "benchmarks" / "perf_table.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_readme_and_docs_tables_are_what_the_results_give():
    pt = _perf_table()
    block = pt.render((ROOT / "README.md").read_text(encoding="utf-8"))
    for page in pt.PAGES:
        assert pt._block(page.read_text(encoding="utf-8")) == block, (
            f"{page.name}: stale performance table; run `python benchmarks/perf_table.py`"
        )


def test_a_results_file_becomes_its_rows_and_others_keep_theirs(tmp_path, monkeypatch):
    pt = _perf_table()
    n = {"wall": 2.0, "cpu": 2.5, "map": 0.6, "read": 0.05, "write": 0.15, "rest": 1.2}
    o = {"wall": 20.0, "cpu": 19.0, "map": 16.0, "read": 0.05, "write": 1.0, "rest": 1.5}
    figures = {
        "machine": "machine: Test CPU (x), 2 cores usable, Python 3.11, 2026-01-02 03:04 UTC",
        "date": "2026-01-02",
        "scans": 500,
        "threads": 2,
        "map_ratio": 31.25,
        "map_ratio_1thread": 18.0,
        "identical": True,
        "whole_ratios": [9.0, 10.0, 11.5],
        "whole_ratio": 10.0,
        "whole_native": n,
        "whole_octomap": o,
        "whole_identical": True,
    }
    (tmp_path / "bench_build_map.json").write_text(json.dumps(figures))
    monkeypatch.setattr(pt, "RESULTS", tmp_path)
    readme = "| ingest, 1,000 Ouster-like scans | `bench_ingest.py` | ≤ 2× | 1.71× the floor |\n"
    block = pt.render(readme)
    rows = {line.split(" | ")[0].strip("| "): line for line in block.splitlines() if line.startswith("| ")}
    assert rows["ingest, 1,000 Ouster-like scans"].endswith("| 1.71× the floor |")  # kept
    assert "31.2× on 2 threads, 18.0× on 1, identical maps (500 scans) (2026-01-02)" in block
    whole = rows["build-map, whole command, 60 sweeps"]
    assert "9.0–11.5× (median 10.0×; 2.00 s against 20.00 s; start-up 1.20 s" in whole
    assert "byte-identical trees" in whole
    assert "Test CPU" in block  # the machine line
    assert rows["NBV decision, ~300 candidates"].endswith("| not measured yet |")  # not in this README
