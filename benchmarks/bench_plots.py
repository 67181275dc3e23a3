"""What the figures cost: the share of each command's wall time spent drawing (issue 22).

Every public function of ``mapqual_cli.plots`` is wrapped by a timer; the commands run in this
process (as ``mapqual demo`` runs its steps), so each command's wall time and the time inside
its figure functions come from the same run. Targets: figures <= 25 % of every command's
wall time; eval-metrics on a whole 60 x 60 x 6 m map at 0.1 m (all default metrics) with
figures <= 1.5x its ``--no-plots`` time.

1. ``demo``: the demo's steps with figures, each command's wall time and figure time, on a
   world of the other benchmarks' size by default (60 m, 50 trees, as bench_stats.py and
   bench_nbv.py; 20 stops); ``--size 25 --trees 12 --stops 12`` is `mapqual demo`'s own.
2. ``degrade``: degrade-study on the demo's reference (``--samples``, 200 iterations, serial).
3. ``map``: eval-metrics on the bench_metrics.py tree world (60 x 60 x 6 m, 0.1 m, degraded
   map), once with ``--no-plots`` and once with figures.

Run: ``.venv/bin/python benchmarks/bench_plots.py [--parts demo,degrade,map] [--size 60]``.
The machine is shared: only the ratios of one run are comparable.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import importlib.util
import inspect
import tempfile
import time
from pathlib import Path

from machine import print_machine  # benchmarks/machine.py

PLOT_MODULES = ("degradation", "map_preview", "metrics", "nbv", "previews", "stats")


class FigureClock:
    """Seconds spent inside the wrapped figure functions (nested calls counted once)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.cpu = 0.0
        self.calls = 0
        self._depth = 0

    def wrap(self, f):
        params = inspect.signature(f).parameters
        takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())

        @functools.wraps(f)
        def timed(*a, **k):
            if not takes_any:  # an older version (--plots-from) may lack a newer keyword
                k = {key: v for key, v in k.items() if key in params}
            if self._depth:
                return f(*a, **k)
            self._depth += 1
            t, c = time.perf_counter(), time.process_time()
            try:
                return f(*a, **k)
            finally:
                self._depth -= 1
                self.seconds += time.perf_counter() - t
                self.cpu += time.process_time() - c
                self.calls += 1

        return timed

    def install(self, plots_from: Path | None = None) -> None:
        for name in PLOT_MODULES:
            if plots_from is not None and (plots_from / f"{name}.py").is_file():
                import sys

                spec = importlib.util.spec_from_file_location(
                    f"mapqual_cli.plots.{name}", plots_from / f"{name}.py"
                )
                mod = importlib.util.module_from_spec(spec)
                sys.modules[spec.name] = mod
                spec.loader.exec_module(mod)
                import mapqual_cli.plots as package

                setattr(package, name, mod)
            mod = importlib.import_module(f"mapqual_cli.plots.{name}")
            for attr, obj in list(vars(mod).items()):
                if (
                    inspect.isfunction(obj)
                    and obj.__module__ == mod.__name__
                    and not attr.startswith("_")
                    and attr not in ("metric_label", "column_heights", "height_map")
                ):
                    setattr(mod, attr, self.wrap(obj))


CLOCK = FigureClock()
RESULTS: dict = {}  # what main() records for benchmarks/perf_table.py


def _entry(wall: float, fig: float, cpu: float, fig_cpu: float) -> dict:
    return {
        "wall": round(wall, 3),
        "figures": round(fig, 3),
        "share": round(fig / wall, 4) if wall > 0 else 0.0,
        "cpu_share": round(fig_cpu / cpu, 4) if cpu > 0 else 0.0,
    }


def run_command(argv: list[str]) -> tuple[float, float, float, float]:
    """(wall s, figure wall s, CPU s, figure CPU s) of ``mapqual -q ARGV`` run in this process."""
    from mapqual_cli.commands.demo import run_cli
    from mapqual_cli.main import cli

    f0, c0, t0, p0 = CLOCK.seconds, CLOCK.cpu, time.perf_counter(), time.process_time()
    run_cli(cli, argv)
    return time.perf_counter() - t0, CLOCK.seconds - f0, time.process_time() - p0, CLOCK.cpu - c0


def line(name: str, wall: float, fig: float, cpu: float, fig_cpu: float, extra: str = "") -> str:
    share = fig / wall if wall > 0 else 0.0
    ok = "ok" if share <= 0.25 else "MISSED"
    return (
        f"{name:18s} {wall:7.2f} s wall, figures {fig:6.2f} s = {share:5.1%} (target <= 25 %: {ok}); "
        f"CPU {cpu:7.2f} s, figures {fig_cpu:6.2f} s = {fig_cpu / cpu if cpu > 0 else 0:5.1%}{extra}"
    )


