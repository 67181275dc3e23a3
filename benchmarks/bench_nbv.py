"""NBV benchmark: decision time of the planner, and one full 100-goal exploration run.

1. In a 60 x 60 m tree world (50 trees, Poisson cluster) at res 0.1 m, a map and a
   statistics grid are built from a few OS1-16 scans around a robot pose, so that about
   300 NBV candidates lie within the search range (11.5 m here; 10 m gives about 240 in
   this world). The planner's decision time (one core: numba threads = 1) is measured
   for every policy — target under 1 s — and put in ratio to the time of simulating the
   scan it plans for (one OS1-16 sweep at the goal: ray casting + range noise), and to
   that sweep plus its map and statistics update. The statistics policies are timed with
   both gains: ``point`` (the goal's view, thesis eq. 6.1-6.2) and ``path`` (every sweep
   along the costmap path at 1 m/s and 10 Hz too, `mapqual.core.nbv.paths`) — target
   under 1 s for both.
2. One `run_exploration` of 100 goals (the discovered-ratio rule switched off) with the
   nobs policy — target under 3 minutes here — with its time split into scanning and
   mapping, planning and Q.

Run: ``.venv/bin/python benchmarks/bench_nbv.py [--goals 100] [--repeats 5]`` (``--goals 0``:
the decision times only).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from machine import print_machine, record  # benchmarks/machine.py


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--goals", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument(
        "--search-range",
        type=float,
        default=11.5,
        help="11.5 m gives about 300 candidates in the 50-tree world (10 m, the default, about 240)",
    )
    args = ap.parse_args()
    print_machine()

    import numba

    numba.set_num_threads(1)
    from mapqual.core.base.transforms import euler_to_quat, make_pose
    from mapqual.core.mapping.mapper import OccupancyMapper
    from mapqual.core.nbv.exploration import ExploreConfig, MapView, run_exploration
    from mapqual.core.nbv.planner import NBVPlanner, PlannerConfig
    from mapqual.core.nbv.visibility import SensorGeometry
    from mapqual.core.sim.lidar import LidarSimulator
    from mapqual.core.sim.noise import RangeNoise
    from mapqual.core.sim.world import generate_world
    from mapqual.core.stats.viewpoint_stats import ViewpointStats

    t0 = time.perf_counter()
    world = generate_world("trees", args.count, 60.0, "poisson-cluster", 0)
    print(f"world: {world.name}, {world.mesh.n_triangles} triangles ({time.perf_counter() - t0:.1f} s)")
    sim = LidarSimulator(world.mesh, "os1-16", 0.6)
    box = (-30.0, -30.0, 0.0, 30.0, 30.0, 6.0)
    mapper = OccupancyMapper(res=0.1, max_range=20.0, threads=1)
    stats = ViewpointStats(cuboid=1.0, max_range=20.0, extent=box)
    rng = np.random.default_rng(0)
    # the robot in the most open spot among random free positions; scans around it
    cand = world.random_free_positions(200, rng, 0.5, wall_margin=12.0)
    c = world.asset_centres()
    robot = cand[np.argmax(np.min(np.linalg.norm(cand[:, None] - c[None], axis=2), axis=1))]
    ring = [robot] + [
        robot + r * np.array([np.cos(a), np.sin(a)])
        for r in (3.0, 6.0, 9.0)
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)
    ]
    ring = [p for p in ring if world.is_free(p, 0.5)[0]]
    noise = RangeNoise()
    for p in ring:
        s = sim.simulate_scan(make_pose([p[0], p[1], 0.0], euler_to_quat(0, 0, 0)), noise=noise, rng=rng)
        mapper.insert_scan(s)
        stats.update(s)
    view = MapView(mapper, np.array([32768 - 300, 32768 - 300, 32768 - 2]), (600, 600, 62))
    grid = view.refresh()
    pose = (float(robot[0]) + 0.01, float(robot[1]) + 0.01, 0.0)
    print(f"map: {len(ring)} scans around ({pose[0]:.1f}, {pose[1]:.1f}); dense view {grid.shape}")

    print("\n1) decision time (one core), median of", args.repeats)
    print(f"{'policy':18s} {'gain':6s} {'candidates':>10s} {'wall s':>8s} {'cpu s':>8s} {'cpu/point':>9s}")
    results, path_cpu = {}, {}
    for policy in ("nobs", "rmin", "nomega", "sigma", "random-frontier", "closest-frontier", "random-free"):
        for gain in ("point", "path") if policy in ("nobs", "rmin", "nomega", "sigma") else ("point",):
            cfg = PlannerConfig(
                policy=policy,
                bbox=box,
                search_range=args.search_range,
                sensor=SensorGeometry(10.0, (-22.5, 22.5), 0.6),
                gain=gain,
                speed=1.0,
                sweep_period=0.1,
            )
            planner = NBVPlanner(cfg)
            planner.plan(grid, stats.grid, pose)  # warm-up (JIT cache load)
            times, cpu = [], []
            for r in range(args.repeats):
                t, c = time.perf_counter(), time.process_time()
                plan = planner.plan(grid, stats.grid, pose, rng=np.random.default_rng(r))
                times.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
            st = plan.steps[0]
            if gain == "point":
                results[policy] = (float(np.median(times)), st)
                point_cpu = float(np.median(cpu))
                ratio = ""
            else:
                path_cpu[policy] = float(np.median(cpu))
                ratio = f"{np.median(cpu) / point_cpu:9.2f}"
            print(
                f"{policy:18s} {gain:6s} {len(st.candidates['x']):10d} {np.median(times):8.3f} "
                f"{np.median(cpu):8.3f} {ratio}"
            )

    print("(wall time on a shared machine; cpu = process time, one numba thread)")
    # the scan the decision plans for: one sweep at the nobs goal
    goal = results["nobs"][1].goal
    Tg = make_pose([goal[0], goal[1], 0.0], euler_to_quat(0, 0, goal[2]))
    sims, upd = [], []
    for _ in range(args.repeats):
        sim._last = None  # no cached cast: every sweep pays its ray casting
        t = time.perf_counter()
        s = sim.simulate_scan(Tg, noise=noise, rng=rng)
        t1 = time.perf_counter()
        m2 = OccupancyMapper(res=0.1, max_range=20.0, threads=1)
        m2.insert_scan(s)
        ViewpointStats(cuboid=1.0, max_range=20.0, extent=box).update(s)
        sims.append(t1 - t)
        upd.append(time.perf_counter() - t)
    n_pts = len(s)
    d = results["nobs"][0]
    print(
        f"\nOS1-16 sweep at the goal ({n_pts} points): simulate {np.median(sims):.4f} s, "
        f"simulate + map + stats {np.median(upd):.4f} s"
    )
    print(f"ratio decision / simulated scan            = {d / np.median(sims):.1f}")
    print(f"ratio decision / (scan + map + stats)      = {d / np.median(upd):.1f}")
    print(f"ratio decision / sensor period (0.1 s)     = {d / 0.1:.1f}")
    print(
        f"target: decision < 1 s with ~300 candidates -> {'met' if d < 1.0 else 'NOT met'} "
        f"({len(results['nobs'][1].candidates['x'])} candidates, {d:.3f} s)"
    )
    worst = max(path_cpu.values())
    fig = {"decision_s": d, "candidates": len(results["nobs"][1].candidates["x"]), "path_worst_cpu_s": worst}
    record("bench_nbv", fig)
    print(
        f"target: path-gain decision < 1 s CPU -> {'met' if worst < 1.0 else 'NOT met'} "
        f"(slowest {max(path_cpu, key=path_cpu.get)}: {worst:.3f} s)"
    )

    if args.goals < 1:  # --goals 0: the decision times only
        return
    print(f"\n2) one {args.goals}-goal exploration run (nobs, discovered rule off)")
    t = time.perf_counter()
    res = run_exploration(
        world, ExploreConfig(policy="nobs", max_goals=args.goals, discovered=1.0, seed=0, threads=1)
    )
    wall = time.perf_counter() - t
    tb = res.table
    n = len(tb["stop"]) - 1
    print(
        f"goals {n}, stop: {res.stop_reason}; final discovered {tb['discovered'][-1]:.3f}, "
        f"Q {tb['Q'][-1]:.4f}"
    )
    print(
        f"wall {wall:.1f} s: scanning+mapping {np.sum(tb['scan_seconds']):.1f} s, planning "
        f"{np.nansum(tb['decision_seconds']):.1f} s (mean {np.nanmean(tb['decision_seconds']):.3f} s, "
        f"{np.mean(tb['n_candidates'][:-1]):.0f} candidates), rest (view, ground grid, Q) "
        f"{wall - np.sum(tb['scan_seconds']) - np.nansum(tb['decision_seconds']):.1f} s"
    )
    print(f"target: {args.goals} goals < 180 s -> {'met' if wall < 180 else 'NOT met'}")
    print(f"figures written to {record('bench_nbv', {**fig, 'goals': n, 'explore_wall_s': wall})}")


if __name__ == "__main__":
    main()
