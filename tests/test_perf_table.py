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
        "whole_floor_wall": 1.1,
        "whole_floor_cpu": 1.05,
        "whole_ratio_full_start": 9.0,
        "whole_cpu_ratio_full_start": 7.0,
        "whole_floor_full_start_cpu": 1.3,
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
    assert "a one-scan run takes 1.10 s (1.05 s CPU); with numba's start-up as before" in whole
    assert "(`MAPQUAL_FULL_START=1`) 9.0×, 7.0× per CPU-second, one scan 1.30 s CPU" in whole
    assert "Test CPU" in block  # the machine line
    assert rows["NBV decision, ~300 candidates"].endswith("| not measured yet |")  # not in this README


def test_every_recording_benchmark_has_rows_and_records(tmp_path, monkeypatch):
    pt = _perf_table()
    machine = "machine: Test CPU (x), 2 cores usable, Python 3.11, 2026-01-02 03:04 UTC"
    files = {
        "bench_ingest": {
            "scans": 1000,
            "floor_s": 2.0,
            "mapqual_s": 3.0,
            "ratio": 1.5,
            "deskew_s": 30.0,
            "deskew_ratio": 15.0,
        },
        "bench_stats": {"scans": 60, "rays_per_s": 5.0e6, "realtime_ratio": 61.0, "over_map_1thread": 3.0},
        "bench_metrics": {
            "quick": True,
            "wd": {"cuboids": 200, "ms": 0.05, "pot_ms": 12.5, "ratio": 250.0, "max_rel_diff": 1e-12}
            | {"pot_capped_share": 0.17},
            "wd_converged": {"time_ratio": 1.8, "iter_mean": 900.0, "pot_iter_mean": 400.0, "iter_max": 9000}
            | {"max_rel_diff_converged": 1e-10, "pot_capped_share": 0.17, "at_safety_cap": 0},
        },  # no "whole_map": a run of some parts
        "bench_plots": {
            "demo": {"stats": {"share": 0.7}, "explore": {"share": 0.03}},
            "degrade_study": {"share": 0.19, "ratio": 1.32},
            "eval_metrics_whole_map": {"wall": 90.0, "no_plots_wall": 80.0, "ratio": 1.125, "share": 0.09},
            "demo_world": {"size": 60.0, "trees": 50, "stops": 20},
        },
        "bench_first_run": {
            "commands": {
                "build-map": {"cold": 11.0, "warm": 2.0, "after": 2.2},
                "stats": {"cold": 9.0, "warm": 3.0, "after": 3.0},
            },
            "warmup_s": 70.0,
            "total": {"cold": 20.0, "warm": 5.0, "after": 5.2},
        },
        "bench_degrade": {
            "workers": 2,
            "tasks": 48,
            "full_min_cpu": 3.5,
            "full_min_wall": 4.0,
            "peer_ratio": 80.0,
        },
        "bench_nbv": {"decision_s": 0.25, "candidates": 300, "path_worst_cpu_s": 0.4},
    }
    for name, figures in files.items():
        (tmp_path / f"{name}.json").write_text(
            json.dumps({"machine": machine, "date": "2026-01-02", **figures})
        )
    monkeypatch.setattr(pt, "RESULTS", tmp_path)
    readme = "| whole 60×60×6 m map, all default metrics | `bench_metrics.py` | < 30 s | 11.4 s wall |\n"
    rows = {
        line.split(" | ")[0].strip("| "): line
        for line in pt.render(readme).splitlines()
        if line.startswith("| ")
    }
    assert set(files) <= {name for *_, name, _ in pt.ROWS}
    assert set(pt.RECORDING) == {script for _, script, _, name, _ in pt.ROWS if name}  # what --run runs
    assert (
        "1.50× the floor (3.00 s against 2.00 s, 1000 scans, `--deskew off` as the floor); "
        "deskewed (`--deskew auto`) 15.00× the floor (2026-01-02)" in rows["ingest, 1,000 Ouster-like scans"]
    )
    assert "61.0× real time (5.00 M rays/s" in rows["viewpoint-statistics update"]
    assert "250× (0.050 ms against 12.5 ms per cuboid" in rows["WD_occ per cuboid (n = 10)"]
    assert "(2026-01-02, quick mode)" in rows["WD_occ per cuboid (n = 10)"]
    conv = rows["WD_occ, `--wd-solver converged` against `pot`"]
    assert "1.8× the time of `pot`; mean 900 iterations (max 9000) against 400" in conv
    assert "safety cap on 0" in conv
    assert rows["whole 60×60×6 m map, all default metrics"].endswith(
        "| 11.4 s wall |"
    )  # kept: not in this run
    assert (
        "1.12× (90.0 s against 80.0 s; figures 9%); degrade-study 1.32×"
        in rows["eval-metrics whole map, figures on / `--no-plots`"]
    )
    share = rows["figures' share of each command's wall time"]
    assert "2 of 3 commands within; over: stats 70% (demo 60 m, 50 trees, 20 stops)" in share
    first = rows["first run per command, fresh numba cache"]
    assert "after `mapqual warmup` (70 s) / second run: build-map 1.10×, stats 1.00×" in first
    assert "first runs take 4.0× the second (20 s against 5 s)" in first
    assert "3.5 min projected on 2 workers" in rows["degradation study at thesis scale"]
    assert rows["NBV decision, ~300 candidates"].split(" | ")[-1].startswith("0.250 s (300 candidates")
