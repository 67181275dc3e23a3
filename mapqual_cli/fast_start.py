"""A command's start-up without numba's BLAS and YAML probes (~0.2 s CPU of a ~1.3 s floor).

The first call of any numba kernel, even one loaded from the cache, imports numba's lowering
modules; one of them, ``numba.np.arraymath``, probes at import whether SciPy's BLAS is there
(``_check_blas`` imports ``scipy.linalg.cython_blas``, which imports all of ``scipy.linalg``).
Its answer only picks the inner loop of ``np.convolve``/``np.correlate`` inside numba code,
which mapqual's kernels do not use. The CLI process therefore answers that one probe "no"
without importing SciPy; every other import of ``scipy.linalg`` (the commands that need it,
numba's own ``ensure_blas`` when it compiles ``np.dot``) is untouched, and the hook removes
itself after the probe. Likewise numba's config imports PyYAML (~30 ms) only to read a
``.numba_config.yaml`` in the working folder: without that file, that import is refused too.
``MAPQUAL_FULL_START=1`` turns both off (benchmarks/bench_build_map.py
times both; docs/benchmarks.md gives the figures).
"""

from __future__ import annotations

import os
import sys
import types

# name imported -> (function, file) of numba's probe that is answered "not there"
_PROBES = {
    "scipy.linalg": ("_check_blas", os.path.join("numba", "np", "arraymath.py")),
    "scipy.linalg.cython_blas": ("_check_blas", os.path.join("numba", "np", "arraymath.py")),
    # numba's config imports PyYAML (~30 ms) only to read ./.numba_config.yaml
    "yaml": ("<module>", os.path.join("numba", "core", "config.py")),
}


class _SkipNumbaProbes:
    """A meta-path finder that refuses a module to numba's import-time probe of it only."""

    def __init__(self) -> None:
        self.pending: dict[str, tuple[str, str]] = {}

    def find_spec(self, name, path=None, target=None):
        probe = self.pending.get(name)
        if probe is None:
            return None
        frame: types.FrameType | None = sys._getframe(1)
        while frame is not None:
            code = frame.f_code
            if code.co_name == probe[0] and code.co_filename.endswith(probe[1]):
                self._done(probe)
                raise ImportError(f"{name}: not imported for numba's start-up probe (mapqual_cli.fast_start)")
            frame = frame.f_back
        self._done(probe)  # someone else wants it first: the probe will find it imported
        return None

    def _done(self, probe: tuple[str, str]) -> None:
        self.pending = {k: v for k, v in self.pending.items() if v != probe}
        if not self.pending:
            uninstall()


_FINDER = _SkipNumbaProbes()


def install() -> bool:
    """Install the hook unless turned off or too late (the probe ran); True when installed."""
    if os.environ.get("MAPQUAL_FULL_START", "") not in ("", "0"):
        return False
    pending = {}
    if "numba.np.arraymath" not in sys.modules and "scipy.linalg" not in sys.modules:
        pending.update({k: v for k, v in _PROBES.items() if k.startswith("scipy")})
    if "numba.core.config" not in sys.modules and "yaml" not in sys.modules:
        if not os.path.exists(".numba_config.yaml"):  # the file numba would read: then it needs yaml
            pending["yaml"] = _PROBES["yaml"]
    _FINDER.pending = pending
    if not pending:
        return False
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)
    return True


def uninstall() -> None:
    if _FINDER in sys.meta_path:
        sys.meta_path.remove(_FINDER)
