"""Which cuboids a sensor would see from each NBV candidate (thesis §6.2.2).

A cuboid (a cell of the statistics grid G, edge ``RES``, z tiling from ``z_offset``) is
visible from a candidate ``T`` — the lidar at ``mount_height`` above the ground at the
centre of T's ground cell — when

1. its centre lies within ``sensor_range`` of the lidar (3D distance),
2. the elevation of its centre seen from the lidar is inside the vertical field of view
   ``[vfov_low, vfov_high]`` (degrees; a spinning lidar sees every azimuth),
3. the line of sight from the lidar to the centre crosses no occupied voxel of the current
   map (``p > 0.8``, the reference code's threshold) before it enters the cuboid — voxels
   of the cuboid itself never hide it (its first surface is what the lidar sees); voxels
   outside the map count as not occupied. The line of sight is walked with the shared DDA
   (`mapqual.core.base.raytrace.cell_ray_into`) at the map resolution.

Candidates sit at cell centres, so the geometric tests (1, 2) depend only on the offset
between the candidate's cell and the cuboid: they are evaluated once for a stencil of
offsets, then the numba kernel walks the lines of sight of every (candidate, offset) pair
inside the cuboid box ``cell_box``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.base.raytrace import cell_ray_into
from mapqual.core.nbv.config import VISIBILITY_THRESHOLD, SensorGeometry


def offset_stencil(geom: SensorGeometry, cuboid: float, z_offset: float, z_layers) -> np.ndarray:
    """Offsets ``(di, dj, iz)`` (M, 3) int64 passing the range and field-of-view tests.

    ``di, dj`` are relative to the candidate's cell, ``iz`` is the absolute z layer (the
    lidar height is the same for every candidate); ``z_layers`` is ``(iz_min, iz_max)``
    inclusive.
    """
    R = int(math.ceil(geom.sensor_range / cuboid))
    d = np.arange(-R, R + 1)
    iz = np.arange(int(z_layers[0]), int(z_layers[1]) + 1)
    di, dj, kz = np.meshgrid(d, d, iz, indexing="ij")
    h = np.hypot(di, dj) * cuboid
    dz = z_offset + (kz + 0.5) * cuboid - geom.sensor_z
    rng = np.sqrt(h * h + dz * dz)
    elev = np.degrees(np.arctan2(dz, h))
    lo, hi = geom.vfov
    ok = (rng <= geom.sensor_range) & (elev >= lo) & (elev <= hi)
    return np.ascontiguousarray(np.stack([di[ok], dj[ok], kz[ok]], axis=1).astype(np.int64))


@njit(cache=True, parallel=True)
def _visible_kernel(
    occ, occ_lo, res, cuboid, n, z_off_vox, z_offset, sensor_z, cand_cells, offsets, box, cap, out
):
    inv_res = 1.0 / res
    nx, ny, nz = occ.shape
    for k in prange(cand_cells.shape[0]):
        buf = np.empty((cap, 3), np.int64)
        ci = cand_cells[k, 0]
        cj = cand_cells[k, 1]
        sx = (ci + 0.5) * cuboid
        sy = (cj + 0.5) * cuboid
        for m in range(offsets.shape[0]):
            ti = ci + offsets[m, 0]
            tj = cj + offsets[m, 1]
            tk = offsets[m, 2]
            if ti < box[0] or ti > box[1] or tj < box[2] or tj > box[3] or tk < box[4] or tk > box[5]:
                continue
            ex = (ti + 0.5) * cuboid
            ey = (tj + 0.5) * cuboid
            ez = z_offset + (tk + 0.5) * cuboid
            cnt = cell_ray_into(sx, sy, sensor_z, ex, ey, ez, inv_res, res, buf, 0, True)
            # voxel range of the target cuboid (cuboids are whole blocks of n voxels)
            x0 = ti * n
            y0 = tj * n
            z0 = z_off_vox + tk * n
            visible = True
            for q in range(1, cnt):
                vx = buf[q, 0]
                vy = buf[q, 1]
                vz = buf[q, 2]
                if x0 <= vx < x0 + n and y0 <= vy < y0 + n and z0 <= vz < z0 + n:
                    break
                a = vx - occ_lo[0]
                b = vy - occ_lo[1]
                c = vz - occ_lo[2]
                if a >= 0 and b >= 0 and c >= 0 and a < nx and b < ny and c < nz and occ[a, b, c]:
                    visible = False
                    break
            if visible:
                out[k, m] = 1


def blocking_mask(grid: VoxelGrid, threshold: float = VISIBILITY_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """(uint8 mask of voxels with p > threshold, global voxel index of its [0, 0, 0])."""
    if grid.kind == "logodds":
        thr = np.float32(math.log(threshold / (1.0 - threshold)))
    else:
        thr = np.float32(threshold)
    with np.errstate(invalid="ignore"):
        occ = (grid.values > thr).view(np.uint8)
    return np.ascontiguousarray(occ), (grid.origin_key - KEY_OFFSET).astype(np.int64)


def visible_cuboids(
    blocking: tuple[np.ndarray, np.ndarray],
    res: float,
    cand_cells: np.ndarray,
    geom: SensorGeometry,
    cuboid: float,
    z_offset: float,
    cell_box,
    stencil: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Visibility of cuboids from candidates.

    ``cand_cells`` (K, 2) global ground cells; ``cell_box`` = ``(ix_min, ix_max, iy_min,
    iy_max, iz_min, iz_max)`` inclusive global cuboid indices that may be seen. Returns
    ``(stencil (M, 3), visible (K, M) bool)``; cuboid ``(ci + di, cj + dj, iz)`` of
    candidate k is visible where ``visible[k, m]``.
    """
    occ, occ_lo = blocking
    n = cuboid / res
    zv = z_offset / res
    if abs(n - round(n)) > 1e-6 or round(n) < 1 or abs(zv - round(zv)) > 1e-6:
        raise ConfigError(
            f"the cuboid edge ({cuboid} m) and z offset ({z_offset} m) must be multiples of the map "
            f"resolution {res} m"
        )
    box = np.asarray(cell_box, dtype=np.int64).reshape(6)
    if stencil is None:
        stencil = offset_stencil(geom, cuboid, z_offset, (box[4], box[5]))
    cells = np.ascontiguousarray(np.asarray(cand_cells, dtype=np.int64).reshape(-1, 2))
    out = np.zeros((cells.shape[0], stencil.shape[0]), np.uint8)
    if cells.shape[0] and stencil.shape[0]:
        cap = 3 * int(math.ceil((geom.sensor_range + 2 * cuboid) / res)) + 8
        _visible_kernel(
            occ,
            occ_lo,
            float(res),
            float(cuboid),
            np.int64(round(n)),
            np.int64(round(zv)),
            float(z_offset),
            geom.sensor_z,
            cells,
            stencil,
            box,
            cap,
            out,
        )
    return stencil, out.astype(bool)
