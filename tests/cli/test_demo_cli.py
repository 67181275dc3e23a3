"""CLI: mapqual demo — the quick demo end to end, its outputs as ordinary mapqual inputs, bad states.

References: the MCAP file read with the `mcap` library itself (message counts), grids read
with plain numpy, the demo's own command lines re-run by hand in the demo folder (they must
rebuild the same map), and Chromium loading every picture of the demo's report.
"""

import contextlib
import csv
import importlib.util
import io
import json
import shlex
from pathlib import Path

import numpy as np
import pytest

from mapqual_cli import main as cli_main
from mapqual_cli.commands.demo import available_commands, check_output_folder
from mapqual_cli.demo_plan import DemoConfig, DemoStep, plan_demo
from mapqual_cli.main import main

_spec = importlib.util.spec_from_file_location(
    "mapqual_browser_check", Path(__file__).with_name("browser_check.py")
)
browser = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(browser)


def mapqual(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(args)
    out = capsys.readouterr()
    return e.value.code, out.out + out.err


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo"
    stdout = io.StringIO()  # --json: the demo's summary, with each step's (test_quick_demo_json_summary)
    with pytest.raises(SystemExit) as e, contextlib.redirect_stdout(stdout):
        main(["-q", "demo", "--quick", "--json", "-o", str(out)])
    assert e.value.code == 0
    (out.parent / "stdout.json").write_text(stdout.getvalue())
    manifest = json.loads((out / "demo.json").read_text())
    return out, manifest, {s["name"]: s for s in manifest["steps"]}


def test_quick_demo_json_summary(quick_demo):
    """``demo --json``: one JSON object on stdout; every step ran with --json and its summary
    names the step's command, its outputs (files the step wrote) and numbers as numbers."""
    out, manifest, steps = quick_demo
    summary = json.loads((out.parent / "stdout.json").read_text())
    assert summary["command"] == "demo" and summary["outputs"] == [str(out), str(out / "report.html")]
    assert [s["step"] for s in summary["steps"]] == list(steps)
    assert all(s["status"] == steps[s["step"]]["status"] for s in summary["steps"])
    subs = summary["step_summaries"]
    for name, rec in steps.items():
        if rec["status"] != "done":
            continue
        sub = subs[name]
        assert rec["command"].startswith(f"mapqual {sub['command']} "), (name, sub)
        assert sub["outputs"] and all((out / o).exists() for o in sub["outputs"]), sub
    by_command = {s["command"]: s for s in subs.values() if s}
    assert isinstance(by_command["build-map"]["voxels_occupied"], int)
    assert isinstance(by_command["build-map"]["time_mapping_s"], float)
    with np.load(out / "map" / "map.npz") as z:  # log-odds: occupied (p > 0.5) is > 0, NaN unknown
        assert by_command["build-map"]["voxels_occupied"] == int((z["values"] > 0).sum())
    with open(out / "metrics" / "cuboids.csv", newline="") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    assert by_command["eval-metrics"]["counts"]["cuboids"] == len(rows)


def test_quick_demo_runs_every_available_step(quick_demo):
    out, manifest, steps = quick_demo
    available = available_commands(cli_main.cli)
    plan = plan_demo(DemoConfig(**manifest["parameters"]), available)
    assert [s.name for s in plan] == list(steps)
    done = set()
    for step in plan:
        rec = steps[step.name]
        if step.command not in available:
            assert rec["status"] == "skipped" and "not available" in rec["note"]
        elif not set(step.needs) <= done:
            assert rec["status"] == "skipped" and "needs the step(s)" in rec["note"]
        else:
            assert rec["status"] == "done", rec
            assert rec["command"].startswith(f"mapqual {step.command} ")
            for o in step.outputs:
                assert (out / o).exists(), o
            done.add(step.name)
    assert {"world", "recording", "map", "reference", "stats", "report"} <= done
    assert not list(out.parent.glob(".demo*"))  # nothing left beside the demo folder


def test_quick_demo_outputs_are_mapqual_inputs(quick_demo, capsys):
    from mcap.reader import make_reader

    from mapqual.formats.products.grid_npz import load_grid_npz
    from mapqual.formats.products.stats_file import load_stats_npz

    out, manifest, steps = quick_demo
    bag = next(out / o for o in steps["recording"]["outputs"] if o.endswith(".mcap"))
    with open(bag, "rb") as fh:
        counts = {}
        for _schema, channel, _msg in make_reader(fh).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    clouds = counts["/ouster/points"]
    assert clouds >= 2 and counts["/tf"] == clouds
    code, text = mapqual(["info", str(bag)], capsys)
    assert code == 0 and "/ouster/points" in text
    grid = load_grid_npz(out / "map" / "map.npz")
    with np.load(out / "map" / "map.npz") as z:
        values = z["values"]
    assert np.isfinite(values).any() and (np.nan_to_num(values, nan=-1.0) > 0).any()
    assert grid.values.shape == values.shape
    with np.load(out / "reference" / "reference.npz") as z:
        ref = z["values"]
    assert set(np.unique(ref).tolist()) == {0.0, 1.0}
    assert load_stats_npz(out / "stats" / "stats.npz").scans == clouds  # one stats update per recorded sweep
    if steps["metrics"]["status"] == "done":
        lines = [
            ln
            for ln in (out / "metrics" / "cuboids.csv").read_text().splitlines()
            if ln and not ln.startswith("#")
        ]
        assert len(lines) > 10
    if steps["predictor"]["status"] == "done":
        from mapqual.formats.products.predictor_file import load_predictor

        assert load_predictor(out / "predictor").features
    if steps["nbv"]["status"] == "done":
        goals = json.loads((out / "nbv" / "goals.json").read_text())["goals"]
        assert len(goals) >= 1 and all(np.isfinite([g["x"], g["y"]]).all() for g in goals)


def test_quick_demo_command_lines_rerun_by_hand(quick_demo, capsys, monkeypatch):
    out, _, steps = quick_demo
    argv = shlex.split(steps["map"]["command"])
    assert argv[:2] == ["mapqual", "build-map"]
    i = argv.index("-o")
    argv[i + 1] = "map/again.npz"
    j = argv.index("--preview")
    del argv[j : j + 2]
    monkeypatch.chdir(out)
    code, text = mapqual(["-q", *argv[1:]], capsys)
    assert code == 0, text
    with np.load(out / "map" / "map.npz") as a, np.load(out / "map" / "again.npz") as b:
        np.testing.assert_array_equal(a["values"], b["values"])
        np.testing.assert_array_equal(a["origin_key"], b["origin_key"])
    (out / "map" / "again.npz").unlink()


@pytest.mark.skipif(
    browser.find_chromium() is None,
    reason="Chromium not installed (Debian: apt-get install chromium); CI installs it",
)
def test_quick_demo_report_loads_in_chromium(quick_demo, tmp_path):
    out, _, steps = quick_demo
    res = browser.check_page(out / "report.html", tmp_path)
    assert res["found"] and res["broken"] == [] and res["script_errors"] == ""
    pictures = [p for p in out.rglob("*.png")]
    assert res["images"] >= len(pictures) >= 5
    text = (out / "report.html").read_text()
    for rec in steps.values():
        if rec["status"] == "done" and rec["name"] != "report":
            assert shlex.split(rec["command"])[1] in text
    titles = {
        "metrics": "Map quality per cuboid",
        "predictor": "Quality predictor",
        "nbv": "Next-best-view decision",
        "stats": "Viewpoint statistics",
        "indicators": "Indicator tests",
        "prediction": "Predicted quality",
    }
    for name, title in titles.items():
        assert (title in text) == (steps[name]["status"] == "done"), name
    if steps["nbv"]["status"] == "done":
        for g in json.loads((out / "nbv" / "goals.json").read_text())["goals"]:
            assert f'<td class="num">{g["x"]:.4g}</td><td class="num">{g["y"]:.4g}</td>' in text


def test_demo_refuses_a_foreign_folder(tmp_path, capsys):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "thesis.tex").write_text("precious")
    code, text = mapqual(["demo", "--quick", "-o", str(folder)], capsys)
    assert code == 1 and "not a previous mapqual demo" in text and "--force" in text
    assert (folder / "thesis.tex").read_text() == "precious" and sorted(
        p.name for p in tmp_path.iterdir()
    ) == ["mine"]
    (tmp_path / "file").write_text("x")
    code, text = mapqual(["demo", "-o", str(tmp_path / "file")], capsys)
    assert code == 1 and "is a file" in text
    code, text = mapqual(["demo", "--quick", "--size", "5", "-o", str(tmp_path / "new")], capsys)
    assert code == 1 and "--size 5.0" in text and not (tmp_path / "new").exists()


