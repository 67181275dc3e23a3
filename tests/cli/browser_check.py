"""Render an HTML page in headless Chromium: screenshot + "did every image load, no script error".

Helper of the report and demo tests (not a test module). The page is copied with a small
checker script injected at the top of <head>: it records script errors on the root
element and, on ``load``, appends ``<div id="mapqual-check" data-images=N data-broken=[...]>``
listing the images that are not ``complete && naturalWidth > 0``; ``--dump-dom`` reads it back.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")

CHECKER = """<script>
window.addEventListener('error', function (e) {
  var d = document.documentElement;
  d.setAttribute('data-script-errors', (d.getAttribute('data-script-errors') || '') + (e.message || 'error') + ';');
}, true);
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); }).map(function (i) { return i.alt; });
  var m = document.createElement('div');
  m.id = 'mapqual-check';
  m.setAttribute('data-images', String(imgs.length));
  m.setAttribute('data-broken', JSON.stringify(bad));
  document.body.appendChild(m);
});
</script>"""


def find_chromium() -> str | None:
    for c in CHROMIUM_CANDIDATES:
        p = shutil.which(c)
        if p:
            return p
    return None


def _base(chromium: str, profile: Path) -> list[str]:
    return [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
    ]


def check_page(page: Path, work: Path, height: int = 2400) -> dict:
    """{'images': N, 'broken': [...], 'script_errors': str, 'screenshot': Path}."""
    chromium = find_chromium()
    assert chromium, "chromium not found"
    work.mkdir(parents=True, exist_ok=True)
    text = page.read_text(encoding="utf-8")
    assert "<head>" in text
    checked = work / f"checked_{page.name}"
    checked.write_text(text.replace("<head>", "<head>" + CHECKER, 1), encoding="utf-8")
    base = _base(chromium, work / "profile")
    dom = subprocess.run(
        [*base, "--virtual-time-budget=15000", "--dump-dom", checked.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout
    marker = re.search(r'<div id="mapqual-check" data-images="(\d+)" data-broken="([^"]*)"', dom)
    errors = re.search(r'<html[^>]*data-script-errors="([^"]*)"', dom)
    shot = work / f"{page.stem}.png"
    subprocess.run(
        [*base, f"--window-size=1280,{height}", f"--screenshot={shot}", checked.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return {
        "found": marker is not None,
        "images": int(marker.group(1)) if marker else -1,
        "broken": json.loads(marker.group(2).replace("&quot;", '"')) if marker else None,
        "script_errors": errors.group(1) if errors else "",
        "screenshot": shot,
        "dom": dom,
    }
