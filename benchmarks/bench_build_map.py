"""Benchmark: `mapqual build-map --engine native` vs OctoMap (pyoctomap, lazy_eval) on the same scans.

Scene: a 60 × 60 m world at 0.1 m — ground plane, 4 m walls and 60 bare "trees" (tapered
trunks with tilted branches) — ray-cast with open3d by an OS1-16-like sensor (16 channels
over −22.5..+22.5°, 512 columns, 0.3 m min range, 8 mm range noise) 0.6 m above the ground,
500 scans along a random smooth path; max range 20 m. Both engines insert the same float32
scans; the maps are compared voxel by voxel (keys and log-odds bits). Also: dense-grid
export, ``.ot`` write/read times of mapqual vs pyoctomap, and memory.

Then the whole command as a user runs it: the first ``--whole-scans`` (60) scans written as a
scan log, ``mapqual build-map LOG -o MAP.ot`` run as its own process with ``--engine native``
and ``--engine octomap`` in turn, ``--whole-repeat`` (3) pairs; process start to exit, medians,
the phases the command prints (reading, mapping, writing; start-up = the rest) and the trees
compared byte for byte. The figures go to ``benchmarks/results/bench_build_map.json``
(``benchmarks/perf_table.py`` puts them in the README).

    python benchmarks/bench_build_map.py [--scans 500] [--threads 2] [--peer-scans N] [--repeat 3]
                                         [--whole-scans 60] [--whole-repeat 3] [--quick]

The native engine runs ``--repeat`` times (median reported, best shown); OctoMap runs once
on the first ``--peer-scans`` scans (default all): its points/s is per point, so a subset
still gives a fair ratio, and the identity check then uses those scans. CPU seconds are
printed beside wall seconds because a shared machine's load distorts wall time.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import print_machine, record  # benchmarks/machine.py


def tree_scene(rng, size=60.0, trees=60, wall=4.0):
    import open3d as o3d

    meshes = []
    ground = o3d.geometry.TriangleMesh.create_box(size, size, 0.2)
    ground.translate((-size / 2, -size / 2, -0.2))
    meshes.append(ground)
    for x0, y0, sx, sy in (
        (-size / 2, -size / 2, size, 0.2),
        (-size / 2, size / 2 - 0.2, size, 0.2),
        (-size / 2, -size / 2, 0.2, size),
        (size / 2 - 0.2, -size / 2, 0.2, size),
    ):
        w = o3d.geometry.TriangleMesh.create_box(sx, sy, wall)
        w.translate((x0, y0, 0))
        meshes.append(w)
    for _ in range(trees):
        c = rng.uniform(-size / 2 + 2, size / 2 - 2, 2)
        h = rng.uniform(4, 8)
        r = rng.uniform(0.12, 0.3)
        trunk = o3d.geometry.TriangleMesh.create_cone(r, h, resolution=10)
        trunk.translate((c[0], c[1], 0))
        meshes.append(trunk)
        for _ in range(rng.integers(3, 7)):
            branch = o3d.geometry.TriangleMesh.create_cone(r * 0.4, rng.uniform(1.0, 2.5), resolution=6)
            tilt, yaw = rng.uniform(0.5, 1.2), rng.uniform(0, 2 * np.pi)
            R = o3d.geometry.get_rotation_matrix_from_xyz(
                (0, 0, yaw)
            ) @ o3d.geometry.get_rotation_matrix_from_xyz((0, tilt, 0))
            branch.rotate(R, center=(0, 0, 0))
            branch.translate((c[0], c[1], rng.uniform(1.5, h * 0.8)))
            meshes.append(branch)
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return scene


def os1_16_scans(scene, n_scans, rng, size=60.0, height=0.6, min_range=0.3):
    """(origin float64 (3,), points float32 (N, 3)) per scan, in the ring-major order of a driver."""
    import open3d as o3d

    el = np.deg2rad(np.linspace(22.5, -22.5, 16))
    az = -2 * np.pi * np.arange(512) / 512
    E, A = np.meshgrid(el, az, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
    pos = np.zeros(2)
    heading = rng.uniform(0, 2 * np.pi)
    scans = []
    for _ in range(n_scans):
        heading += rng.normal(0, 0.15)
        if np.any(np.abs(pos + 0.15 * np.array([np.cos(heading), np.sin(heading)])) > size / 2 - 5):
            heading += np.pi / 2
        pos = pos + 0.15 * np.array([np.cos(heading), np.sin(heading)])
        o = np.array([pos[0], pos[1], height])
        Rz = np.array(
            [[np.cos(heading), -np.sin(heading), 0], [np.sin(heading), np.cos(heading), 0], [0, 0, 1]]
        )
        d = dirs @ Rz.T
        rays = np.hstack([np.broadcast_to(o, d.shape), d]).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        ok = np.isfinite(t) & (t > min_range)
        r = t[ok] + rng.normal(0, 0.008, ok.sum())
        scans.append((o, (o + d[ok] * r[:, None]).astype(np.float32)))
    return scans


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


FULL_START = {**os.environ, "MAPQUAL_FULL_START": "1"}  # start-up as before mapqual_cli/fast_start.py


def run_command(line: list[str], env: dict | None = None) -> dict:
    """One ``mapqual`` process: wall and CPU seconds (start to exit), the phases it printed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "mapqual_cli.main", *line]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode:
        raise SystemExit(f"mapqual {' '.join(line)}: exit {res.returncode}\n{res.stderr}")
    out = {"wall": wall, "cpu": after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime}
    for key, label in (("map", "mapping"), ("map_read", "with reading"), ("write", "writing")):
        m = re.search(rf"time \({label}\)\D*?([\d.]+) s", res.stdout + res.stderr)  # the summary: stderr
        out[key] = float(m.group(1)) if m else float("nan")
    out["read"] = out["map_read"] - out["map"]
    out["rest"] = wall - out["map_read"] - out["write"]  # start-up (imports, numba) and the summary
    return out


