"""Benchmark: the thesis-scale degradation study (1,500 cuboids × 6 models × 201 states × 6 metrics).

Runs a subset of the real study — cuboids sampled from the U_occ of simulated worlds (one
per asset kind, voxelised at 0.1 m, 1 m cuboids), every model, 200 iterations, the six
thesis metrics — on the real engine (`run_tasks`, a LocalCluster of ``--workers``
processes), then extrapolates to 1,500 cuboids from the measured CPU time per
(cuboid, model) task. Peers, measured in the same run on a few states: a per-cuboid
reference-style evaluation (POT ``ot.sinkhorn2`` with the dense 1000×1000 cost for WD_occ,
SciPy KD-trees for COV/ACC/AHD, numpy for KAP/DKL), and the thesis' own per-cuboid costs
(Table 4.7: DKL 12 µs, WD 137 ms, COV 230 µs, ACC 11 µs, AHD 241 µs, KAP 5 µs ⇒ ≈ 69
CPU-hours for the whole study).

    python benchmarks/bench_degrade.py [--per-world 8] [--workers 2] [--peer-states 6] [--ground-offset 0]

CPU seconds are the basis of the projection because a shared machine's load distorts
wall time; the projected wall time assumes the workers scale (they are independent
processes). Target: the full study under 15 minutes on a 2-core machine.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import print_machine, record  # benchmarks/machine.py

THESIS_MS = {"dkl": 0.012, "wd_occ": 137.0, "cov": 0.230, "acc": 0.011, "ahd": 0.241, "kap": 0.005}
FULL = {"cuboids": 1500, "models": 6, "states": 201}
METRICS = ("dkl", "wd_occ", "cov", "acc", "ahd", "kap")


def timed_task(spec):
    """The study task, with its CPU time (runs on the workers)."""
    from mapqual.core.degradation.degrade import degradation_task
    from mapqual.core.runner import TaskOutput

    c0 = time.process_time()
    table = degradation_task(spec)
    return TaskOutput(table, {"cpu": time.process_time() - c0})


def world_cuboids(seed: int, ground_offset: float):
    from mapqual.core.degradation.study import ReferenceCuboids
    from mapqual.core.quality.cuboids import extract_reference_cuboids
    from mapqual.core.reference.reference_grid import voxelize_mesh
    from mapqual.core.sim.world import generate_world

    refs = []
    for asset in ("rect", "cross", "helicoid", "trees"):
        w = generate_world(asset, 6, size=24.0, seed=seed, wall_height=3.0)
        g = voxelize_mesh(w.mesh.vertices, w.mesh.triangles, 0.1, bbox=(-11.5, -11.5, -0.05, 11.5, 11.5, 4.0))
        cs = extract_reference_cuboids(g, 1.0, ground_offset)
        refs.append(ReferenceCuboids(f"{asset}.npz", asset, cs.gt, cs.min_corner, cs.res))
    return refs


def peer_state_seconds(gt: np.ndarray, states: np.ndarray, res: float = 0.1) -> dict[str, float]:
    """Reference-style per-state evaluation: POT for WD, KD-trees for surfaces (seconds/state)."""
    import ot
    from scipy.spatial import cKDTree

    n = gt.shape[0]
    idx = np.indices((n, n, n)).reshape(3, -1).T.astype(np.float64)
    M = ((idx[:, None, :] - idx[None, :, :]) ** 2).sum(-1)
    out = {k: 0.0 for k in METRICS}

    def hist(v):
        h = np.maximum(2.0 * v.reshape(-1).astype(np.float64) - 1.0, 0.0) + 1e-6
        return h / h.sum()

    g = gt.reshape(-1).astype(np.float64)
    b = hist(gt)
    centres = (idx + 0.5) * res
    for s in states:
        r = s.reshape(-1).astype(np.float64)
        t = time.process_time()
        ot.sinkhorn2(hist(s), b, M, reg=1.0)
        out["wd_occ"] += time.process_time() - t
        t = time.process_time()
        pr, pg = np.clip(r, 1e-12, 1 - 1e-12), np.clip(g, 1e-12, 1 - 1e-12)
        float(np.sum((1 - pr) * np.log((1 - pr) / (1 - pg)) + pr * np.log(pr / pg)))
        out["dkl"] += time.process_time() - t
        t = time.process_time()
        U_rec, U_gt = centres[r > 0.8], centres[g > 0.5]
        if len(U_rec) and len(U_gt):
            d_sr, _ = cKDTree(U_rec).query(U_gt)
            np.mean(d_sr <= 0.05)
            out["cov"] += time.process_time() - t
            t = time.process_time()
            d_rs, _ = cKDTree(U_gt).query(U_rec)
            np.mean(d_rs <= 0.05)
            out["acc"] += time.process_time() - t
            t = time.process_time()
            max(d_rs.mean(), d_sr.mean())
            out["ahd"] += time.process_time() - t
        t = time.process_time()
        tp = np.sum((r > 0.8) & (g > 0.5))
        float(tp)
        out["kap"] += time.process_time() - t
    return {k: v / len(states) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-world", type=int, default=8, help="cuboids per world type in the timed subset")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--peer-states", type=int, default=6, help="states evaluated by the POT/SciPy peer")
    ap.add_argument(
        "--ground-offset",
        type=float,
        default=0.0,
        help="cuboid z tiling start (0.1 leaves the ground plane out)",
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print_machine()

    from mapqual.core.degradation.degrade import (
        MODELS,
        degradation_states,
        make_degradation_tasks,
        model_rng,
        voxel_permutation,
    )
    from mapqual.core.degradation.study import sample_cuboids
    from mapqual.core.runner import run_tasks
    from mapqual.formats.products.study_folder import StudyFolder

    t0 = time.perf_counter()
    refs = world_cuboids(args.seed, args.ground_offset)
    picked = sample_cuboids(refs, 4 * args.per_world, args.seed)
    print(
        f"references: {', '.join(f'{r.world} {len(r.cuboids)} U_occ cuboids' for r in refs)} "
        f"({time.perf_counter() - t0:.1f} s)"
    )
    ngt = (picked.cuboids.reshape(len(picked), -1) > 0.5).sum(1)
    flat = int(np.sum([np.all(c[:, :, 0] > 0.5) and c.sum() == 100 for c in picked.cuboids]))
    print(
        f"subset: {len(picked)} cuboids ({flat} are bare ground planes), n_gt median {np.median(ngt):.0f} "
        f"(10–90 %: {np.percentile(ngt, 10):.0f}–{np.percentile(ngt, 90):.0f})"
    )
    opts = {"res": 0.1, "occ_thresholds": (0.8,), "reg_dists": (0.05,), "metrics": METRICS}
    tasks = make_degradation_tasks(
        picked.cuboids, MODELS, iterations=200, seed=args.seed, metric_options=opts
    )

    with tempfile.TemporaryDirectory() as tmp:
        # warm-up: numba compiles (or loads its cache) once per worker process
        run_tasks(tasks[: args.workers], timed_task, StudyFolder(Path(tmp) / "warm"), workers=args.workers)
        w0 = time.perf_counter()
        res = run_tasks(tasks, timed_task, StudyFolder(Path(tmp) / "study"), workers=args.workers)
        wall = time.perf_counter() - w0
    cpu = {m: [] for m in MODELS}
    for t in tasks:
        cpu[t.params["model"]].append(res.meta[t.task_id]["cpu"])
    per_cuboid_cpu = sum(np.mean(v) for v in cpu.values())
    full_cpu = per_cuboid_cpu * FULL["cuboids"]
    full_wall_cpu = full_cpu / args.workers
    full_wall_meas = wall / len(tasks) * FULL["cuboids"] * FULL["models"]
    print(f"\nmapqual: {len(tasks)} tasks in {wall:.1f} s wall on {args.workers} workers")
    for m, v in cpu.items():
        print(
            f"  {m:8s} {1e3 * np.mean(v):8.1f} ms CPU per (cuboid, model) task of 201 states "
            f"(max {1e3 * np.max(v):.0f})"
        )
    print(
        f"  per cuboid (6 models): {per_cuboid_cpu:.2f} CPU-s = {1e3 * per_cuboid_cpu / (6 * 201):.2f} ms "
        "per state, all 6 metrics"
    )

    # the peers, on states of the first cuboids
    k = max(1, args.peer_states)
    gts, sts = [], []
    for s in range(min(len(picked), k)):
        perm = voxel_permutation(1000, args.seed, s)
        m = MODELS[s % len(MODELS)]
        st = degradation_states(picked.cuboids[s], m, perm, 200, model_rng(args.seed, s, m))
        gts.append(picked.cuboids[s])
        sts.append(st[[0, 50, 200][s % 3]])
    from threadpoolctl import threadpool_limits

    peer = {key: 0.0 for key in METRICS}
    with threadpool_limits(1):  # one core per state, as the workers
        for g, s in zip(gts, sts):
            for key, v in peer_state_seconds(g, s[None]).items():
                peer[key] += v / len(gts)
    peer_state = sum(peer.values())
    thesis_state = sum(THESIS_MS.values()) / 1e3
    states_total = FULL["cuboids"] * FULL["models"] * FULL["states"]
    print(
        f"\npeer (POT sinkhorn2 + SciPy, this machine): {1e3 * peer_state:.1f} ms CPU per state "
        f"(WD {1e3 * peer['wd_occ']:.1f} ms) over {len(gts)} states"
    )
    print(f"thesis Table 4.7: {1e3 * thesis_state:.1f} ms per state")
    print("\nfull thesis-scale study (1,500 cuboids × 6 models × 201 states × 6 metrics):")
    print(f"  thesis reference:  {thesis_state * states_total / 3600:8.1f} CPU-h")
    print(f"  POT/SciPy peer:    {peer_state * states_total / 3600:8.1f} CPU-h (projected)")
    print(
        f"  mapqual:           {full_cpu / 3600:8.2f} CPU-h = {full_wall_cpu / 60:.1f} min "
        f"on {args.workers} workers (from CPU time; "
        f"from the measured wall time: {full_wall_meas / 60:.1f} min)"
    )
    print(
        f"  ratio thesis / mapqual: {thesis_state * states_total / full_cpu:.0f}x;  "
        f"peer / mapqual: {peer_state * states_total / full_cpu:.0f}x"
    )
    verdict = "meets" if full_wall_cpu <= 15 * 60 else "MISSES"
    print(f"  target 15 min on 2 cores: {verdict} ({full_wall_cpu / 60:.1f} min projected)")
    figures = {"workers": args.workers, "tasks": len(tasks), "full_min_cpu": full_wall_cpu / 60}
    figures.update(full_min_wall=full_wall_meas / 60, peer_ratio=peer_state * states_total / full_cpu)
    print(f"figures written to {record('bench_degrade', figures)}")


if __name__ == "__main__":
    main()
