#!/usr/bin/env python3
"""Write a waypoint tour (``x y`` rows) for `mapqual simulate --experiment waypoints`.

The thesis drove the robot "through the same list of waypoints" in every world of an
experiment (thesis §5.3). This helper draws one tour of about --length metres that every
given world accepts: seeded random walks of straight 3-6 m segments, every point of which
keeps --clearance metres beyond the robot radius from every asset footprint of every
``placements.csv`` given and stays --margin metres inside the walls. Of --candidates such
walks it keeps the one passing within 4 m of the most assets, so the run sees objects from
near and far.

Standard library only, so it runs with any python3.

    waypoints.py --size 30 --length 24 --seed 0 -o tour.txt WORLD/placements.csv [WORLD2/placements.csv ...]
"""

from __future__ import annotations

import argparse
import csv
import math
import random
import sys


def read_footprints(paths: list[str]) -> list[tuple[float, float, float]]:
    """[(x, y, radius)] of every asset of every placements file."""
    assets = []
    for path in paths:
        with open(path, newline="") as f:
            for row in csv.DictReader(f):
                assets.append((float(row["x"]), float(row["y"]), float(row["footprint"])))
    # worlds generated with the same seed share positions: keep the widest footprint per spot
    merged: dict = {}
    for x, y, r in assets:
        key = (round(x, 3), round(y, 3))
        merged[key] = max(r, merged.get(key, 0.0))
    return [(x, y, r) for (x, y), r in merged.items()]


def segment_ok(p0, p1, assets, half: float, robot: float, clearance: float, margin: float) -> bool:
    for x, y in sample_path([p0, p1]):
        if abs(x) > half - margin or abs(y) > half - margin:
            return False
        for ax, ay, r in assets:
            if math.hypot(x - ax, y - ay) - r <= robot + clearance:
                return False
    return True


def sample_path(wps: list[tuple[float, float]], step: float = 0.1):
    for (x0, y0), (x1, y1) in zip(wps, wps[1:]):
        n = max(1, math.ceil(math.hypot(x1 - x0, y1 - y0) / step))
        for i in range(n + 1):
            t = i / n
            yield x0 + t * (x1 - x0), y0 + t * (y1 - y0)


def assets_near(wps, assets, dist: float = 4.0) -> int:
    near = set()
    for x, y in sample_path(wps, 0.5):
        for i, (ax, ay, r) in enumerate(assets):
            if math.hypot(x - ax, y - ay) - r < dist:
                near.add(i)
    return len(near)


def random_tour(rng, assets, half, args) -> list[tuple[float, float]] | None:
    """A seeded random walk of straight drivable segments, about args.length metres long."""
    ok = lambda p, q: segment_ok(p, q, assets, half, args.robot_radius, args.clearance, args.margin)
    lim = half - args.margin
    for _ in range(200):
        start = (rng.uniform(-lim, lim), rng.uniform(-lim, lim))
        if ok(start, start):
            break
    else:
        return None
    wps, total, heading = [start], 0.0, rng.uniform(-math.pi, math.pi)
    while total < args.length - 1e-9:
        seg = min(rng.uniform(3.0, 6.0), args.length - total)
        x0, y0 = wps[-1]
        for _ in range(60):
            h = heading + rng.uniform(-2.0, 2.0)
            p = (x0 + seg * math.cos(h), y0 + seg * math.sin(h))
            if ok(wps[-1], p):
                wps.append(p)
                total += seg
                heading = h
                break
        else:
            return None
    return wps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("placements", nargs="+", help="placements.csv of every world the tour must fit")
    ap.add_argument("--size", type=float, required=True, help="world side (m), as gen-world --size")
    ap.add_argument("--length", type=float, default=24.0, help="tour length (m)")
    ap.add_argument("--robot-radius", type=float, default=0.5)
    ap.add_argument("--clearance", type=float, default=0.4, help="extra distance to footprints (m)")
    ap.add_argument("--margin", type=float, default=2.0, help="distance to the walls (m)")
    ap.add_argument("--candidates", type=int, default=40, help="random tours tried")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args(argv)
    assets = read_footprints(args.placements)
    half = args.size / 2
    rng = random.Random(args.seed)
    best, best_score = None, -1
    for _ in range(args.candidates):
        wps = random_tour(rng, assets, half, args)
        if wps is not None:
            s = assets_near(wps, assets)
            if s > best_score:
                best, best_score = wps, s
    if best is None:
        print(
            f"waypoints.py: no drivable tour of {args.length} m in {args.placements}; try a shorter --length",
            file=sys.stderr,
        )
        return 1
    with open(args.output, "w") as f:
        f.write(
            f"# waypoint tour of {args.length:g} m passing {best_score:.0f} assets within 4 m "
            f"(waypoints.py seed {args.seed})\n"
        )
        for x, y in best:
            f.write(f"{x:.3f} {y:.3f}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