def tree_data(path: Path) -> bytes:
    """The tree of an ``.ot`` file (after the header's ``data`` line; the provenance differs)."""
    data = path.read_bytes()
    return data[data.index(b"\ndata\n") + 6 :]


def whole_command(scans, args) -> dict:
    """build-map as a user runs it, native against --engine octomap, on a scan log of the scans."""
    from mapqual.core.base.scan import Scan
    from mapqual.formats.recordings.scanlog import ScanLogWriter

    npts = sum(len(p) for _, p in scans)
    with tempfile.TemporaryDirectory() as td:
        log = Path(td) / "sweeps.mcap"
        with ScanLogWriter(log) as w:
            for i, (o, p) in enumerate(scans):
                w.write(Scan(1_000_000_000 + i * 100_000_000, o, np.array([0.0, 0.0, 0.0, 1.0]), p))
        common = ["--res", f"{args.res:g}", "--max-range", f"{args.max_range:g}"]
        common += ["--threads", str(args.threads)]
        runs: dict[str, list[dict]] = {"native": [], "octomap": [], "native_full_start": []}
        for _ in range(max(1, args.whole_repeat)):  # pairs, so both see the same machine load
            for engine in runs:
                line = ["build-map", str(log), "-o", str(Path(td) / f"{engine}.ot")]
                line += ["--engine", engine.split("_")[0]]
                runs[engine].append(run_command(line + common, FULL_START if "full" in engine else None))
        same = tree_data(Path(td) / "native.ot") == tree_data(Path(td) / "octomap.ot")
        tiny = Path(td) / "one.mcap"  # the floor: one scan of 10 points, what every run pays to start
        with ScanLogWriter(tiny) as w:
            w.write(Scan(1_000_000_000, scans[0][0], np.array([0.0, 0.0, 0.0, 1.0]), scans[0][1][:10]))
        floor, floor_full = [], []  # interleaved: the start-up now and as before fast_start
        for _ in range(max(3, args.whole_repeat)):
            floor.append(run_command(["build-map", str(tiny), "-o", str(Path(td) / "one.ot")] + common))
            floor_full.append(
                run_command(["build-map", str(tiny), "-o", str(Path(td) / "f.ot")] + common, FULL_START)
            )
    med = {e: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for e, rs in runs.items()}
    ratios = [o["wall"] / n["wall"] for n, o in zip(runs["native"], runs["octomap"], strict=True)]
    map_ratios = [o["map"] / n["map"] for n, o in zip(runs["native"], runs["octomap"], strict=True)]
    print(f"\n== whole command: mapqual build-map LOG -o MAP.ot, {len(scans)} scans, {npts:,} points")
    for e, m in med.items():
        print(
            f"{e:>8}: median {m['wall']:.2f} s wall ({m['cpu']:.2f} s CPU) of {len(runs[e])}: "
            f"start-up and rest {m['rest']:.2f} s, reading {m['read']:.2f} s, mapping {m['map']:.2f} s, "
            f"writing {m['write']:.2f} s"
        )
    f_wall = statistics.median(r["wall"] for r in floor)
    f_cpu = statistics.median(r["cpu"] for r in floor)
    ff_wall = statistics.median(r["wall"] for r in floor_full)
    ff_cpu = statistics.median(r["cpu"] for r in floor_full)
    full = med["native_full_start"]
    full_ratios = [
        o["wall"] / n["wall"] for n, o in zip(runs["native_full_start"], runs["octomap"], strict=True)
    ]
    print(
        f"   floor: one scan of 10 points, median {f_wall:.2f} s wall ({f_cpu:.2f} s CPU): start-up "
        f"(Python, numpy, numba's first kernel call) — the ratio cannot exceed "
        f"{med['octomap']['wall'] / f_wall:.1f}x wall, {med['octomap']['cpu'] / f_cpu:.1f}x per CPU-second"
    )
    print(
        f"   with MAPQUAL_FULL_START=1 (numba's BLAS probe imports scipy.linalg, as before): floor "
        f"{ff_wall:.2f} s wall ({ff_cpu:.2f} s CPU); whole command {full['wall']:.2f} s "
        f"({full['cpu']:.2f} s CPU), ratio {statistics.median(full_ratios):.1f}x, per CPU-second "
        f"{med['octomap']['cpu'] / full['cpu']:.1f}x"
    )
    print(
        f"RATIO whole build-map command octomap/native: median {statistics.median(ratios):.1f}x "
        f"(runs {', '.join(f'{r:.1f}' for r in ratios)}; target >= 15x); mapping phase "
        f"{statistics.median(map_ratios):.1f}x; per CPU-second "
        f"{med['octomap']['cpu'] / med['native']['cpu']:.1f}x; trees byte-identical: {same}"
    )
    return {
        "whole_scans": len(scans),
        "whole_points": npts,
        "whole_threads": args.threads,
        "whole_ratio": statistics.median(ratios),
        "whole_ratios": ratios,
        "whole_map_ratio": statistics.median(map_ratios),
        "whole_cpu_ratio": med["octomap"]["cpu"] / med["native"]["cpu"],
        "whole_native": med["native"],
        "whole_octomap": med["octomap"],
        "whole_identical": same,
        "whole_floor_wall": f_wall,
        "whole_floor_cpu": f_cpu,
        "whole_floor_full_start_wall": ff_wall,
        "whole_floor_full_start_cpu": ff_cpu,
        "whole_ratio_full_start": statistics.median(full_ratios),
        "whole_cpu_ratio_full_start": med["octomap"]["cpu"] / full["cpu"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=500)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--peer-scans", type=int, default=None, help="time OctoMap on the first N scans only")
    ap.add_argument("--repeat", type=int, default=3, help="native runs (median reported)")
    ap.add_argument("--res", type=float, default=0.1)
    ap.add_argument("--max-range", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--whole-scans", type=int, default=60, help="scans of the whole command (0: skip it)")
    ap.add_argument("--whole-repeat", type=int, default=3, help="native/octomap command pairs (medians)")
    ap.add_argument("--quick", action="store_true", help="200 scans, OctoMap on 100, 2 native runs")
    args = ap.parse_args()
    if args.quick:
        args.scans, args.peer_scans, args.repeat = 200, 100, 2
    print_machine()

    import pyoctomap

    from mapqual.core.base.grid import KEY_OFFSET
    from mapqual.core.mapping.mapper import OccupancyMapper
    from mapqual.formats.octomap import tree_files as octomap_io

    rng = np.random.default_rng(args.seed)
    scans, t_scene, _ = timed(lambda: os1_16_scans(tree_scene(rng), args.scans, rng))
    npts = sum(len(p) for _, p in scans)
    print(
        f"scene: {len(scans)} scans, {npts:,} points ({npts / len(scans):.0f}/scan), "
        f"ray-cast in {t_scene:.1f} s"
    )

    def build(scan_list, threads):
        m = OccupancyMapper(res=args.res, max_range=args.max_range, threads=threads)
        for o, p in scan_list:
            m.insert_points(p, o)
        m.flush()
        return m

    build(scans[:3], args.threads)  # numba: load the compiled kernels
    rss0 = rss_mb()
    runs = [timed(lambda: build(scans, args.threads)) for _ in range(max(1, args.repeat))]
    m = runs[-1][0]
    walls = [r[1] for r in runs]
    t_native = statistics.median(walls)
    cpu_native = statistics.median(r[2] for r in runs)
    counts = m.counts()
    print(
        f"native ({args.threads} threads): median {t_native:.2f} s wall (best {min(walls):.2f}, "
        f"{cpu_native:.2f} s CPU), {npts / t_native:,.0f} points/s; {counts['known']:,} voxels known; "
        f"map structure {m.memory_bytes() / 2**20:.0f} MiB ({m.store.num_blocks:,} blocks of 8³), "
        f"peak RSS {rss_mb():.0f} MiB (+{rss_mb() - rss0:.0f})"
    )
    one, t_one, cpu_one = timed(lambda: build(scans, 1))
    print(f"native (1 thread): {t_one:.2f} s wall ({cpu_one:.2f} s CPU), {npts / t_one:,.0f} points/s")

    n_peer = len(scans) if args.peer_scans is None else min(args.peer_scans, len(scans))
    peer_pts = sum(len(p) for _, p in scans[:n_peer])

    def peer():
        tree = pyoctomap.OcTree(args.res)
        for o, p in scans[:n_peer]:
            tree.insertPointCloud(p.astype(np.float64), o, args.max_range, True, False)
        tree.updateInnerOccupancy()
        return tree

    rss1 = rss_mb()
    tree, t_peer, cpu_peer = timed(peer)
    print(
        f"pyoctomap (lazy_eval, 1 thread): {n_peer} scans in {t_peer:.2f} s wall ({cpu_peer:.2f} s CPU), "
        f"{peer_pts / t_peer:,.0f} points/s; tree memoryUsage {tree.memoryUsage() / 2**20:.0f} MiB, "
        f"peak RSS {rss_mb():.0f} MiB (+{max(rss_mb() - rss1, 0):.0f})"
    )
    r_wall = (npts / t_native) / (peer_pts / t_peer)
    r_cpu = (npts / cpu_native) / (peer_pts / cpu_peer)
    print(
        f"RATIO build-map points/s native({args.threads} threads)/pyoctomap: {r_wall:.1f}x wall-clock "
        f"(target >= 30x), {(npts / t_one) / (peer_pts / t_peer):.1f}x on 1 thread; "
        f"per CPU-second {r_cpu:.1f}x ({args.threads} threads), "
        f"{(npts / cpu_one) / (peer_pts / cpu_peer):.1f}x (1 thread)"
    )
    print(
        f"machine load during the run: {' '.join(f'{x:.1f}' for x in __import__('os').getloadavg())} "
        f"(1/5/15 min) on {__import__('os').cpu_count()} CPUs — wall-clock ratios need an otherwise "
        "idle machine"
    )

    ref = m if n_peer == len(scans) else build(scans[:n_peer], args.threads)
    k, v = ref.to_octree_nodes()
    ot_peer = bytes(tree.write())
    leaves = octomap_io.parse_octree_bytes(ot_peer, "pyoctomap")
    a, b = np.lexsort(k.T[::-1]), np.lexsort(leaves.keys.T[::-1])
    same = (
        len(k) == len(leaves)
        and np.array_equal(k[a], leaves.keys[b])
        and np.array_equal(v[a].view(np.uint32), leaves.values[b].view(np.uint32))
    )
    print(f"maps identical (keys and log-odds bits, {len(k):,} voxels, {n_peer} scans): {same}")

    # warm-up: load the compiled export/IO kernels (numba cache) once, so the timings below
    # measure the work and not the first call's loading
    lo = m.key_bbox()[0]
    m.to_grid(key_min=lo, key_max=lo + 1)
    with tempfile.TemporaryDirectory() as td0:
        tiny = (np.full((1, 3), KEY_OFFSET, np.int64), np.zeros(1, np.float32))
        octomap_io.write_ot(Path(td0) / "w.ot", tiny, res=args.res)
        octomap_io.read_octree_leaves(Path(td0) / "w.ot")
    g, t_dense, _ = timed(m.to_grid)
    _, t_dense_peer, _ = timed(
        lambda: octomap_io.parse_octree_bytes(bytes(tree.write()), "pyoctomap").to_grid()
    )
    print(
        f"dense grid export {g.shape} ({g.values.nbytes / 2**20:.0f} MiB): native {t_dense:.2f} s; "
        f"from OctoMap (write + mapqual parse + expand; pyoctomap has no dense export) {t_dense_peer:.2f} s "
        f"(RATIO {t_dense_peer / t_dense:.1f}x)"
    )

    with tempfile.TemporaryDirectory() as td:
        mine, theirs = Path(td) / "mine.ot", Path(td) / "peer.ot"
        _, t_w, _ = timed(lambda: octomap_io.write_ot(mine, ref.to_octree_nodes(), res=args.res))
        _, t_wp, _ = timed(lambda: tree.write(str(theirs)))
        _, t_r, _ = timed(lambda: octomap_io.read_octree_leaves(theirs))
        _, t_rp, _ = timed(lambda: pyoctomap.OcTree(args.res).read(str(theirs)))
        identical = mine.read_bytes() == theirs.read_bytes()
        size = theirs.stat().st_size / 2**20
    print(
        f".ot write ({size:.0f} MiB, incl. leaf extraction): mapqual {t_w:.2f} s, pyoctomap {t_wp:.2f} s "
        f"(RATIO {t_wp / t_w:.1f}x); files byte-identical: {identical}"
    )
    print(f".ot read: mapqual {t_r:.2f} s, pyoctomap {t_rp:.2f} s (RATIO {t_rp / t_r:.1f}x)")
    figures = {
        "scans": len(scans),
        "peer_scans": n_peer,
        "points": npts,
        "threads": args.threads,
        "map_ratio": r_wall,
        "map_ratio_1thread": (npts / t_one) / (peer_pts / t_peer),
        "map_ratio_cpu": r_cpu,
        "native_points_per_s": npts / t_native,
        "identical": bool(same),
        "ot_write_ratio": t_wp / t_w,
        "ot_read_ratio": t_rp / t_r,
        "ot_byte_identical": bool(identical),
    }
    print(
        f"memory: native map structure {m.memory_bytes() / 2**20:.0f} MiB for {len(scans)} scans "
        f"vs OctoMap tree {tree.memoryUsage() / 2**20:.0f} MiB for {n_peer} scans; "
        f"a dense float32 grid of the same box {g.values.nbytes / 2**20:.0f} MiB"
    )
    if args.whole_scans > 0:
        figures.update(whole_command(scans[: args.whole_scans], args))
    figures["quick"] = bool(args.quick)
    figures["load"] = os.getloadavg()[0]  # a shared machine's wall times are not its own
    print(f"figures written to {record('bench_build_map', figures)}")


if __name__ == "__main__":
    main()
