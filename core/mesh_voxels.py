"""Numba kernels that turn triangles into voxels on OctoMap's key lattice.

Everything here works in *scaled* coordinates ``s = c * (1/res)`` — the very product
OctoMap's ``coordToKey`` floors — so voxel ``m`` (key ``m + 32768``) is the half-open cube
``[m, m+1)³`` and a point of the surface lies in exactly the voxel ``coord_to_key`` gives it.

Occupancy rule (both methods): a voxel is occupied when the (possibly degenerate) triangle
passes through its **half-open** cube. A face lying exactly on the plane ``x = m`` thus
marks the voxels of index ``m`` only (not ``m-1``); a mesh whose faces sit on voxel
boundaries is voxelised exactly as densely inserted surface points would be by OctoMap.

The test is the separating-axis theorem for a triangle and an axis-aligned box
(Akenine-Möller 2001: 3 box normals, the triangle normal, 9 edge cross products), made
half-open by an infinitesimal shrink of the box's upper faces: on an axis ``a`` whose box
interval is ``[b0, b1]`` a triangle interval ``[t0, t1]`` also separates when it only
*touches* (``t1 == b0`` and ``a`` has a negative component, or ``t0 == b1`` and ``a`` has
a positive component) — exactly the cases where the contact lies on an upper face. Ties
are exact on the box-normal axes (vertex coordinates relative to the voxel corner are
computed without rounding); on oblique axes floating point decides, as in any SAT.

Candidate voxels come from clipping the triangle to each x slab and then each y column
(Sutherland–Hodgman, with a 1e-6 voxel margin), so large oblique triangles cost their
area, not their bounding box.
"""
from __future__ import annotations

import numpy as np
from numba import njit

_MARGIN = 1e-6  # voxel units: candidate ranges are widened by this; the SAT decides


@njit(cache=True)
def _axis_separates(ax, ay, az, x0, y0, z0, x1, y1, z1, x2, y2, z2):
    """Half-open separation test of the triangle (relative coords) and [0,1)^3 on axis a."""
    p0 = ax * x0 + ay * y0 + az * z0
    p1 = ax * x1 + ay * y1 + az * z1
    p2 = ax * x2 + ay * y2 + az * z2
    tmin = min(p0, min(p1, p2))
    tmax = max(p0, max(p1, p2))
    bmin = min(ax, 0.0) + min(ay, 0.0) + min(az, 0.0)
    bmax = max(ax, 0.0) + max(ay, 0.0) + max(az, 0.0)
    if tmax < bmin or tmin > bmax:
        return True
    has_neg = ax < 0.0 or ay < 0.0 or az < 0.0
    has_pos = ax > 0.0 or ay > 0.0 or az > 0.0
    if tmax == bmin and has_neg:
        return True
    if tmin == bmax and has_pos:
        return True
    return False


@njit(cache=True)
def tri_overlaps_unit_voxel(x0, y0, z0, x1, y1, z1, x2, y2, z2):
    """True when the triangle (coordinates relative to the voxel's min corner) meets [0,1)^3."""
    # box normals: exact comparisons with the voxel's faces
    if _axis_separates(1.0, 0.0, 0.0, x0, y0, z0, x1, y1, z1, x2, y2, z2):
        return False
    if _axis_separates(0.0, 1.0, 0.0, x0, y0, z0, x1, y1, z1, x2, y2, z2):
        return False
    if _axis_separates(0.0, 0.0, 1.0, x0, y0, z0, x1, y1, z1, x2, y2, z2):
        return False
    # edges
    e0x, e0y, e0z = x1 - x0, y1 - y0, z1 - z0
    e1x, e1y, e1z = x2 - x1, y2 - y1, z2 - z1
    e2x, e2y, e2z = x0 - x2, y0 - y2, z0 - z2
    # triangle normal
    nx = e0y * e1z - e0z * e1y
    ny = e0z * e1x - e0x * e1z
    nz = e0x * e1y - e0y * e1x
    if _axis_separates(nx, ny, nz, x0, y0, z0, x1, y1, z1, x2, y2, z2):
        return False
    # 9 cross products edge x box axis: e x X = (0, ez, -ey), e x Y = (-ez, 0, ex), e x Z = (ey, -ex, 0)
    for k in range(3):
        if k == 0:
            ex, ey, ez = e0x, e0y, e0z
        elif k == 1:
            ex, ey, ez = e1x, e1y, e1z
        else:
            ex, ey, ez = e2x, e2y, e2z
        if _axis_separates(0.0, ez, -ey, x0, y0, z0, x1, y1, z1, x2, y2, z2):
            return False
        if _axis_separates(-ez, 0.0, ex, x0, y0, z0, x1, y1, z1, x2, y2, z2):
            return False
        if _axis_separates(ey, -ex, 0.0, x0, y0, z0, x1, y1, z1, x2, y2, z2):
            return False
    return True


