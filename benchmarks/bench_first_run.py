"""Benchmark: first run after a fresh install (numba compiles) against later runs and `mapqual warmup`.

With a fresh NUMBA_CACHE_DIR (a temporary folder, so the package's own caches stay untouched),
each command runs three times as its own process on the same small inputs (a 20 m tree world,
4 stops of a simulated drive): cold (first run: compiles every kernel it needs), warm (second
run: loads them from the cache) and, with another fresh cache, after ``mapqual warmup``. Prints
the wall times, cold / warm and after-warm-up / warm (the target: ≈ 1) and the warm-up's own
time. Slow (several minutes: it compiles everything twice); run it once.

    python benchmarks/bench_first_run.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import print_machine, record  # benchmarks/machine.py

SETUP = [
    "gen-world --asset trees --count 4 --size 20 --seed 3 -o world",
    "simulate --world world --experiment random --stops 4 --scans-per-stop 2 --seed 3 -o run.mcap",
    "build-reference world -o ref.npz",
]
COMMANDS = {
    "build-map": "build-map run.mcap -o map_{t}.npz",
    "eval-metrics": "eval-metrics --map map_{t}.npz --reference ref.npz --no-plots -o metrics_{t}",
    "degrade-study": "degrade-study -r ref.npz --samples 4 --iterations 10 --serial --no-plots -o study_{t}",
    "stats": "stats run.mcap --no-plots -o stats_{t}.npz",
    "plan-nbv": "plan-nbv --map map_{t}.npz --stats stats_{t}.npz --pose {pose} --policy nobs -o nbv_{t}",
}


def mapqual(line: str, cache: Path, cwd: Path) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    exe = [sys.executable, "-c", "from mapqual_cli.main import main; main()"]
    t0 = time.perf_counter()
    res = subprocess.run([*exe, *line.split()], env=env, cwd=cwd, capture_output=True, text=True)
    if res.returncode:
        raise SystemExit(f"mapqual {line}: exit {res.returncode}\n{res.stderr}")
    return time.perf_counter() - t0


def main() -> None:
    print_machine()
    with tempfile.TemporaryDirectory(prefix="mapqual-first-run-") as tmp:
        work = Path(tmp)
        setup_cache = work / "cache_setup"
        for line in SETUP:
            mapqual(line, setup_cache, work)
        from mapqual_cli.demo_plan import last_pose

        pose = " ".join(f"{v:.3f}" for v in last_pose(work / "run.mcap"))  # a free cell of the run
        cold_cache, warm_cache = work / "cache_cold", work / "cache_warmup"
        times: dict[str, dict[str, float]] = {name: {} for name in COMMANDS}
        for tag in ("cold", "warm"):
            for name, line in COMMANDS.items():
                times[name][tag] = mapqual(line.format(t=tag, pose=pose), cold_cache, work)
        warmup_s = mapqual("warmup", warm_cache, work)
        for name, line in COMMANDS.items():
            times[name]["after"] = mapqual(line.format(t="after", pose=pose), warm_cache, work)

    head = ("command", "cold s", "warm s", "after warmup s", "cold/warm", "after/warm")
    print(f"{head[0]:<15}{head[1]:>9}{head[2]:>9}{head[3]:>16}{head[4]:>11}{head[5]:>12}")
    for name, t in times.items():
        print(
            f"{name:<15}{t['cold']:9.1f}{t['warm']:9.1f}{t['after']:16.1f}"
            f"{t['cold'] / t['warm']:11.2f}{t['after'] / t['warm']:12.2f}"
        )
    cold = sum(t["cold"] for t in times.values())
    warm = sum(t["warm"] for t in times.values())
    after = sum(t["after"] for t in times.values())
    print(f"{'total':<15}{cold:9.1f}{warm:9.1f}{after:16.1f}{cold / warm:11.2f}{after / warm:12.2f}")
    print(f"mapqual warmup: {warmup_s:.1f} s (saves {cold - after:.1f} s over these five first runs)")
    worst = max(times, key=lambda k: times[k]["after"] / times[k]["warm"])
    figures = {
        "commands": {k: {tag: round(v, 3) for tag, v in t.items()} for k, t in times.items()},
        "warmup_s": round(warmup_s, 3),
        "total": {"cold": round(cold, 3), "warm": round(warm, 3), "after": round(after, 3)},
        "worst_after_ratio": round(times[worst]["after"] / times[worst]["warm"], 3),
        "worst_command": worst,
    }
    print(f"figures written to {record('bench_first_run', figures)}")


if __name__ == "__main__":
    main()
