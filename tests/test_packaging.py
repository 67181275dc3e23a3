"""The wheel installs under one namespace: `mapqual.core`, `mapqual.formats`, `mapqual_cli`.

Built from this source tree and installed into an empty target folder, then imported by a
fresh interpreter from a neutral working directory: no generic top-level `core` or
`formats` import name may exist.
"""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_layout_and_imports(tmp_path):
    wheel_dir = tmp_path / "wheels"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheel_dir),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = wheel_dir.glob("mapqual-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"mapqual", "mapqual_cli"}
    assert "mapqual/core/grid.py" in names and "mapqual/formats/grid_npz.py" in names
    assert not any(n.startswith(("core/", "formats/")) for n in names)

    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    probe = (
        "import importlib.util, mapqual.core, mapqual.formats, mapqual_cli.main\n"
        f"assert mapqual.core.__file__.startswith({str(target)!r}), mapqual.core.__file__\n"
        "assert importlib.util.find_spec('core') is None\n"
        "assert importlib.util.find_spec('formats') is None\n"
        "print('ok')\n"
    )
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    res = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ok"
