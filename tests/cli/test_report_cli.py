"""CLI: mapqual report — a self-contained page checked in headless Chromium and against the files.

The run folder is built here with the real commands (gen-world, simulate, build-reference,
stats, train-predictor) plus hand-made result folders (a metrics table, a study with a
markdown table and a figure, a truncated PNG). References: Chromium's own image decoding
(every <img> complete with a natural width), the bytes of every picture on disk, voxel and
cell counts computed with plain numpy from the files, medians computed with numpy from the
table written here, and the command lines as typed.
"""

import base64
import importlib.util
import json
import os
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from mapqual_cli.main import main

_spec = importlib.util.spec_from_file_location(
    "mapqual_browser_check", Path(__file__).with_name("browser_check.py")
)
browser = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(browser)

needs_chromium = pytest.mark.skipif(
    browser.find_chromium() is None,
    reason="Chromium not installed (Debian: apt-get install chromium); CI installs it",
)

COMMANDS = [
    [
        "gen-world",
        "--asset",
        "trees",
        "--count",
        "1",
        "--size",
        "12",
        "--seed",
        "3",
        "--preview",
        "world/preview.png",
        "-o",
        "world",
    ],
    ["simulate", "--world", "world", "--stops", "2", "--seed", "3", "-o", "rec/run.mcap"],
    ["build-reference", "world", "--preview", "reference/reference.png", "-o", "reference/reference.npz"],
    ["stats", "rec/run.mcap", "-o", "stats/stats.npz"],
]
TRAIN = [
    "train-predictor",
    "--stats",
    "stats/stats.npz",
    "--metrics",
    "metrics",
    "--n-estimators",
    "5",
    "--repeats",
    "1",
    "-o",
    "predictor",
]


def mapqual(args, capsys=None):
    with pytest.raises(SystemExit) as e:
        main(["-q", *args])
    err = capsys.readouterr().err if capsys is not None else ""
    return e.value.code, err


def _metrics_folder(folder: Path, stats_csv: Path) -> dict:
    """A hand-made eval-metrics result: one row per stats cell, seeded values, no picture."""
    from mapqual.formats.products.study_table import read_table_csv, write_table_csv

    cols, _ = read_table_csv(stats_csv)
    k = len(cols["ix"])
    g = np.random.default_rng(5)
    sets = np.where(g.random(k) < 0.5, "occ", "empty")
    observed = g.random(k) < 0.8
    table = {c: np.array(cols[c], dtype=float) for c in ("ix", "iy", "iz", "x", "y", "z")}
    table.update(
        {
            "set": sets,
            "observed": observed,
            "ahd@0.8": g.uniform(0, 1.7, k),
            "cov@0.8@0.05": g.uniform(0, 1, k),
            "l1": g.uniform(0, 500, k),
            "wd_occ_iter": np.where(sets == "occ", g.choice([350, 1000], k), 0),
        }
    )
    prov = {
        "producer": "mapqual",
        "command": "mapqual eval-metrics --map m.npz --reference r.npz -o metrics",
        "created": "2000-01-01T00:00:00+00:00",
        "parameters": {"cuboid": 1.0},
    }
    write_table_csv(table, folder / "cuboids.csv", {"provenance": prov, "cuboid": 1.0})
    (folder / "summary.json").write_text(json.dumps({"provenance": prov}))
    return table


def _study_folder(folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir()
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1, 2], [0, 1, 4])
    fig.savefig(folder / "curves.png")
    plt.close(fig)
    (folder / "sensitivity.md").write_text(
        "# Table 4.5\n\n| metric | occ | free |\n|---|---|---|\n| AHD | X | - |\n| KAP | ? | X |\n"
        "\n<!-- produced by mapqual: mapqual degrade-study --samples 12 -o study -->\n"
    )
    (folder / "summary.json").write_text(
        json.dumps(
            {
                "samples": 12,
                "models": ["occ", "free"],
                "provenance": {
                    "producer": "mapqual",
                    "command": "mapqual degrade-study --samples 12 -o study",
                    "created": "2000-01-02T00:00:00+00:00",
                },
            }
        )
    )


@pytest.fixture(scope="module")
def report_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    run = root / "run"
    run.mkdir()
    cwd = os.getcwd()
    os.chdir(run)
    try:
        for args in COMMANDS:
            assert mapqual(args)[0] == 0, args
        (run / "metrics").mkdir()
        table = _metrics_folder(run / "metrics", run / "stats" / "stats.csv")
        assert mapqual(TRAIN)[0] == 0
        _study_folder(run / "study")
        good = (run / "world" / "preview.png").read_bytes()
        (run / "broken.png").write_bytes(good[: len(good) // 2])
    finally:
        os.chdir(cwd)
    out = root / "out" / "report.html"
    code, _ = mapqual(["report", str(run), "-o", str(out)])
    assert code == 0
    return {"run": run, "html": out, "text": out.read_text(encoding="utf-8"), "metrics": table, "root": root}


class _Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))


