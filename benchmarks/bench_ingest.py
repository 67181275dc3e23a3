"""Ingest throughput: a 1,000-scan Ouster-like bag -> mapqual scan log, against the floor.

The bag (generated at start in a temporary folder): ROS 2 MCAP, ``/os_cloud_node/points``
organized 16 x 512 ouster_ros ``PointOS`` clouds (48-byte points, ~30 % NaN no-returns),
one ``/tf`` (odom -> base_link) per scan, static map -> odom and base_link -> os_sensor.

* floor: plain rosbags (AnyReader + deserialize) and numpy extraction of the finite xyz;
* mapqual: the full ``mapqual ingest`` path — TF lookup (chain of 3 links, interpolated),
  no-return removal, transform into ``map``, scan log written (MCAP, PointCloud2 + pose).

Prints scans/s, points/s and the ratio mapqual / floor time (target: <= 2), mapqual with
``--deskew off`` as the floor does no deskewing; the time with the default ``--deskew auto``
(this bag has per-point time and a moving pose) is printed beside it.
Usage: python benchmarks/bench_ingest.py [--scans 1000]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import print_machine, record  # benchmarks/machine.py

H, W = 16, 512
S = 1_000_000_000


def make_bag(path: Path, n_scans: int) -> None:
    from scipy.spatial.transform import Rotation

    from mapqual.formats.recordings.bag_writer import BagWriter
    from mapqual.formats.recordings.pointcloud2 import OUSTER_DTYPE, make_structured

    rng = np.random.default_rng(0)
    elev = np.deg2rad(np.linspace(-22.5, 22.5, H))[:, None]
    azim = np.linspace(-np.pi, np.pi, W, endpoint=False)[None, :]
    dirs = np.stack(
        [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev) * np.ones_like(azim)], -1
    )
    ring = np.repeat(np.arange(H, dtype=np.uint16)[:, None], W, axis=1)
    tcol = np.tile((np.arange(W) * (100_000_000 // W)).astype(np.uint32), (H, 1))
    with BagWriter(path) as w:
        w.write_tf(
            0,
            [("map", "odom", [1, 2, 0], [0, 0, 0, 1]), ("base_link", "os_sensor", [0, 0, 0.8], [0, 0, 0, 1])],
            static=True,
        )
        for k in range(n_scans + 1):
            t = S + k * S // 10
            q = Rotation.from_euler("z", 0.01 * k).as_quat()
            w.write_tf(t, [("odom", "base_link", [0.05 * k, 0.0, 0.0], q)])
            if k == n_scans:
                break
            r = rng.uniform(1.0, 30.0, (H, W, 1))
            xyz = (dirs * r).astype(np.float32)
            xyz[rng.random((H, W)) < 0.3] = np.nan
            cloud = make_structured(
                xyz, OUSTER_DTYPE, ring=ring, t=tcol, range=(r[..., 0] * 1000).astype(np.uint32)
            )
            w.write_cloud("/os_cloud_node/points", t + S // 20, cloud, "os_sensor")


def floor(path: Path) -> tuple[float, int, int]:
    """Plain rosbags + numpy: deserialize every cloud, keep the finite xyz."""
    from rosbags.highlevel import AnyReader

    t0 = time.perf_counter()
    n = pts = 0
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/os_cloud_node/points"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            f = np.frombuffer(msg.data, np.float32).reshape(-1, msg.point_step // 4)[:, :3]
            xyz = f[np.isfinite(f[:, 0])]
            n += 1
            pts += xyz.shape[0]
    return time.perf_counter() - t0, n, pts


def mapqual_ingest(path: Path, out: Path, deskew: str = "off") -> tuple[float, int, int]:
    from mapqual.formats.sources.ingest import ingest_to_scanlog
    from mapqual.formats.sources.registry import IngestOptions

    if out.exists():
        out.unlink()
    t0 = time.perf_counter()
    _, src = ingest_to_scanlog(path, out, IngestOptions(deskew=deskew))
    return time.perf_counter() - t0, src.summary.scans_kept, src.summary.points_kept


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scans", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    print_machine()
    tmp = Path(tempfile.mkdtemp(prefix="mapqual_bench_ingest_"))
    try:
        bag = tmp / "ouster.mcap"
        t0 = time.perf_counter()
        make_bag(bag, args.scans)
        size = bag.stat().st_size / 1e6
        print(
            f"bag: {args.scans} scans of {H}x{W}, {size:.0f} MB, "
            f"generated in {time.perf_counter() - t0:.1f} s"
        )
        mapqual_ingest(bag, tmp / "warm.mcap")  # numba/rosbags code generation, page cache
        floor(bag)
        best_f = best_m = best_d = float("inf")
        for _ in range(args.repeat):
            tf, nf, pf = floor(bag)
            tm, nm, pm = mapqual_ingest(bag, tmp / "log.mcap")
            td, _, _ = mapqual_ingest(bag, tmp / "deskewed.mcap", deskew="auto")
            best_f, best_m, best_d = min(best_f, tf), min(best_m, tm), min(best_d, td)
        assert nf == nm and pf == pm, (nf, nm, pf, pm)
        read = args.scans * H * W
        print(
            f"floor   (rosbags + numpy xyz): {best_f:6.2f} s  {nf / best_f:8.1f} scans/s  "
            f"{read / best_f / 1e6:6.2f} M points/s"
        )
        print(
            f"mapqual ingest -> scan log   : {best_m:6.2f} s  {nm / best_m:8.1f} scans/s  "
            f"{read / best_m / 1e6:6.2f} M points/s"
        )
        print(f"kept points {pm} of {read}; scan log {(tmp / 'log.mcap').stat().st_size / 1e6:.0f} MB")
        print(
            f"with --deskew auto (the default; this bag has Ouster t and moves): {best_d:6.2f} s, "
            f"{best_d / best_m:.2f}x the time without"
        )
        print(f"ratio mapqual (--deskew off, as the floor) / floor: {best_m / best_f:.2f}  (target <= 2)")
        figures = {
            "scans": args.scans,
            "floor_s": best_f,
            "mapqual_s": best_m,
            "ratio": best_m / best_f,
            "deskew_s": best_d,
            "deskew_ratio": best_d / best_f,
        }
        print(f"figures written to {record('bench_ingest', figures)}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