def test_output_folder_states(tmp_path):
    assert check_output_folder(tmp_path / "absent", False) == "new"
    (tmp_path / "empty").mkdir()
    assert check_output_folder(tmp_path / "empty", False) == "empty"
    prev = tmp_path / "prev"
    prev.mkdir()
    (prev / "demo.json").write_text(json.dumps({"format": "mapqual-demo"}))
    assert check_output_folder(prev, False) == "previous demo"
    (prev / "demo.json").write_text(json.dumps({"format": "mapqual-demo", "files": ["demo.json", "map"]}))
    (prev / "map").mkdir()
    assert check_output_folder(prev, False) == "previous demo"
    (prev / "mine.txt").write_text("notes")  # added by the user: a rerun would delete it
    from mapqual.core.base.errors import ConfigError

    with pytest.raises(ConfigError, match=r"holds 1 entry the demo did not write \(mine\.txt\)"):
        check_output_folder(prev, False)
    assert check_output_folder(prev, True) == "previous demo"
    other = tmp_path / "other"
    other.mkdir()
    (other / "demo.json").write_text(json.dumps({"format": "something else"}))
    assert check_output_folder(other, True) == "forced"


def test_demo_records_a_failed_step_and_still_reports(tmp_path, capsys, monkeypatch):
    import mapqual_cli.demo_plan as demo_mod

    def fake_plan(cfg, available):
        return [
            DemoStep(
                "stats",
                "stats of a missing bag",
                ["stats", "missing.mcap", "-o", "stats/stats.npz"],
                ["stats/stats.npz"],
            ),
            DemoStep(
                "predictor",
                "needs stats",
                ["train-predictor", "--stats", "stats/stats.npz", "--metrics", "m", "-o", "p"],
                ["p/model.skops"],
                ["stats"],
            ),
            DemoStep(
                "report",
                "report",
                ["report", ".", "--title", "mapqual demo", "-o", "report.html"],
                ["report.html"],
            ),
        ]

    monkeypatch.setattr(demo_mod, "plan_demo", fake_plan)
    out = tmp_path / "d"
    code, text = mapqual(["-q", "demo", "--quick", "-o", str(out)], capsys)
    assert code == 1
    assert (
        "1 step(s) failed; first 'stats'" in text and "mapqual stats missing.mcap -o stats/stats.npz" in text
    )
    steps = {s["name"]: s for s in json.loads((out / "demo.json").read_text())["steps"]}
    assert steps["stats"]["status"] == "failed" and "missing.mcap" in steps["stats"]["note"]
    assert (
        steps["predictor"]["status"] == "skipped" and "needs the step(s) stats" in steps["predictor"]["note"]
    )
    assert steps["report"]["status"] == "done"
    page = (out / "report.html").read_text()
    assert "status-failed" in page and "status-skipped" in page
    # a previous demo is replaced without --force
    code, text = mapqual(["-q", "demo", "--quick", "-o", str(out)], capsys)
    assert (
        code == 1
        and "1 step(s) failed" in text
        and "not a previous" not in text
        and (out / "demo.json").exists()
    )


def test_plan_falls_back_to_random_stops_without_explore():
    names = {"gen-world", "simulate", "build-map", "build-reference", "eval-metrics", "stats", "report"}
    plan = {s.name: s for s in plan_demo(DemoConfig(), names)}
    rec = plan["recording"].argv
    assert rec[:2] == ["simulate", "--world"] and rec[rec.index("--experiment") + 1] == "random"
    assert plan["map"].argv[1] == "recording/run.mcap" and plan["stats"].argv[1] == "recording/run.mcap"
    plan = {s.name: s for s in plan_demo(DemoConfig(), names | {"explore"})}
    assert plan["recording"].argv[0] == "explore" and "--bag" in plan["recording"].argv
    assert plan["map"].argv[1] == "explore/run.mcap"
