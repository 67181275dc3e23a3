"""One line naming the machine a benchmark ran on, printed first by every script.

The absolute figures (seconds, the thesis' microseconds) differ several-fold between the
machines this project is measured on; the ratios to a peer timed in the same run travel
better. Printing the processor with every run ties each figure to its machine.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"  # NAME.json per script; perf_table.py reads them


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown processor"


def _llvm_cpu() -> str:
    try:
        import llvmlite.binding as llvm

        return llvm.get_host_cpu_name()
    except Exception:
        return "?"


def describe() -> str:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (
        f"machine: {_cpu_model()} ({_llvm_cpu()}), {cores} cores usable, "
        f"Python {platform.python_version()}, {now}"
    )


def print_machine() -> None:
    print(describe(), flush=True)


def record(name: str, figures: dict, merge: bool = False) -> Path:
    """Write a script's headline figures to ``benchmarks/results/NAME.json`` (with the machine
    line and the date) for ``benchmarks/perf_table.py``, which regenerates the README's table.
    ``merge``: keep the figures of the last run that this one does not give (a run of some parts)."""
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.json"
    old = json.loads(path.read_text(encoding="utf-8")) if merge and path.is_file() else {}
    data = {
        **old,
        "machine": describe(),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"),
        **figures,
    }
    path.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    return path
