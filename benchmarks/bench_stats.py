"""Benchmark: viewpoint-statistics update speed on simulated Ouster OS1-16 scans.

Measures, on the same scans (16 × 512 rays, realistic ranges in a 60 m tree world with
walls): the rays/s of `ViewpointStats.update` (1 m cells, 32 sectors, 20 m max range) on
one core (CPU time of the process, best of ``--repeat``), as a multiple of the sensor's
real-time rate (82 k points/s; target ≥ 20×), and its ratio to the map update
(`OccupancyMapper`, 0.1 m voxels, same max range) on one thread and on all threads.

    python benchmarks/bench_stats.py [--scans 60] [--asset trees] [--count 50]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from machine import print_machine, record  # benchmarks/machine.py

REALTIME_POINTS_PER_S = 82_000  # Ouster OS1-16: 16 x 512 x 10 Hz


def make_scans(n: int, asset: str, count: int, seed: int):
    from mapqual.core.sim.lidar import LidarSimulator
    from mapqual.core.sim.world import generate_world

    world = generate_world(asset, count, size=60.0, seed=seed)
    sim = LidarSimulator(world.mesh, "os1-16", mount_height=0.6)
    rng = np.random.default_rng(seed)
    xy = world.random_free_positions(n, rng, 0.5)
    scans = []
    for (x, y), yaw in zip(xy, rng.uniform(-np.pi, np.pi, n)):
        T = np.eye(4)
        c, s = np.cos(yaw), np.sin(yaw)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        T[:2, 3] = (x, y)
        scans.append(sim.simulate_scan(T))
    return scans


def _clock():
    # CPU time of this process: on a shared machine wall time mostly measures the neighbours
    return time.process_time()


def time_stats(scans, repeat: int) -> float:
    from mapqual.core.stats.viewpoint_stats import ViewpointStats

    warm = ViewpointStats()
    warm.update(scans[0])  # JIT compile (cached after the first run)
    best = np.inf
    for _ in range(repeat):
        vs = ViewpointStats(cuboid=1.0, sectors=32, max_range=20.0)
        t0 = _clock()
        for s in scans:
            vs.update(s)
        best = min(best, _clock() - t0)
    return best


def time_mapper(scans, threads: int, repeat: int) -> float:
    from mapqual.core.mapping.mapper import OccupancyMapper

    OccupancyMapper(res=0.1, max_range=20.0, threads=threads).insert_scan(scans[0])
    best = np.inf
    for _ in range(repeat):
        m = OccupancyMapper(res=0.1, max_range=20.0, threads=threads)
        t0, w0 = _clock(), time.perf_counter()
        for s in scans:
            m.insert_scan(s)
        # multi-threaded runs: CPU time sums the threads, so take the wall time there
        best = min(best, (_clock() - t0) if threads == 1 else (time.perf_counter() - w0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=60)
    ap.add_argument("--asset", default="trees")
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print_machine()

    import numba

    numba.set_num_threads(1)  # the stats kernel is serial; pin numba for the one-core mapper run
    t0 = time.perf_counter()
    scans = make_scans(args.scans, args.asset, args.count, args.seed)
    rays = sum(len(s) for s in scans)
    print(
        f"{len(scans)} OS1-16 scans, {rays} returns ({rays / len(scans):.0f} per scan), "
        f"simulated in {time.perf_counter() - t0:.1f} s"
    )
    ranges = np.concatenate([np.linalg.norm(s.points - s.origin.astype(np.float32), axis=1) for s in scans])
    print(
        f"ranges: median {np.median(ranges):.1f} m, 90% {np.percentile(ranges, 90):.1f} m, "
        f"beyond 20 m {np.mean(ranges > 20) * 100:.0f}%"
    )

    t_stats = time_stats(scans, args.repeat)
    t_map1 = time_mapper(scans, 1, args.repeat)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    t_mapn = time_mapper(scans, numba.config.NUMBA_NUM_THREADS, args.repeat)

    rs = rays / t_stats
    print(
        f"stats update (1 core):          {rs / 1e6:6.2f} M rays/s = "
        f"{rs / REALTIME_POINTS_PER_S:5.1f}x real time "
        f"({t_stats / len(scans) * 1e3:.2f} ms/scan; target >= 20x)"
    )
    print(
        f"map update, 1 thread:           {rays / t_map1 / 1e6:6.2f} M rays/s = "
        f"{rays / t_map1 / REALTIME_POINTS_PER_S:5.1f}x real time"
    )
    print(
        f"map update, {numba.config.NUMBA_NUM_THREADS} threads:          {rays / t_mapn / 1e6:6.2f} M rays/s"
    )
    print(f"ratio stats / map (1 thread):   {t_map1 / t_stats:6.1f}x faster")
    print(f"ratio stats / map (all threads): {t_mapn / t_stats:5.1f}x faster")
    figures = {"scans": len(scans), "rays_per_s": rs, "realtime_ratio": rs / REALTIME_POINTS_PER_S}
    print(f"figures written to {record('bench_stats', {**figures, 'over_map_1thread': t_map1 / t_stats})}")


if __name__ == "__main__":
    main()
