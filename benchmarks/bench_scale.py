"""Benchmark: tiled mapping on Dask (`build-map --tile`) vs the single-process map, on 1 and 2 workers.

Scene: a generated forest (`bench_build_map.tree_scene`: ground, border walls, bare trees with
tilted branches) of ``--size`` metres a side and ``--trees`` trees, driven over in a lawnmower
path (rows ``size/10`` apart, so about ``10·size`` metres) by an OS1-16-like sensor (16
channels, 512 columns, 0.6 m high), ``--scans`` sweeps evenly along the path, max range 20 m,
0.1 m voxels. The issue's full size is ``--size 400 --trees 1500 --scans 2000`` (4 km); the
defaults are smaller so that ``make bench`` stays short.

Runs, each as its own ``mapqual`` process on the same scan log: ``build-map`` (one thread),
then ``build-map --tile T --workers 1`` and ``--workers 2`` (local clusters). Reported: wall
time, points/s, peak RSS (single process: the child's ``ru_maxrss``; tiled: the busiest
worker's, from the summary), the 2-worker / 1-worker speed-up (target ≥ 1.7), the RSS ratio
worker / single process (target ≤ 1/3), identical maps (the merged tiles' tree bytes against
the single-process ``.ot``), and the projection for a 1 km² survey of 2·10⁹ points on N
workers from the measured per-point cost of the tile tasks. Figures go to
``benchmarks/results/bench_scale.json``.

    python benchmarks/bench_scale.py [--size 120] [--trees 120] [--scans 300] [--tile 32]

On a shared machine only the ratios of one run mean something (CPU seconds are printed too).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_build_map import tree_data, tree_scene  # benchmarks/bench_build_map.py
from machine import print_machine, record  # benchmarks/machine.py


def lawnmower(size: float, n: int, margin: float = 5.0) -> tuple[np.ndarray, float]:
    """``n`` (x, y) positions evenly spaced along rows ``size/10`` apart over the square."""
    half = size / 2 - margin
    rows = np.arange(-half, half + 1e-9, size / 10)
    corners = []
    for i, y in enumerate(rows):
        xs = (-half, half) if i % 2 == 0 else (half, -half)
        corners += [(xs[0], y), (xs[1], y)]
    c = np.array(corners)
    seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.linspace(0, s[-1], n)
    return np.stack([np.interp(t, s, c[:, 0]), np.interp(t, s, c[:, 1])], 1), float(s[-1])


def sweeps(scene, positions, rng, height=0.6, min_range=0.3):
    """One OS1-16-like sweep (`Scan`) per position, heading along the path; streamed."""
    import open3d as o3d

    from mapqual.core.base.scan import Scan

    el = np.deg2rad(np.linspace(22.5, -22.5, 16))
    az = -2 * np.pi * np.arange(512) / 512
    E, A = np.meshgrid(el, az, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    for i, (x, y) in enumerate(positions):
        o = np.array([x, y, height])
        rays = np.hstack([np.broadcast_to(o, dirs.shape), dirs]).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        ok = np.isfinite(t) & (t > min_range)
        r = t[ok] + rng.normal(0, 0.008, ok.sum())
        yield Scan(i * 100_000_000, o, [0, 0, 0, 1], (o + dirs[ok] * r[:, None]).astype(np.float32))


def run(line: list[str]) -> tuple[dict, float, float, float]:
    """One ``mapqual --json`` process: its summary, wall and CPU seconds, the child's peak RSS (MiB)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "mapqual_cli.main", "--json", *line], capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode:
        raise SystemExit(f"mapqual {' '.join(line)}: exit {res.returncode}\n{res.stderr}")
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return json.loads(res.stdout), wall, cpu, after.ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=120.0)
    ap.add_argument("--trees", type=int, default=120)
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--tile", type=float, default=32.0)
    ap.add_argument("--max-range", type=float, default=20.0)
    a = ap.parse_args()
    print_machine()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        scene = tree_scene(rng, size=a.size, trees=a.trees)
        pos, length = lawnmower(a.size, a.scans)
        from mapqual.formats.recordings.scanlog import write_scanlog

        log = write_scanlog(d / "run.mcap", sweeps(scene, pos, rng))
        print(
            f"world {a.size:g} m, {a.trees} trees, {a.scans} sweeps over {length / 1000:.2f} km "
            f"({time.perf_counter() - t0:.1f} s to generate)",
            flush=True,
        )
        common = ["--max-range", f"{a.max_range:g}", "--res", "0.1"]
        single, w_single, c_single, rss_single = run(
            ["build-map", str(log), *common, "--threads", "1", "-o", str(d / "whole.ot")]
        )
        points = int(single["points_inserted"])
        print(
            f"single process: {w_single:.1f} s wall ({c_single:.1f} s CPU), "
            f"{points / w_single:,.0f} points/s, peak RSS {rss_single:.0f} MiB",
            flush=True,
        )
        tiled = {}
        for n in (1, 2):
            out = d / f"w{n}.tiles"
            s, wall, cpu, _ = run(
                ["build-map", str(log), *common, "--tile", f"{a.tile:g}", "--workers", str(n), "-o", str(out)]
            )
            run(["convert", str(out), str(d / f"w{n}.ot")])
            same = tree_data(d / f"w{n}.ot") == tree_data(d / "whole.ot")
            tiled[n] = dict(summary=s, wall=wall, cpu=cpu, same=same)
            print(
                f"tiled, {n} worker(s): {wall:.1f} s wall (tiles {s['time_tiles_s']:.1f} s, "
                f"tasks summed {s['time_tasks_s']:.1f} s), {points / wall:,.0f} points/s, "
                f"{s['tiles_written']} tiles, peak RSS per worker {s['peak_rss_per_worker_mib']:.0f} MiB, "
                f"map identical: {same}",
                flush=True,
            )
    speedup = tiled[1]["summary"]["time_tiles_s"] / tiled[2]["summary"]["time_tiles_s"]
    rss_ratio = tiled[2]["summary"]["peak_rss_per_worker_mib"] / rss_single
    per_point = tiled[1]["summary"]["cpu_tasks_s"] / points  # task CPU seconds per point of the run
    print(
        f"CPU: single process {c_single:.1f} s, tile tasks summed {tiled[1]['summary']['cpu_tasks_s']:.1f} s "
        f"(1 worker), {tiled[2]['summary']['cpu_tasks_s']:.1f} s (2 workers)"
    )
    print(f"2 workers / 1 worker (tile phase): {speedup:.2f}x (target >= 1.7)")
    print(f"peak RSS per worker / single process: {rss_ratio:.2f} (target <= 0.33)")
    for n in (1, 8, 32, 128):
        hours = 2e9 * per_point / n / 3600
        print(f"projection, 1 km^2 / 2e9 points on {n} workers: {hours:.2f} h (tile tasks' CPU)")
    record(
        "bench_scale",
        {
            "size_m": a.size,
            "trees": a.trees,
            "scans": a.scans,
            "path_km": length / 1000,
            "tile_m": a.tile,
            "points": points,
            "single_wall_s": w_single,
            "single_peak_rss_mib": rss_single,
            "tiled_1_wall_s": tiled[1]["wall"],
            "tiled_2_wall_s": tiled[2]["wall"],
            "speedup_2_over_1": speedup,
            "rss_ratio_worker_over_single": rss_ratio,
            "identical": all(t["same"] for t in tiled.values()),
            "task_cpu_seconds_per_point": per_point,
            "single_cpu_s": c_single,
        },
    )


if __name__ == "__main__":
    main()
