"""``mapqual warmup`` fills numba's cache for every kernel module, and a later run compiles nothing.

SLOW (about 2-3 min on 2 cores): warm-up compiles every ``cache=True`` kernel for real, in a
subprocess with a fresh NUMBA_CACHE_DIR (the package's own __pycache__ caches stay untouched).

* every module of core/ and formats/ that declares a ``cache=True`` kernel (found by reading
  the sources, not from warm-up's list) has index (.nbi) and code (.nbc) files in the cache;
* a small ``build-map`` afterwards, in another process with the same cache, adds no cache file
  (a kernel compiled for new argument types would add one).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
KERNEL = re.compile(r"@(numba\.)?njit\([^)]*cache\s*=\s*True")


def kernel_modules() -> set[str]:
    """Stem of every source file under core/ and formats/ with a cached numba kernel."""
    out = set()
    for folder in ("core", "formats"):
        for path in (ROOT / folder).rglob("*.py"):
            if KERNEL.search(path.read_text(encoding="utf-8")):
                out.add(path.stem)
    return out


def cache_files(cache: Path) -> list[str]:
    return sorted(str(p.relative_to(cache)) for p in cache.rglob("*") if p.suffix in (".nbi", ".nbc"))


def mapqual(args, env, cwd) -> subprocess.CompletedProcess:
    exe = [sys.executable, "-c", "from mapqual_cli.main import main; main()"]
    return subprocess.run([*exe, *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=600)


def test_warmup_fills_the_cache_and_build_map_compiles_nothing_new(tmp_path):
    cache = tmp_path / "numba_cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    res = mapqual(["warmup"], env, tmp_path)
    assert res.returncode == 0, res.stderr
    assert f"numba cache: {cache}" in res.stderr + res.stdout
    assert "warm-up took" in res.stderr + res.stdout

    files = cache_files(cache)
    expected = kernel_modules()
    assert len(expected) >= 10  # the scan found the kernels (15 modules when this was written)
    for suffix in (".nbi", ".nbc"):
        have = {Path(f).name.split(".")[0] for f in files if f.endswith(suffix)}
        assert expected <= have, f"no {suffix} files for {sorted(expected - have)}"

    for args in (
        "gen-world --asset trees --count 3 --size 18 --seed 4 -o world".split(),
        "simulate --world world --experiment random --stops 2 --seed 4 -o r.mcap".split(),
    ):
        res = mapqual(args, env, tmp_path)
        assert res.returncode == 0, res.stderr
    before = cache_files(cache)
    res = mapqual(["build-map", "r.mcap", "-o", "map.npz"], env, tmp_path)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "map.npz").is_file()
    assert cache_files(cache) == before, "build-map compiled kernels that warm-up had not"