@njit(cache=True)
def _clip_half(src, n, dst, axis, bound, keep_above):
    """Sutherland–Hodgman: keep the part of polygon src[:n] with x[axis] >= bound (or <=)."""
    m = 0
    for i in range(n):
        s = src[(i + n - 1) % n]
        e = src[i]
        ds = s[axis] - bound
        de = e[axis] - bound
        if not keep_above:
            ds, de = -ds, -de
        if de >= 0.0:
            if ds < 0.0:
                t = ds / (ds - de)
                for c in range(3):
                    dst[m, c] = s[c] + t * (e[c] - s[c])
                m += 1
            for c in range(3):
                dst[m, c] = e[c]
            m += 1
        elif ds >= 0.0:
            t = ds / (ds - de)
            for c in range(3):
                dst[m, c] = s[c] + t * (e[c] - s[c])
            m += 1
    return m


@njit(cache=True)
def _mark_triangle(tri, out, off, klo, khi, buf_a, buf_b, buf_c):
    """Mark every voxel of ``out`` (index = floor(s) - off) the triangle passes through.

    ``tri`` (3, 3) scaled vertices, possibly degenerate (segment: last two equal).
    Only z indices in [klo, khi] are considered. Returns the number of voxels newly set.
    """
    nx, ny = out.shape[0], out.shape[1]
    lo_x = min(tri[0, 0], min(tri[1, 0], tri[2, 0]))
    hi_x = max(tri[0, 0], max(tri[1, 0], tri[2, 0]))
    i0 = max(int(np.floor(lo_x - _MARGIN)) - off[0], 0)
    i1 = min(int(np.floor(hi_x + _MARGIN)) - off[0], nx - 1)
    added = 0
    for i in range(i0, i1 + 1):
        gx = float(i + off[0])
        for v in range(3):
            for c in range(3):
                buf_a[v, c] = tri[v, c]
        n = _clip_half(buf_a, 3, buf_b, 0, gx - _MARGIN, True)
        n = _clip_half(buf_b, n, buf_a, 0, gx + 1.0 + _MARGIN, False)
        if n == 0:
            continue
        lo_y = buf_a[0, 1]
        hi_y = buf_a[0, 1]
        for v in range(1, n):
            lo_y = min(lo_y, buf_a[v, 1])
            hi_y = max(hi_y, buf_a[v, 1])
        j0 = max(int(np.floor(lo_y - _MARGIN)) - off[1], 0)
        j1 = min(int(np.floor(hi_y + _MARGIN)) - off[1], ny - 1)
        for j in range(j0, j1 + 1):
            gy = float(j + off[1])
            m = _clip_half(buf_a, n, buf_b, 1, gy - _MARGIN, True)
            m = _clip_half(buf_b, m, buf_c, 1, gy + 1.0 + _MARGIN, False)
            if m == 0:
                continue
            lo_z = buf_c[0, 2]
            hi_z = buf_c[0, 2]
            for v in range(1, m):
                lo_z = min(lo_z, buf_c[v, 2])
                hi_z = max(hi_z, buf_c[v, 2])
            k0 = max(int(np.floor(lo_z - _MARGIN)) - off[2], klo)
            k1 = min(int(np.floor(hi_z + _MARGIN)) - off[2], khi)
            for k in range(k0, k1 + 1):
                if out[i, j, k]:
                    continue
                gz = float(k + off[2])
                # vertex coordinates relative to the voxel corner: exact subtractions
                if tri_overlaps_unit_voxel(
                    tri[0, 0] - gx, tri[0, 1] - gy, tri[0, 2] - gz,
                    tri[1, 0] - gx, tri[1, 1] - gy, tri[1, 2] - gz,
                    tri[2, 0] - gx, tri[2, 1] - gy, tri[2, 2] - gz,
                ):
                    out[i, j, k] = 1
                    added += 1
    return added


