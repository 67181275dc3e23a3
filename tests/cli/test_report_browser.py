"""The demo's report as a reader sees it: rendered by headless Chromium at a 1400 px window.

A small quick demo (`mapqual demo --quick`, one tree, two stops: every step, so every section
kind the demo writes) produces the report. A COPY of the page gets a checker script at the
top of <head> that records script errors and, after ``load``, writes what the browser laid
out into the DOM (``--dump-dom`` reads it back): every image's decoded width and displayed
width, the rendered text of the page (``innerText``: what a reader sees, not the source), the
headline section, and what clicking a figure does (the CSS lightbox: the picture at its full
size in a fixed overlay, back on the second click). References: Chromium's own decoding
and layout, the demo's files on disk (R² in predictor/report.json).

A second Chromium run takes a full-page screenshot (the window as tall as the page): kept
in tmp_path and, when MAPQUAL_TEST_ARTEFACTS names a folder, copied there
(``report-browser.png``, with the page itself) for a person to look at (docs/report.md).

Chromium runs with --no-sandbox (CI runs as root, where the sandbox refuses to start) and a
timeout; the test is skipped, with the reason, only when no Chromium binary is installed.
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from mapqual_cli.main import main

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
WIDTH = 1400
TIMEOUT = 120  # seconds per Chromium run


def _chromium() -> str | None:
    for name in CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


needs_chromium = pytest.mark.skipif(
    _chromium() is None,
    reason="no Chromium binary (chromium / chromium-browser) on PATH; .ci/run installs it "
    "(apt-get install chromium)",
)

CHECKER = """<script>
(function () {
  var errors = [];
  window.addEventListener('error', function (e) { errors.push(String(e.message || e.type)); }, true);
  window.addEventListener('unhandledrejection', function (e) { errors.push('rejection: ' + e.reason); });
  window.addEventListener('load', function () {
    var out = {errors: errors, images: [], width: window.innerWidth};
    Array.prototype.forEach.call(document.images, function (im) {
      out.images.push({alt: im.alt, complete: im.complete, natural: im.naturalWidth,
                       shown: im.getBoundingClientRect().width});
    });
    out.text = document.body.innerText;
    var h = document.getElementById('headline');
    out.headline = h ? h.innerText : null;
    out.flags = Array.prototype.map.call(document.querySelectorAll('#headline .flag'),
                                         function (f) { return f.innerText; });
    out.height = document.documentElement.scrollHeight;
    var lab = document.querySelector('label.frame');
    if (lab) {
      var im = lab.querySelector('img');
      lab.click();
      var st = getComputedStyle(lab), r = lab.getBoundingClientRect();
      out.zoom = {position: st.position, frame: [r.width, r.height], shown: im.getBoundingClientRect().width,
                  natural: im.naturalWidth, viewport: [window.innerWidth, window.innerHeight]};
      lab.click();
      out.unzoom = getComputedStyle(lab).position;
    }
    var pre = document.createElement('pre');
    pre.id = 'mapqual-check';
    pre.textContent = JSON.stringify(out);
    document.body.appendChild(pre);
  });
})();
</script>"""


def _run(args: list[str], profile: Path) -> subprocess.CompletedProcess:
    cmd = [
        _chromium(),
        "--headless",
        "--no-sandbox",  # CI runs as root: Chromium's sandbox refuses to start there
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT)


@pytest.fixture(scope="module")
def demo_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("browser") / "demo"
    with pytest.raises(SystemExit) as e:
        main(["-q", "demo", "--quick", "--size", "12", "--trees", "1", "--stops", "2", "-o", str(out)])
    assert e.value.code == 0
    return out


@needs_chromium
def test_demo_report_in_chromium(demo_report, tmp_path):
    page = demo_report / "report.html"
    text = page.read_text(encoding="utf-8")
    assert text.count("<head>") == 1
    checked = tmp_path / "checked.html"  # a copy: the report itself is never changed
    checked.write_text(text.replace("<head>", "<head>" + CHECKER, 1), encoding="utf-8")

    res = _run(
        [f"--window-size={WIDTH},2000", "--virtual-time-budget=20000", "--dump-dom", checked.as_uri()],
        tmp_path / "profile",
    )
    m = re.search(r'<pre id="mapqual-check">(.*?)</pre>', res.stdout, re.S)
    assert m, f"the checker did not run (page not loaded?): {res.stderr[-2000:]}"
    got = json.loads(html.unescape(m.group(1)))

    assert got["errors"] == []
    assert got["width"] == WIDTH
    # every picture the demo drew is on the page, decoded, and shown at least 600 px wide
    pictures = list(demo_report.rglob("*.png"))
    assert len(got["images"]) >= len(pictures) >= 5
    for im in got["images"]:
        assert im["complete"] and im["natural"] > 0, im["alt"]
        assert im["shown"] >= 600, (im["alt"], im["shown"])
    # nothing of the Markdown files' provenance comments (or any comment) reaches the reader
    assert "<!--" not in got["text"] and "mapqual: {" not in got["text"]
    assert not re.search(r"\b(True|False|None)\b", got["text"]), "a Python value shows through"
    assert "sections from demo" in got["text"] and "sections from ." not in got["text"]
    # the headline: first section, one line per stage, with the numbers of the files
    assert got["headline"] and got["headline"].startswith("What this shows")
    assert got["text"].index("What this shows") < got["text"].index("How this was produced")
    reports = json.loads((demo_report / "predictor" / "report.json").read_text())["reports"]
    for r in reports:
        assert (
            f"{r['target']} on U_{r['set']} {r['r2_test']:.2f} (train {r['r2_train']:.2f}" in got["headline"]
        )
        low = f"low test R² {r['r2_test']:.2f} for {r['target']}"
        assert (low in " ".join(got["flags"])) == (r["r2_test"] < 0.3)
    # a click opens the figure full size in a fixed overlay; a second click closes it
    z = got["zoom"]
    assert z["position"] == "fixed" and z["frame"] == z["viewport"]
    assert abs(z["shown"] - z["natural"]) <= 1
    assert got["unzoom"] != "fixed"

    # the full page as a picture, for a person to look at
    height = min(max(int(got["height"]), 2000), 16000)
    shot = tmp_path / "report-browser.png"
    res = _run(
        [f"--window-size={WIDTH},{height}", f"--screenshot={shot}", page.as_uri()], tmp_path / "profile"
    )
    assert shot.is_file(), res.stderr[-2000:]
    from PIL import Image

    with Image.open(shot) as img:
        assert img.size == (WIDTH, height)
        lo, hi = img.convert("L").getextrema()
    assert hi - lo > 100  # a page, not a blank picture
    keep = os.environ.get("MAPQUAL_TEST_ARTEFACTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        shutil.copy2(shot, Path(keep) / shot.name)
        shutil.copy2(page, Path(keep) / "report-browser.html")
