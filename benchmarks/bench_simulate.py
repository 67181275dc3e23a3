"""Benchmark: simulated Ouster OS1-16 sweeps per second in a 100-tree world, against the floor.

In one run, on the same world and the same rays:

* the floor: open3d's bare ``RaycastingScene.cast_rays`` on precomputed rays, one call per
  sweep (16 x 512 rays) and in one big batch;
* mapqual: `LidarSimulator.scan` (ray directions, ray casting, range noise, organized
  ranges and points) at random free poses, as sweeps/s and rays/s, and its ratio to the floor;
* the issue's target: a 100-stop RANDOM experiment with 10 sweeps per stop, written as a
  ROS 2 MCAP bag, must take under a minute.

    python benchmarks/bench_simulate.py [--count 100] [--scans 300] [--stops 100] [--scans-per-stop 10]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import print_machine  # benchmarks/machine.py


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100)
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--stops", type=int, default=100)
    ap.add_argument("--scans-per-stop", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print_machine()

    import open3d as o3d

    from mapqual.core.base.transforms import euler_to_quat, make_pose
    from mapqual.core.sim.experiments import Experiment, ExperimentConfig
    from mapqual.core.sim.lidar import LidarSimulator
    from mapqual.core.sim.noise import RangeNoise
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.recordings.sim_bag import write_simulation_bag

    t0 = time.perf_counter()
    world = generate_world("trees", args.count, seed=args.seed)
    t_world = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim = LidarSimulator(world.mesh, "os1-16", mount_height=0.6)
    sim.scan(np.eye(4))  # open3d builds its BVH on the first cast: keep that out of the rates
    t_scene = time.perf_counter() - t0
    print(
        f"world: {args.count} trees, {world.mesh.n_triangles} triangles, generated in {t_world:.2f} s, "
        f"ray-casting scene built in {t_scene:.2f} s"
    )

    rng = np.random.default_rng(args.seed)
    xy = world.random_free_positions(args.scans, rng)
    poses = [
        make_pose([x, y, 0.0], euler_to_quat(0, 0, th))
        for (x, y), th in zip(xy, rng.uniform(-np.pi, np.pi, args.scans))
    ]
    dirs = sim.sensor.directions().reshape(-1, 3)
    rays = []
    for T in poses:
        L = sim.lidar_pose(T)
        r = np.empty((len(dirs), 6), np.float32)
        r[:, :3] = L[:3, 3]
        r[:, 3:] = dirs @ L[:3, :3].T
        rays.append(r)
    n_rays = len(dirs) * args.scans

    # floor: bare open3d, same rays (process CPU time is printed too: the machine may be shared)
    t0 = time.perf_counter()
    for r in rays:
        sim.scene.scene.cast_rays(o3d.core.Tensor.from_numpy(r))
    t_bare = time.perf_counter() - t0
    big = np.concatenate(rays)
    t0 = time.perf_counter()
    sim.scene.scene.cast_rays(o3d.core.Tensor.from_numpy(big))
    t_big = time.perf_counter() - t0

    # mapqual: full sweeps with range noise
    noise = RangeNoise()
    t0 = time.perf_counter()
    for T in poses:
        sim.scan(T, noise, rng)
    t_sim = time.perf_counter() - t0
    print(
        f"bare RaycastingScene, one call per sweep: {n_rays / t_bare / 1e6:6.2f} M rays/s  "
        f"({args.scans / t_bare:7.1f} sweeps/s)"
    )
    print(f"bare RaycastingScene, one batch:          {n_rays / t_big / 1e6:6.2f} M rays/s")
    print(
        f"mapqual LidarSimulator.scan (with noise): {n_rays / t_sim / 1e6:6.2f} M rays/s  "
        f"({args.scans / t_sim:7.1f} sweeps/s)"
    )
    print(f"ratio mapqual / floor (per-sweep calls):  {t_bare / t_sim:.2f}")
    print(f"ratio mapqual / floor (one batch):        {t_big / t_sim:.2f}")
    print(f"real time: the OS1-16 makes 10 sweeps/s -> {args.scans / t_sim / 10:.0f}x real time")

    # the target: 100 stops x 10 sweeps as a bag in under a minute
    cfg = ExperimentConfig("random", stops=args.stops, scans_per_stop=args.scans_per_stop, seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench.mcap"
        t0 = time.perf_counter()
        c0 = time.process_time()
        exp = Experiment(world, LidarSimulator(sim.scene, "os1-16", 0.6), cfg)
        counts = write_simulation_bag(bag, exp, "ros2")
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        size = bag.stat().st_size
    verdict = "OK" if wall < 60 else "TOO SLOW"
    print(
        f"random experiment: {args.stops} stops x {args.scans_per_stop} sweeps = {counts['scans']} sweeps, "
        f"{counts['points']} points, bag {size / 1e6:.0f} MB: {wall:.1f} s wall, {cpu:.1f} s CPU "
        f"({counts['scans'] / wall:.0f} sweeps/s) -> {verdict} (target < 60 s)"
    )


if __name__ == "__main__":
    main()