@njit(cache=True)
def voxelize_exact_kernel(verts, tris, out, off, start, stop):
    """Exact surface voxelisation of triangles [start, stop) into ``out`` (uint8)."""
    buf_a = np.empty((16, 3))
    buf_b = np.empty((16, 3))
    buf_c = np.empty((16, 3))
    tri = np.empty((3, 3))
    nz = out.shape[2]
    added = 0
    for t in range(start, stop):
        for v in range(3):
            for c in range(3):
                tri[v, c] = verts[tris[t, v], c]
        added += _mark_triangle(tri, out, off, 0, nz - 1, buf_a, buf_b, buf_c)
    return added


@njit(cache=True)
def voxelize_slices_kernel(verts, tris, out, off, start, stop):
    """Thesis slicing of triangles [start, stop): planes z = k (scaled), contour -> layer k.

    ``verts`` z must already be snapped onto integer planes where meant to lie on them.
    A triangle lying in a plane is its own section (filled); otherwise the section is the
    segment (or point) where the plane cuts it, rasterised in the 2D layer.
    """
    buf_a = np.empty((16, 3))
    buf_b = np.empty((16, 3))
    buf_c = np.empty((16, 3))
    tri = np.empty((3, 3))
    sec = np.empty((3, 3))
    nz = out.shape[2]
    added = 0
    for t in range(start, stop):
        for v in range(3):
            for c in range(3):
                tri[v, c] = verts[tris[t, v], c]
        zlo = min(tri[0, 2], min(tri[1, 2], tri[2, 2]))
        zhi = max(tri[0, 2], max(tri[1, 2], tri[2, 2]))
        p0 = max(int(np.ceil(zlo)), off[2])
        p1 = min(int(np.floor(zhi)), off[2] + nz - 1)
        for plane in range(p0, p1 + 1):
            zk = float(plane)
            layer = plane - off[2]
            if tri[0, 2] == zk and tri[1, 2] == zk and tri[2, 2] == zk:
                added += _mark_triangle(tri, out, off, layer, layer, buf_a, buf_b, buf_c)
                continue
            n = 0
            for v in range(3):
                w = (v + 1) % 3
                da = tri[v, 2] - zk
                db = tri[w, 2] - zk
                if da == 0.0:
                    if n < 3:
                        for c in range(3):
                            sec[n, c] = tri[v, c]
                        n += 1
                elif (da < 0.0 and db > 0.0) or (da > 0.0 and db < 0.0):
                    s = da / (da - db)
                    if n < 3:
                        for c in range(2):
                            sec[n, c] = tri[v, c] + s * (tri[w, c] - tri[v, c])
                        sec[n, 2] = zk
                        n += 1
            if n == 0:
                continue
            for r in range(n, 3):
                for c in range(3):
                    sec[r, c] = sec[n - 1, c]
            added += _mark_triangle(sec, out, off, layer, layer, buf_a, buf_b, buf_c)
    return added
