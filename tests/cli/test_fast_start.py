"""mapqual_cli.fast_start: numba's first kernel call in the CLI process skips scipy.linalg."""

import os
import subprocess
import sys

SCRIPT = """
import sys
from mapqual_cli import fast_start
assert fast_start.install()
import numba, numpy as np
print("yaml", "yaml" in sys.modules, numba.core.config._HAVE_YAML)

@numba.njit
def total(a):
    s = 0.0
    for v in a:
        s += v
    return s

assert total(np.arange(4.0)) == 6.0  # the first dispatch imports numba.np.arraymath (the probe)
print("after-kernel", "scipy.linalg" in sys.modules, fast_start._FINDER in sys.meta_path)

@numba.njit
def dot(a, b):
    return np.dot(a, b)  # numba's own ensure_blas must still find scipy's BLAS

print("dot", dot(np.arange(3.0), np.ones(3)), "scipy.linalg" in sys.modules)
import scipy.linalg
print("det", scipy.linalg.det(np.eye(2) * 2))
import yaml
print("yaml-later", yaml.safe_load("a: 1"))
"""


def _run(cwd):
    env = {k: v for k, v in os.environ.items() if k != "MAPQUAL_FULL_START"}
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=300, cwd=cwd
    )
    assert res.returncode == 0, res.stderr
    return res.stdout.split("\n")


def test_the_probes_import_neither_scipy_linalg_nor_yaml_and_both_still_work(tmp_path):
    lines = _run(tmp_path)
    assert lines[0] == "yaml False False"  # numba's config went without PyYAML
    assert lines[1] == "after-kernel False False"  # skipped, and the hook removed itself
    assert lines[2] == "dot 3.0 True"  # np.dot compiled with scipy's BLAS, imported on demand
    assert lines[3] == "det 4.0"
    assert lines[4] == "yaml-later {'a': 1}"


def test_a_numba_config_file_keeps_yaml_for_numba(tmp_path):
    (tmp_path / ".numba_config.yaml").write_text("# nothing\n")
    lines = _run(tmp_path)
    assert lines[0] == "yaml True True"  # numba reads its config file as before
    assert lines[1] == "after-kernel False False"


def test_turned_off_by_the_environment(monkeypatch):
    from mapqual_cli import fast_start

    monkeypatch.setenv("MAPQUAL_FULL_START", "1")
    assert fast_start.install() is False
    assert fast_start._FINDER not in sys.meta_path
