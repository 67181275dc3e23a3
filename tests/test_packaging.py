"""The wheel installs under one namespace: `mapqual` (the API), `mapqual.core`,
`mapqual.formats`, `mapqual_cli`.

Built from this source tree and installed into an empty target folder, then imported by a
fresh interpreter from a neutral working directory: no generic top-level `core` or
`formats` import name may exist, the API (source folder mapqual_cli/api/) is `mapqual` and
not also `mapqual_cli.api`, and importing it loads neither numba nor open3d.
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
    assert "mapqual/core/base/grid.py" in names and "mapqual/formats/products/grid_npz.py" in names
    assert "mapqual/__init__.py" in names and "mapqual/quality.py" in names  # the API, from mapqual_cli/api/
    assert not any(n.startswith(("core/", "formats/", "mapqual_cli/api/")) for n in names)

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
        "import sys, mapqual\n"
        f"assert mapqual.__file__.startswith({str(target)!r}), mapqual.__file__\n"
        "assert mapqual.__version__ == mapqual.core.__version__ and 'evaluate' in mapqual.__all__\n"
        "assert 'numba' not in sys.modules and 'open3d' not in sys.modules\n"
        "res = mapqual.QualityResult({'cuboid_id': [3, 5], 'ahd@0.8': [0.1, 0.2]}, ['ahd@0.8'],\n"
        "    {'statistics': {'ahd@0.8': {'median': 0.15}}}, {}, {}, {})\n"
        "assert res.to_records()['cuboid_id'].tolist() == [3, 5] and res.medians() == {'ahd@0.8': 0.15}\n"
        "print('ok')\n"
    )
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    res = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ok"
