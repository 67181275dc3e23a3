"""`ViewpointStats`: the incremental builder of the viewpoint-statistics grid G (thesis §5.2.1, eq. 5.1–5.5).

For every scan, every ray ``[O, P]`` — non-finite points dropped, rays longer than
``max_range`` cut at ``O + max_range·(P − O)/‖P − O‖`` exactly like the map's rays — is
walked through G with the shared DDA (`mapqual.core.base.raytrace.cell_ray_into`, every cell
crossed including the end cell), and every cell crossed by at least one ray of the scan is
updated once (per-cell scan stamp) as `mapqual.core.stats.grid` describes. A point within
``max_range`` is an endpoint: its cell counts one hit for the scan (``n_hits``).

Usage::

    vs = ViewpointStats(cuboid=1.0, sectors=32, max_range=20.0)
    for scan in source:
        vs.update(scan)
    grid = vs.result()          # a cropped copy; `vs.grid` is the live grid (NBV)

Storage is a dense block that grows as scans reach new cells (or a fixed ``extent``
``(xmin, ymin, zmin, xmax, ymax, zmax)`` outside which rays are still walked but nothing is
recorded). ``z_offset`` shifts the z tiling like eval-metrics' ``--z-offset``; ``z_range``
drops points (with their rays) whose z lies outside, as the mapper's ``z_range`` does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mapqual.core.base.errors import StatsError
from mapqual.core.base.raytrace import cell_ray_count, cell_ray_into
from mapqual.core.base.scan import Scan
from mapqual.core.stats.grid import (
    RECORD,
    STAT_NAMES,
    StatsGrid,
    _observe,
    add_observation,
    cell_index,
    predicted_statistics,
    sector_index,
    swept_sector_mask,
)

__all__ = [
    "ViewpointStats",
    "StatsGrid",
    "STAT_NAMES",
    "add_observation",
    "predicted_statistics",
    "sector_index",
    "swept_sector_mask",
    "cell_index",
]

_GROW_MARGIN = 4  # cells added on each side when the block grows


@njit(cache=True)
def _scan_kernel(o, pts, max_range, cuboid, lo, shape, stamp, hit_stamp, scan_id, acc, bits, n_hits, m):
    """Walk every ray of one scan, updating each crossed cell once; returns (rays, cells updated)."""
    inv = 1.0 / cuboid
    ny = shape[1]
    nz = shape[2]
    buf = np.empty((256, 3), np.int64)
    rays = 0
    updated = 0
    for i in range(pts.shape[0]):
        px = np.float64(pts[i, 0])
        py = np.float64(pts[i, 1])
        pz = np.float64(pts[i, 2])
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
            continue
        dx = px - o[0]
        dy = py - o[1]
        dz = pz - o[2]
        L = math.sqrt(dx * dx + dy * dy + dz * dz)
        hit = L <= max_range
        if not hit:
            cut = max_range / L
            px = o[0] + dx * cut
            py = o[1] + dy * cut
            pz = o[2] + dz * cut
        cnt = cell_ray_count(o[0], o[1], o[2], px, py, pz, inv)
        if cnt > buf.shape[0]:
            buf = np.empty((2 * cnt, 3), np.int64)
        n = cell_ray_into(o[0], o[1], o[2], px, py, pz, inv, cuboid, buf, 0, True)
        rays += 1
        for k in range(n):
            a = buf[k, 0] - lo[0]
            b = buf[k, 1] - lo[1]
            c = buf[k, 2] - lo[2]
            if a < 0 or b < 0 or c < 0 or a >= shape[0] or b >= ny or c >= nz:
                continue
            f = (a * ny + b) * nz + c
            if hit and k == n - 1 and hit_stamp[f] != scan_id:
                hit_stamp[f] = scan_id
                n_hits[f] += 1
            if stamp[f] == scan_id:
                continue
            stamp[f] = scan_id
            cx = (buf[k, 0] + 0.5) * cuboid
            cy = (buf[k, 1] + 0.5) * cuboid
            cz = (buf[k, 2] + 0.5) * cuboid
            _observe(f, cx, cy, cz, o[0], o[1], o[2], acc, bits, m)
            updated += 1
    return rays, updated


class ViewpointStats:
    """Accumulates viewpoint statistics scan by scan (see the module docstring)."""

    def __init__(
        self,
        cuboid: float = 1.0,
        sectors: int = 32,
        max_range: float = 20.0,
        extent: tuple[float, float, float, float, float, float] | None = None,
        z_offset: float = 0.0,
        frame_id: str = "map",
        grid: StatsGrid | None = None,
        z_range: tuple[float, float] | None = None,
    ) -> None:
        if grid is not None:
            cuboid, sectors, max_range, z_offset, frame_id = (
                grid.cuboid,
                grid.sectors,
                grid.max_range,
                grid.z_offset,
                grid.frame_id,
            )
        self.cuboid = _positive(cuboid, "--cuboid")
        self.max_range = _positive(max_range, "--max-range")
        if not isinstance(sectors, (int, np.integer)) or not (1 <= int(sectors) <= 64):
            raise StatsError(f"--sectors must be an integer in [1, 64]; got {sectors!r}")
        self.sectors = int(sectors)
        self.z_offset = float(z_offset)
        if not math.isfinite(self.z_offset):
            raise StatsError(f"--z-offset must be finite; got {z_offset!r}")
        if z_range is not None:
            zr = tuple(float(z) for z in z_range)
            if len(zr) != 2 or not all(math.isfinite(z) for z in zr) or zr[0] > zr[1]:
                raise StatsError(f"--z-range must be ZMIN <= ZMAX, finite; got {tuple(z_range)!r}")
            z_range = zr
        self.z_range = z_range
        self.points_outside_z = 0
        self.fixed = extent is not None
        self.rays = 0
        self.points_dropped = 0
        if grid is not None:
            self.grid = grid
        elif extent is not None:
            e = np.asarray(extent, dtype=np.float64).reshape(-1)
            if e.shape != (6,) or not np.all(np.isfinite(e)) or np.any(e[3:] <= e[:3]):
                raise StatsError(
                    f"extent must be xmin ymin zmin xmax ymax zmax with max > min; got {extent!r}"
                )
            lo = cell_index(e[:3], self.cuboid, self.z_offset)
            hi = cell_index(np.nextafter(e[3:], -np.inf), self.cuboid, self.z_offset) + 1
            self.grid = StatsGrid.empty(
                self.cuboid,
                lo,
                hi - lo,
                sectors=self.sectors,
                max_range=self.max_range,
                z_offset=self.z_offset,
                frame_id=frame_id,
            )
        else:
            self.grid = StatsGrid.empty(
                self.cuboid,
                (0, 0, 0),
                (0, 0, 0),
                sectors=self.sectors,
                max_range=self.max_range,
                z_offset=self.z_offset,
                frame_id=frame_id,
            )
        self._new_stamps()

    def _new_stamps(self) -> None:
        size = int(np.prod(self.grid.shape))
        self._stamp = np.zeros(size, np.int32)
        self._hit_stamp = np.zeros(size, np.int32)
        self._scan_id = 0

    def _ensure(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Grow the block so that cells lo..hi (inclusive) are inside."""
        g = self.grid
        glo, ghi = g.origin_cell, g.origin_cell + np.array(g.shape)
        if g.n_hits.size and np.all(lo >= glo) and np.all(hi < ghi):
            return
        if g.n_hits.size:
            # grow geometrically on the sides that overflow (few re-allocations per run)
            pad = np.maximum(_GROW_MARGIN, np.array(g.shape) // 2)
            lo = np.where(lo < glo, lo - pad, glo)
            hi = np.where(hi >= ghi, hi + pad, ghi - 1)
        else:
            lo, hi = lo - _GROW_MARGIN, hi + _GROW_MARGIN
        self.grid = g.reframe(lo, hi - lo + 1)
        self._new_stamps()

    def update(self, scan: Scan) -> int:
        """Add one scan; returns the number of cells updated."""
        return self.update_points(scan.origin, scan.points)

    def update_points(self, origin, points) -> int:
        """Add one scan given as a sensor origin (3,) and points (N, 3) in the fixed frame."""
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise StatsError(f"scan origin must be 3 finite coordinates; got {np.asarray(origin).tolist()!r}")
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise StatsError(f"scan points must have shape (N, 3); got {pts.shape!r}")
        pts = np.ascontiguousarray(pts, dtype=np.float32)
        if self.z_range is not None:  # the mapper's endpoint z filter: the ray goes with its point
            z = pts[:, 2]
            keep = (z >= self.z_range[0]) & (z <= self.z_range[1])
            if not keep.all():
                self.points_outside_z += int((~keep).sum())
                pts = np.ascontiguousarray(pts[keep])
        o = o.copy()
        o[2] -= self.z_offset
        finite = np.isfinite(pts).all(axis=1)
        n_bad = int(pts.shape[0] - finite.sum())
        if n_bad:
            pts = pts[finite]
            self.points_dropped += n_bad
        if self.z_offset != 0.0:
            pts = pts.copy()
            pts[:, 2] -= np.float32(self.z_offset)
        g = self.grid
        if not self.fixed and pts.shape[0]:
            r = self.max_range
            lo = np.maximum(np.minimum(pts.min(axis=0).astype(np.float64), o), o - r)
            hi = np.minimum(np.maximum(pts.max(axis=0).astype(np.float64), o), o + r)
            self._ensure(cell_index(lo, self.cuboid) - 1, cell_index(hi, self.cuboid) + 1)
            g = self.grid
        self._scan_id += 1
        if self._scan_id >= np.iinfo(np.int32).max:
            self._new_stamps()
            self._scan_id = 1
        acc = g.acc.reshape(-1, RECORD)
        rays, updated = _scan_kernel(
            o,
            pts,
            self.max_range,
            self.cuboid,
            g.origin_cell,
            np.array(g.shape, np.int64),
            self._stamp,
            self._hit_stamp,
            np.int32(self._scan_id),
            acc,
            acc.view(np.uint64),
            g.n_hits.reshape(-1),
            np.int64(self.sectors),
        )
        self.rays += int(rays)
        g.scans += 1
        return int(updated)

    def result(self, metadata: dict | None = None) -> StatsGrid:
        """A cropped copy of the grid (only the block holding observed cells)."""
        out = self.grid.cropped()
        out.metadata.update(
            {
                "rays": self.rays,
                "points_dropped_nonfinite": self.points_dropped,
                "points_outside_z_range": self.points_outside_z,
                "z_range": list(self.z_range) if self.z_range else None,
            }
        )
        if metadata:
            out.metadata.update(metadata)
        return out


def _positive(v, what: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise StatsError(f"{what} must be a positive number; got {v!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise StatsError(f"{what} must be a positive finite number; got {v!r}")
    return x