def _images_on_disk(run: Path) -> list[Path]:
    return sorted(p for p in run.rglob("*.png") if p.name != "broken.png")


@needs_chromium
def test_report_renders_in_chromium_with_every_figure(report_run):
    res = browser.check_page(report_run["html"], report_run["root"] / "browser", height=3000)
    assert res["found"], "the checker's marker is missing: the page did not finish loading"
    assert res["broken"] == [] and res["script_errors"] == ""
    # every picture of the run (the truncated one excepted) + the metrics distributions the report drew
    assert res["images"] == len(_images_on_disk(report_run["run"])) + 1
    from PIL import Image

    with Image.open(res["screenshot"]) as im:
        assert im.size == (1280, 3000)
        px = np.asarray(im.convert("L"), dtype=float)
    assert px.std() > 10  # a real page, not a blank screenshot


def test_report_is_self_contained_and_embeds_the_files(report_run):
    text, run = report_run["text"], report_run["run"]
    p = _Tags()
    p.feed(text)
    assert not [t for t, a in p.tags if t == "link"]
    assert all("src" not in a for t, a in p.tags if t == "script")
    assert all(a.get("type") == "application/json" for t, a in p.tags if t == "script")
    srcs = [a["src"] for t, a in p.tags if t == "img"]
    assert srcs and all(s.startswith("data:image/") for s in srcs)
    assert all(a["href"].startswith("#") for t, a in p.tags if t == "a")
    assert "url(" not in text and "@import" not in text
    assert "<!--" not in text  # the Markdown files' provenance comments are read, never shown
    for png in _images_on_disk(run):
        assert base64.b64encode(png.read_bytes()).decode() in text, png
    bad = (run / "broken.png").read_bytes()
    # the whole data URI: a truncated file's base64 is a prefix of the good one's (length a multiple of 3)
    assert f"base64,{base64.b64encode(bad).decode()}\"" not in text
    assert "broken.png: not a readable image; left out" in text
    prov = json.loads(re.search(r'id="mapqual-provenance">(.*?)</script>', text, re.S).group(1))
    assert prov["producer"] == "mapqual" and prov["command"].startswith("mapqual -q report")


def test_report_facts_match_the_files(report_run):
    text, run = report_run["text"], report_run["run"]
    with np.load(run / "reference" / "reference.npz") as z:
        occ = int((z["values"] > 0.5).sum())
        shape = z["values"].shape
    assert f"<td>occupied voxels</td><td class=\"num\">{occ:,}</td>" in text
    assert " × ".join(map(str, shape)) in text
    with np.load(run / "stats" / "stats.npz") as z:
        cells = int((z["n_obs"] > 0).sum())
    assert f"<td>observed cells</td><td class=\"num\">{cells:,}</td>" in text
    t = report_run["metrics"]
    sel = (t["set"] == "occ") & t["observed"]
    med = np.median(t["ahd@0.8"][sel])
    assert (
        f"<td>ahd@0.8</td><td>U_occ</td><td class=\"num\">{int(sel.sum()):,}</td>"
        f"<td class=\"num\">{med:.4g}</td>"
    ) in text
    from mapqual.core.quality.sinkhorn import POT_MAX_ITER
    from mapqual_cli.report.results import SINKHORN_CAP

    assert SINKHORN_CAP == POT_MAX_ITER == 1000  # the report's copy of the cap is the solver's
    capped = int((sel & (t["wd_occ_iter"] >= 1000)).sum())  # iterations: a fact, not a metric row
    assert capped > 0
    assert f"<td>wd_occ at the 1000-iteration cap</td><td class=\"num\">{capped:,}</td>" in text
    assert "<td>wd_occ_iter</td>" not in text
    sel = (t["set"] == "empty") & t["observed"]
    assert (
        f"<td>l1</td><td>U_empty</td><td class=\"num\">{int(sel.sum()):,}</td><td "
        f"class=\"num\">{np.median(t['l1'][sel]):.4g}</td>" in text
    )
    rep = json.loads((run / "predictor" / "report.json").read_text())["reports"]
    for r in rep:
        assert f"<td class=\"num\">{r['r2_test']:.4g}</td>" in text
    # the study's markdown table, rendered by markdown-it (one cell per line)
    assert "<td>AHD</td><td>X</td><td>-</td>" in re.sub(r">\s+<", "><", text)
    assert "Degradation study" in text and "Quality predictor" in text and "Map quality per cuboid" in text


