"""Cloud and scan-graph I/O: mapqual's readers against their peers, in the same run.

* PCD ascii / binary / binary_compressed and binary PLY: ``mapqual.formats.clouds.reader.read_cloud``
  vs ``open3d.io.read_point_cloud`` on the same file (written by open3d);
* scan-graph node transform: mapqual's float32 octomath (numpy) vs OctoMap's own
  ``Pointcloud.transform`` through pyoctomap (the cloud is built before the clock starts).

Prints seconds and the ratio mapqual / peer (below 1 = mapqual faster). A few seconds.
Usage: python benchmarks/bench_cloud_io.py [n_points]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import print_machine  # benchmarks/machine.py


def best_of(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(n: int = 1_000_000) -> None:
    print_machine()
    import open3d as o3d
    import pyoctomap

    from mapqual.formats.clouds.reader import read_cloud
    from mapqual.formats.octomap.pose import Pose6D

    rng = np.random.default_rng(0)
    pts = rng.normal(scale=20.0, size=(n, 3)).astype(np.float32).astype(np.float64)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(rng.random((n, 3)))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = [
            ("pcd ascii", "a.pcd", dict(write_ascii=True)),
            ("pcd binary", "b.pcd", {}),
            ("pcd binary_compressed", "c.pcd", dict(compressed=True)),
            ("ply binary", "d.ply", {}),
        ]
        for label, name, kw in cases:
            f = Path(tmp) / name
            o3d.io.write_point_cloud(str(f), pc, **kw)
            read_cloud(f)  # warm-up (numba compilation, caches)
            ours = best_of(lambda f=f: read_cloud(f), 1 if "ascii" in label else 3)
            peer = best_of(lambda f=f: o3d.io.read_point_cloud(str(f)), 1 if "ascii" in label else 3)
            rows.append((f"read {label} ({n} pts)", ours, "open3d", peer))

    m = min(n, 200_000)
    cloud = pyoctomap.Pointcloud()
    for x, y, z in pts[:m].astype(np.float32).tolist():
        cloud.push_back(x, y, z)
    pose = (1.0, 2.0, 3.0, 0.1, -0.2, 0.3)
    p32 = pts[:m].astype(np.float32)
    Pose6D.from_euler(*pose).transform_points(p32[:10])
    ours = best_of(lambda: Pose6D.from_euler(*pose).transform_points(p32))
    peer = best_of(lambda: cloud.transform(*pose))
    rows.append((f"graph node transform ({m} pts)", ours, "OctoMap", peer))

    print(f"{'case':42s} {'mapqual s':>10s} {'peer':>8s} {'peer s':>10s} {'ratio':>7s}")
    for label, ours, peer_name, peer in rows:
        print(f"{label:42s} {ours:10.4f} {peer_name:>8s} {peer:10.4f} {ours / peer:7.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000)