def part_demo(folder: Path, size: float, trees: int, stops: int) -> None:
    import mapqual_cli.commands.demo as demo_mod
    from mapqual_cli.main import cli

    records = []
    real = demo_mod.run_cli

    def timed_run_cli(group, argv):
        f0, c0, t0, p0 = CLOCK.seconds, CLOCK.cpu, time.perf_counter(), time.process_time()
        try:
            real(group, argv)
        finally:
            records.append(
                (
                    argv[0],
                    time.perf_counter() - t0,
                    CLOCK.seconds - f0,
                    time.process_time() - p0,
                    CLOCK.cpu - c0,
                )
            )

    demo_mod.run_cli = timed_run_cli
    try:
        argv = [
            "demo",
            "-o",
            str(folder),
            "--size",
            f"{size:g}",
            "--trees",
            str(trees),
            "--stops",
            str(stops),
        ]
        t = time.perf_counter()
        cli.main(["-q", *argv], prog_name="mapqual", standalone_mode=False)
        total = time.perf_counter() - t
    finally:
        demo_mod.run_cli = real
    print(f"\n== demo ({size:g} m, {trees} trees, {stops} stops) with figures: {total:.1f} s")
    for name, *times in records:
        print(line(name, *times))
        RESULTS.setdefault("demo", {})[name] = _entry(*times)
    RESULTS["demo_world"] = {"size": size, "trees": trees, "stops": stops}


def part_degrade(folder: Path, samples: int) -> None:
    ref = folder / "reference" / "reference.npz"
    if not ref.is_file():
        print("\n== degrade-study: skipped (needs the demo's reference: run the demo part first)")
        return
    base = ["degrade-study", str(ref), "--samples", str(samples), "--serial"]
    w0, *_ = run_command([*base, "--no-plots", "-o", str(folder / "deg_noplots")])
    times = run_command([*base, "-o", str(folder / "deg")])
    print(f"\n== degrade-study, {samples} cuboids x 6 models x 201 states, serial")
    print(line("degrade-study", *times, f"; --no-plots {w0:.2f} s wall, ratio {times[0] / w0:.2f}x"))
    RESULTS["degrade_study"] = {
        **_entry(*times),
        "no_plots_wall": round(w0, 3),
        "ratio": round(times[0] / w0, 3),
    }


def part_map(folder: Path) -> None:
    from bench_metrics import degraded_map, tree_reference  # benchmarks/bench_metrics.py

    from mapqual.formats.products.grid_npz import save_grid_npz

    ref = tree_reference()
    mp = degraded_map(ref)
    save_grid_npz(ref, folder / "ref.npz")
    save_grid_npz(mp, folder / "map.npz")
    del ref, mp
    base = ["eval-metrics", "--map", str(folder / "map.npz"), "--reference", str(folder / "ref.npz")]
    w0, _, c0, _ = run_command([*base, "--no-plots", "-o", str(folder / "m_noplots")])
    wall, fig, cpu, fig_cpu = run_command([*base, "-o", str(folder / "m_plots")])
    n = len(list((folder / "m_plots").glob("*.png")))
    print("\n== eval-metrics, whole 60 x 60 x 6 m map at 0.1 m, 1 m cuboids, default metrics")
    print(line("eval-metrics", wall, fig, cpu, fig_cpu, f"; {n} PNG files"))
    ratio = wall / w0
    RESULTS["eval_metrics_whole_map"] = {
        **_entry(wall, fig, cpu, fig_cpu),
        "no_plots_wall": round(w0, 3),
        "ratio": round(ratio, 3),
        "cpu_ratio": round(cpu / c0, 3),
    }
    print(
        f"eval-metrics with figures {wall:.2f} s vs --no-plots {w0:.2f} s: ratio {ratio:.2f}x "
        f"(target <= 1.5x: {'ok' if ratio <= 1.5 else 'MISSED'}); CPU {cpu:.2f} s vs {c0:.2f} s, "
        f"{cpu / c0:.2f}x; without the figures' own time {wall / max(wall - fig, 1e-9):.2f}x"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default="demo,degrade,map", help="comma list of demo, degrade, map")
    ap.add_argument("--size", type=float, default=60.0, help="demo world side (m)")
    ap.add_argument("--trees", type=int, default=50)
    ap.add_argument("--stops", type=int, default=20)
    ap.add_argument("--samples", type=int, default=24, help="degrade-study cuboids")
    ap.add_argument(
        "--keep", type=Path, default=None, help="write into this folder (kept) instead of a temporary one"
    )
    ap.add_argument(
        "--plots-from",
        type=Path,
        default=None,
        help="a folder of other versions of mapqual_cli/plots/*.py to time instead (e.g. the last commit's)",
    )
    args = ap.parse_args()
    print_machine()
    CLOCK.install(args.plots_from)
    if args.plots_from:
        print(f"figures: the modules in {args.plots_from}")
    from mapqual_cli import ui

    ui.configure(verbose=0, quiet=True, log_file=None)  # as ``mapqual -q``
    parts = {p.strip() for p in args.parts.split(",")}
    with tempfile.TemporaryDirectory(prefix="bench_plots_") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        if "demo" in parts:
            part_demo(folder / "demo", args.size, args.trees, args.stops)
        if "degrade" in parts:
            part_degrade(folder / "demo", args.samples)
        if "map" in parts:
            part_map(folder)
    import machine

    if RESULTS and args.plots_from is None and hasattr(machine, "record"):
        import json

        previous = machine.RESULTS / "bench_plots.json"  # parts not run now keep their last figures
        kept = json.loads(previous.read_text()) if previous.is_file() else {}
        kept = {
            k: v
            for k, v in kept.items()
            if k in ("demo", "demo_world", "degrade_study", "eval_metrics_whole_map")
        }
        print(f"recorded in {machine.record('bench_plots', {**kept, **RESULTS})}")


if __name__ == "__main__":
    main()
