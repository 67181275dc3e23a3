"""A Ctrl-C that native code swallows still stops the command (issue 21, "Interrupted runs").

During numba's compilation LLVM calls back into Python (llvmlite's object-cache hooks, ctypes
callbacks); a SIGINT that arrives meanwhile raises its KeyboardInterrupt inside the callback,
ctypes reports it as "Exception ignored" and goes on, and the command went on compiling and
running (measured: `mapqual build-map` with a fresh NUMBA_CACHE_DIR, SIGINT 30 s into the
compile, ended 3.7 s later in numba's traceback "RuntimeError: no compiled object yet for
<Library '_apply_scan'>", exit 1). Here the same swallowing is real — libc's qsort calling a
ctypes callback that receives the SIGINT — only its place (inside the scan source) is chosen.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

import numpy as np
import pytest
from cli_helpers import run_cli

from mapqual.core.base.scan import Scan
from mapqual.formats.recordings import scanlog as scanlog_module
from mapqual.formats.recordings.scanlog import write_scanlog

pytestmark = pytest.mark.skipif(os.name != "posix", reason="SIGINT sent with os.kill, libc's qsort")


def swallowed_ctrl_c() -> None:
    """Send this process SIGINT while C code runs a ctypes callback: the KeyboardInterrupt is
    raised inside the callback, and ctypes swallows it."""
    cmp_type = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_int))

    def cmp(a, b):
        os.kill(os.getpid(), signal.SIGINT)  # the handler runs at the next bytecode: in here
        return a[0] - b[0]

    values = (ctypes.c_int * 2)(2, 1)
    callback = cmp_type(cmp)
    ctypes.CDLL(None).qsort(values, 2, ctypes.sizeof(ctypes.c_int), callback)


@pytest.fixture
def scanlog(tmp_path):
    rng = np.random.default_rng(2)
    scans = []
    for i in range(4):
        o = np.array([0.3 * i, 0.0, 1.0])
        d = rng.normal(size=(300, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        scans.append(
            Scan(i * 10**8, o, [0, 0, 0, 1], (o + d * rng.uniform(1, 4, (300, 1))).astype(np.float32))
        )
    return write_scanlog(tmp_path / "in" / "run.mcap", scans)


@pytest.fixture
def ctrl_c_in_first_scan(monkeypatch):
    """The scan log's first scan swallows a Ctrl-C (then ``then()`` runs, if given); what
    reaches ``sys.unraisablehook`` (ctypes' report of a swallowed exception) is collected."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal's foreground job
    reported = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: reported.append(u.exc_type))
    real_iter = scanlog_module.ScanLog.__iter__
    state = {"then": None, "swallowed": False}

    def iterate(self):
        from mapqual.core.base import interrupt

        for k, scan in enumerate(real_iter(self)):
            if k == 0:
                swallowed_ctrl_c()
                state["swallowed"] = interrupt.requested()  # the handler ran; qsort returned all the same
                if state["then"] is not None:
                    state["then"]()
            yield scan

    monkeypatch.setattr(scanlog_module.ScanLog, "__iter__", iterate)
    yield state, reported
    signal.signal(signal.SIGINT, previous)


def test_a_swallowed_ctrl_c_stops_the_command_at_its_next_step(
    tmp_path, scanlog, capsys, ctrl_c_in_first_scan
):
    state, reported = ctrl_c_in_first_scan
    out = tmp_path / "maps" / "map.ot"
    code, _, err = run_cli(["build-map", scanlog, "-o", out], capsys)
    assert state["swallowed"] and reported == []  # ctypes swallowed it; its report is left out
    assert code == 130, err  # it ran to the end before (exit 0, the map written)
    assert [ln for ln in err.splitlines() if ln.strip()] == ["mapqual: aborted"]  # as any Ctrl-C
    assert not out.parent.exists()  # nothing written, not even the output's folder
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back after the command


def test_the_error_a_swallowed_ctrl_c_leads_to_is_the_interrupt(
    tmp_path, scanlog, capsys, ctrl_c_in_first_scan
):
    state, reported = ctrl_c_in_first_scan

    def numba_fails():  # what numba's cache raised after llvmlite's notify hook lost the interrupt
        raise RuntimeError("no compiled object yet for <Library '_apply_scan' at 0x7fd0cb307d10>")

    state["then"] = numba_fails
    out = tmp_path / "maps" / "map.ot"
    code, _, err = run_cli(["build-map", scanlog, "-o", out], capsys)
    assert state["swallowed"] and reported == [] and code == 130, err
    assert [ln for ln in err.splitlines() if ln.strip()] == ["mapqual: interrupted"]
    assert "Traceback" not in err and not out.parent.exists()


def test_without_a_ctrl_c_that_error_keeps_its_traceback(tmp_path, scanlog, capsys, monkeypatch):
    """The request is cleared when a command starts: an interrupted run before does not turn a
    later bug into an interrupt."""
    from mapqual.core.base import interrupt

    interrupt.request()  # left over (a run interrupted in this process)

    def fails(self):
        raise RuntimeError("no compiled object yet for <Library '_apply_scan'>")
        yield  # a generator, as the real one

    monkeypatch.setattr(scanlog_module.ScanLog, "__iter__", fails)
    with pytest.raises(RuntimeError, match="no compiled object yet"):
        run_cli(["build-map", scanlog, "-o", tmp_path / "maps" / "map.ot"], capsys)
    assert not interrupt.requested() and not (tmp_path / "maps").exists()


def test_a_ctrl_c_swallowed_after_the_last_step_publishes_nothing(tmp_path, scanlog, capsys, monkeypatch):
    """Swallowed while the map is written (its encoder compiles there, after the mapping loop's
    last progress step): the atomic write publishes nothing; exit 130 (it once ended 0)."""
    from mapqual.formats.octomap import tree_files

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    real = tree_files._ot_buffer

    def encoding(*a, **k):
        swallowed_ctrl_c()
        return real(*a, **k)

    monkeypatch.setattr(sys, "unraisablehook", lambda u: None)
    monkeypatch.setattr(tree_files, "_ot_buffer", encoding)
    out = tmp_path / "maps" / "map.ot"
    try:
        code, _, err = run_cli(["build-map", scanlog, "-o", out], capsys)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert code == 130 and [ln for ln in err.splitlines() if ln.strip()] == ["mapqual: aborted"], err
    assert not out.parent.exists()
