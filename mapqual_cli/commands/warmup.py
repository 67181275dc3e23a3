"""``mapqual warmup``: compile every numba kernel once into numba's on-disk cache.

A fresh install compiles the kernels (``cache=True``) on first use: about 75 s spread over the
first build-map, eval-metrics and degrade-study. Warm-up runs the real commands, in this
process, on a tiny generated world in a temporary folder (gen-world, simulate, build-map,
convert to .ot and .bt, build-reference, eval-metrics with every metric and with the converged
Wasserstein solver, stats, plan-nbv, explore teleporting and driving with the path gain,
degrade-study, an LZF round trip), so the
kernels are compiled for the argument types of real runs (a kernel compiled for other types
would not help). The cache is NUMBA_CACHE_DIR when set, else the
``__pycache__`` folders beside the kernel modules. See docs/benchmarks.md ("First run").
"""

from __future__ import annotations

import os
import shlex
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import click

from mapqual_cli import CONTEXT_SETTINGS, ui


def warmup_steps(work: Path) -> list[tuple[str, list[str] | Callable[[], None]]]:
    """(label, argv or function) of the tiny pipeline run in WORK."""
    w = shlex.quote(str(work))
    lines = [
        ("gen-world", f"gen-world --asset trees --count 2 --size 16 --seed 1 -o {w}/world"),
        ("simulate", f"simulate --world {w}/world --experiment random --stops 2 --scans-per-stop 1 "
                     f"--seed 1 -o {w}/run.mcap"),
        ("build-map", f"build-map {w}/run.mcap -o {w}/map.npz"),
        ("convert .ot", f"convert {w}/map.npz {w}/map.ot"),
        ("convert .bt", f"convert {w}/map.ot {w}/map.bt"),
        ("read .bt", f"convert {w}/map.bt {w}/map_bt.npz"),
        ("build-reference", f"build-reference {w}/world -o {w}/ref.npz"),
        ("eval-metrics", f"eval-metrics --map {w}/map.npz --reference {w}/ref.npz --metrics all --no-plots "
                         f"-o {w}/metrics"),
        ("eval-metrics (converged)", f"eval-metrics --map {w}/map.npz --reference {w}/ref.npz --metrics wd "
                                     f"--wd-solver converged --no-plots -o {w}/metrics_converged"),
        ("stats", f"stats {w}/run.mcap --no-plots -o {w}/stats.npz"),
        ("plan-nbv", f"plan-nbv --map {w}/map.npz --stats {w}/stats.npz --pose 6 6 0 --policy nobs "
                     f"-o {w}/nbv"),
        ("explore", f"explore --world {w}/world --policy nobs --max-goals 1 --scans-per-stop 1 --seed 1 "
                    f"-o {w}/explore"),
        ("explore (drive, path gain)", f"explore --world {w}/world --policy nobs --max-goals 1 "
                                       f"--scans-per-stop 1 --seed 1 --discovered 1 --motion drive "
                                       f"--gain path --sweep-every 10 -o {w}/explore_drive"),
        ("degrade-study", f"degrade-study -r {w}/ref.npz --samples 2 --iterations 3 --serial --no-plots "
                          f"-o {w}/study"),
    ]  # fmt: skip
    steps: list[tuple[str, list[str] | Callable[[], None]]] = [(k, shlex.split(v)) for k, v in lines]
    return [*steps, ("LZF round trip", lzf_round_trip)]


def lzf_round_trip() -> None:
    """Compress and decompress bytes as PCD binary_compressed files do (no command writes them)."""
    from mapqual.formats.clouds.lzf import lzf_compress, lzf_decompress

    raw = bytes(range(256)) * 8
    if lzf_decompress(lzf_compress(raw), len(raw)) != raw:
        raise AssertionError("LZF round trip changed the data")


def cache_location() -> str:
    """Where numba keeps the compiled kernels."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return env if env else "__pycache__ folders beside the kernel modules (set NUMBA_CACHE_DIR to move it)"


@click.command("warmup", context_settings=CONTEXT_SETTINGS)
def warmup():
    """Compile every numba kernel once into numba's cache, so first runs skip compiling.

    A fresh install otherwise spends ~75 s compiling in its first build-map, eval-metrics and
    degrade-study. Runs a tiny pipeline (gen-world ... degrade-study) in a temporary folder,
    one line per step (a few minutes). The cache is NUMBA_CACHE_DIR when set, else
    __pycache__ beside the modules. `make setup` runs it.
    """
    from mapqual_cli.commands.demo import run_cli

    cli = click.get_current_context().find_root().command  # the `mapqual` group (as the demo)
    assert isinstance(cli, click.Group)
    start = time.perf_counter()
    done: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="mapqual-warmup-") as tmp:
        steps = warmup_steps(Path(tmp))
        previous_quiet = ui._STATE["quiet"]
        for i, (label, argv) in enumerate(steps, 1):
            t0 = time.perf_counter()
            ui._STATE["quiet"] = True  # the steps' own output is not the point
            try:
                run = (lambda: run_cli(cli, argv)) if isinstance(argv, list) else argv  # noqa: B023
                if not previous_quiet and ui.console().is_terminal:
                    with ui.console().status(f"[{i}/{len(steps)}] {label} ..."):
                        run()
                else:
                    run()
            finally:
                ui._STATE["quiet"] = previous_quiet
            done.append({"step": label, "seconds": time.perf_counter() - t0})
            say(f"[{i}/{len(steps)}] {label}: {done[-1]['seconds']:.1f} s")
    say(f"numba cache: {cache_location()}")
    say(f"warm-up took {time.perf_counter() - start:.1f} s")
    ui.result(steps=done, numba_cache=cache_location(), seconds=time.perf_counter() - start)


def say(text: str) -> None:
    """One plain line on stderr (not wrapped: the cache path stays whole), skipped with --quiet."""
    if not ui.quiet():
        click.echo(text, err=True)
