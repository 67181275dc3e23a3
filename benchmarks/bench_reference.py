"""Reference-grid speed: mapqual vs open3d on a 100-tree 60 x 60 m world at 0.1 m.

Measures, in the same run and on the same data:

* mesh voxelisation: ``voxelize_mesh`` (exact, slices) vs open3d's
  ``VoxelGrid.create_from_triangle_mesh_within_bounds`` on the same key lattice, with
  the agreement of the voxel sets (open3d tests closed boxes with strict inequalities,
  so faces lying exactly on voxel planes — the world's walls — can be missed by it);
* cloud gridding: ``reference_from_clouds`` vs open3d's
  ``VoxelGrid.create_from_point_cloud_within_bounds`` on points sampled from the mesh;
* statistical outlier removal: scipy-based mask vs open3d ``remove_statistical_outlier``.

Run: ``.venv/bin/python benchmarks/bench_reference.py [--count 100] [--points 2000000]``.
Prints CPU and wall seconds and the ratio open3d / mapqual (> 1: mapqual faster).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from machine import print_machine  # benchmarks/machine.py


def timed(fn, repeat=2):
    best_wall, best_cpu, out = np.inf, np.inf, None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        best_wall = min(best_wall, time.perf_counter() - w)
        best_cpu = min(best_cpu, time.process_time() - c)
    return out, best_wall, best_cpu


def keyset(idx: np.ndarray) -> set:
    return set(map(tuple, np.asarray(idx, dtype=np.int64)))


def line(name, wall, cpu, extra=""):
    print(f"  {name:<34s} wall {wall:7.3f} s   cpu {cpu:7.3f} s   {extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100, help="trees in the world")
    ap.add_argument("--res", type=float, default=0.1)
    ap.add_argument("--points", type=int, default=2_000_000, help="points sampled for the cloud benchmark")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print_machine()

    import open3d as o3d

    from mapqual.core.base.grid import KEY_OFFSET
    from mapqual.core.reference.reference_grid import (
        reference_from_clouds,
        statistical_outlier_mask,
        voxelize_mesh,
    )
    from mapqual.core.sim.world import generate_world

    t = time.perf_counter()
    world = generate_world("trees", args.count, seed=args.seed)
    V, F = world.mesh.vertices, world.mesh.triangles.astype(np.int64)
    print(
        f"world: {args.count} trees, {len(F):,} triangles, generated in {time.perf_counter() - t:.1f} s; "
        f"res {args.res} m"
    )
    voxelize_mesh(V[:3], np.array([[0, 1, 2]]), args.res)  # JIT warm-up (cached after the first run)
    voxelize_mesh(V[:3], np.array([[0, 1, 2]]), args.res, method="slices")

    print("mesh voxelisation")
    g, w_ex, c_ex = timed(lambda: voxelize_mesh(V, F, args.res))
    line("mapqual exact", w_ex, c_ex, f"{int(g.values.sum()):,} voxels, grid {g.shape}")
    gs, w_sl, c_sl = timed(lambda: voxelize_mesh(V, F, args.res, method="slices"))
    line("mapqual slices", w_sl, c_sl, f"{int(gs.values.sum()):,} voxels")
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32))
    )
    vg, w_o3, c_o3 = timed(
        lambda: o3d.geometry.VoxelGrid.create_from_triangle_mesh_within_bounds(
            mesh, args.res, g.bbox_min, g.bbox_max
        )
    )
    o3_idx = np.array([v.grid_index for v in vg.get_voxels()]) + np.round(
        np.asarray(vg.origin) / args.res
    ).astype(int)
    line("open3d create_from_triangle_mesh", w_o3, c_o3, f"{len(o3_idx):,} voxels")
    mine = keyset(np.argwhere(g.values > 0.5) + g.origin_key - KEY_OFFSET)
    theirs = keyset(o3_idx)
    print(
        f"  agreement: both {len(mine & theirs):,}, only mapqual {len(mine - theirs):,}, "
        f"only open3d {len(theirs - mine):,}"
    )
    print(f"  ratio open3d/mapqual exact: wall {w_o3 / w_ex:.2f}x, cpu {c_o3 / c_ex:.2f}x")

    print(f"cloud gridding ({args.points:,} points sampled on the mesh)")
    o3d.utility.random.seed(args.seed)
    pcd = mesh.sample_points_uniformly(number_of_points=args.points)
    pts = np.asarray(pcd.points)
    gc, w_c, c_c = timed(lambda: reference_from_clouds([(pts, np.eye(4))], args.res))
    line("mapqual reference_from_clouds", w_c, c_c, f"{int(gc.values.sum()):,} voxels")
    vc, w_oc, c_oc = timed(
        lambda: o3d.geometry.VoxelGrid.create_from_point_cloud_within_bounds(
            pcd, args.res, gc.bbox_min, gc.bbox_max
        )
    )
    line("open3d create_from_point_cloud", w_oc, c_oc, f"{len(vc.get_voxels()):,} voxels")
    print(f"  ratio open3d/mapqual: wall {w_oc / w_c:.2f}x, cpu {c_oc / c_c:.2f}x")

    sub = pts[:: max(1, len(pts) // 500_000)]
    print(f"statistical outlier removal ({len(sub):,} points, k=20, std 2.0)")
    keep, w_s, c_s = timed(lambda: statistical_outlier_mask(sub, 20, 2.0), repeat=1)
    line("mapqual (scipy cKDTree)", w_s, c_s, f"kept {int(keep.sum()):,}")
    sp = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sub))
    (_, kept_idx), w_so, c_so = timed(lambda: sp.remove_statistical_outlier(21, 2.0), repeat=1)
    line("open3d remove_statistical_outlier", w_so, c_so, f"kept {len(kept_idx):,} (k=21 incl. itself)")
    print(f"  ratio open3d/mapqual: wall {w_so / w_s:.2f}x, cpu {c_so / c_s:.2f}x")


if __name__ == "__main__":
    main()