def test_report_lists_the_commands_in_the_order_they_ran(report_run):
    text = report_run["text"]
    pre = re.search(r"in the order they ran.*?<pre>(.*?)</pre>", text, re.S).group(1)
    lines = [ln.replace("&#x27;", "'") for ln in pre.splitlines()]
    expected = [
        "mapqual eval-metrics --map m.npz --reference r.npz -o metrics",
        "mapqual degrade-study --samples 12 -o study",
    ]
    expected += ["mapqual -q " + " ".join(a) for a in [*COMMANDS, TRAIN]]
    assert lines == expected


def test_report_on_files_and_several_runs(report_run, tmp_path, capsys):
    run = report_run["run"]
    out = tmp_path / "two.html"
    code, _ = mapqual(
        [
            "report",
            str(run / "stats" / "stats.npz"),
            str(run / "world"),
            "-o",
            str(out),
            "--title",
            "two runs",
        ],
        capsys,
    )
    assert code == 0
    text = out.read_text()
    assert "<title>two runs</title>" in text
    assert "Viewpoint statistics stats.npz" in text and "Simulated world" in text
    assert base64.b64encode((run / "stats" / "stats.n_obs.png").read_bytes()).decode() in text
    assert "Recording" not in text  # only what was asked for


def test_report_bad_input_one_line_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "r.html"
    code, err = mapqual(["report", str(tmp_path / "missing"), "-o", str(out)], capsys)
    assert code == 1 and "missing: no such run folder or file" in err and len(err.strip().splitlines()) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("nothing mapqual here")
    code, err = mapqual(["report", str(empty), "-o", str(out)], capsys)
    assert code == 1 and "no mapqual output found" in err
    code, err = mapqual(["report", str(empty), "-o", str(tmp_path / "r.pdf")], capsys)
    assert code == 1 and "*.html" in err
    out.write_text("previous")
    code, err = mapqual(["report", str(empty), "-o", str(out)], capsys)
    assert code == 1 and out.read_text() == "previous"
    assert "r.html: exists and was not written by mapqual" in err  # someone's page is never replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "r.html"]


def test_report_survives_damaged_outputs(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "metrics").mkdir(parents=True)
    (run / "metrics" / "cuboids.csv").write_text("")  # empty table
    (run / "grid.npz").write_bytes(b"PK\x03\x04 truncated")
    (run / "explore").mkdir()
    (run / "explore" / "summary.json").write_text(
        json.dumps(
            {
                "goals": 3,
                "provenance": {
                    "producer": "mapqual",
                    "command": "mapqual explore --world w -o explore",
                    "created": "x",
                },
            }
        )
    )
    (run / "explore" / "steps.csv").write_text(
        "# mapqual: {}\nstep,discovered,Q\n0,0.2,0.1\n1,0.4,0.3\n2,0.5,0.35\n"
    )
    out = tmp_path / "r.html"
    code, err = mapqual(["report", str(run), "-o", str(out)], capsys)
    assert code == 0, err
    text = out.read_text()
    assert "Exploration run" in text and "Q against discovered space (drawn by the report" in text
    assert text.count("<img") == 1
    # a world whose mesh was cut short is not shown as healthy
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    world = save_world(generate_world("rect", 2, 20.0, "uniform", 1), run / "world")
    mesh = world / "world.ply"
    mesh.write_bytes(mesh.read_bytes()[: mesh.stat().st_size // 2])
    code, err = mapqual(["report", str(run), "-o", str(tmp_path / "r2.html")], capsys)
    assert code == 0, err
    assert "world.ply: unreadable" in (tmp_path / "r2.html").read_text()


def test_report_reads_bags_and_scan_logs(report_run, tmp_path, capsys):
    from mcap.reader import make_reader

    run = report_run["run"]
    log = tmp_path / "logs" / "log.mcap"
    assert mapqual(["ingest", str(run / "rec" / "run.mcap"), "-o", str(log)], capsys)[0] == 0
    with open(run / "rec" / "run.mcap", "rb") as fh:
        clouds = sum(1 for _s, ch, _m in make_reader(fh).iter_messages() if ch.topic == "/ouster/points")
    out = tmp_path / "r.html"
    code, err = mapqual(["report", str(log.parent), str(run / "rec"), "-o", str(out)], capsys)
    assert code == 0, err
    text = out.read_text()
    assert "Scan log log.mcap" in text and f"<td>scans</td><td class=\"num\">{clouds}</td>" in text
    assert (
        f"<td>/ouster/points</td><td class=\"num\">{clouds}</td>" in text
    )  # simulate's sidecar topic counts
    assert f"mapqual -q ingest {run / 'rec' / 'run.mcap'} -o {log}" in text
