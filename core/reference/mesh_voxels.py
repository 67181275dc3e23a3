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

Everything about a triangle that does not depend on the voxel (its 13 axes, its interval
on each, the unit box's interval) is tabulated once per triangle (`prepare_axes`); a voxel
then costs a few flops per axis (`overlaps_voxel`). Small triangles test their bounding
box; for larger ones the candidates come from clipping the triangle to each x slab, then
each y column (Sutherland–Hodgman, 1e-6 voxel margin), so a large oblique triangle costs
its area, not its bounding box.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_MARGIN = 1e-6  # voxel units: candidate ranges are widened by this; the SAT decides
_SMALL_BOX = 8  # triangles whose candidate box has at most this many voxels skip the clipping


@njit(cache=True)
def _set_axis(A, r, ax, ay, az, x0, y0, z0, x1, y1, z1, x2, y2, z2):
    """Row r of the axis table: axis, triangle interval, unit-box interval, sign flags."""
    p0 = ax * x0 + ay * y0 + az * z0
    p1 = ax * x1 + ay * y1 + az * z1
    p2 = ax * x2 + ay * y2 + az * z2
    A[r, 0], A[r, 1], A[r, 2] = ax, ay, az
    A[r, 3] = min(p0, min(p1, p2))
    A[r, 4] = max(p0, max(p1, p2))
    A[r, 5] = min(ax, 0.0) + min(ay, 0.0) + min(az, 0.0)
    A[r, 6] = max(ax, 0.0) + max(ay, 0.0) + max(az, 0.0)
    A[r, 7] = 1.0 if (ax < 0.0 or ay < 0.0 or az < 0.0) else 0.0
    A[r, 8] = 1.0 if (ax > 0.0 or ay > 0.0 or az > 0.0) else 0.0


@njit(cache=True)
def prepare_axes(A, x0, y0, z0, x1, y1, z1, x2, y2, z2):
    """Fill the 13 x 9 separating-axis table of a triangle given relative to a base corner.

    Rows: 3 box normals (exact: projections are the coordinates), the triangle normal,
    the 9 cross products edge x box axis. Everything that does not depend on the voxel is
    computed once per triangle; `overlaps_voxel` then costs a few flops per axis.
    """
    _set_axis(A, 0, 1.0, 0.0, 0.0, x0, y0, z0, x1, y1, z1, x2, y2, z2)
    _set_axis(A, 1, 0.0, 1.0, 0.0, x0, y0, z0, x1, y1, z1, x2, y2, z2)
    _set_axis(A, 2, 0.0, 0.0, 1.0, x0, y0, z0, x1, y1, z1, x2, y2, z2)
    e0x, e0y, e0z = x1 - x0, y1 - y0, z1 - z0
    e1x, e1y, e1z = x2 - x1, y2 - y1, z2 - z1
    e2x, e2y, e2z = x0 - x2, y0 - y2, z0 - z2
    nx = e0y * e1z - e0z * e1y
    ny = e0z * e1x - e0x * e1z
    nz = e0x * e1y - e0y * e1x
    _set_axis(A, 3, nx, ny, nz, x0, y0, z0, x1, y1, z1, x2, y2, z2)
    r = 4
    for k in range(3):
        if k == 0:
            ex, ey, ez = e0x, e0y, e0z
        elif k == 1:
            ex, ey, ez = e1x, e1y, e1z
        else:
            ex, ey, ez = e2x, e2y, e2z
        # e x X = (0, ez, -ey), e x Y = (-ez, 0, ex), e x Z = (ey, -ex, 0)
        _set_axis(A, r, 0.0, ez, -ey, x0, y0, z0, x1, y1, z1, x2, y2, z2)
        _set_axis(A, r + 1, -ez, 0.0, ex, x0, y0, z0, x1, y1, z1, x2, y2, z2)
        _set_axis(A, r + 2, ey, -ex, 0.0, x0, y0, z0, x1, y1, z1, x2, y2, z2)
        r += 3


@njit(cache=True)
def overlaps_voxel(A, dx, dy, dz):
    """Does the triangle of table A meet the half-open voxel [d, d+1)^3 (d from the base corner)?

    On an axis, the triangle interval shifted by -a.d is compared with the unit box's;
    touching counts as separated when the contact is on an upper face (module doc).
    """
    for r in range(13):
        s = A[r, 0] * dx + A[r, 1] * dy + A[r, 2] * dz
        tmin = A[r, 3] - s
        tmax = A[r, 4] - s
        if tmax < A[r, 5] or tmin > A[r, 6]:
            return False
        if tmax == A[r, 5] and A[r, 7] > 0.0:
            return False
        if tmin == A[r, 6] and A[r, 8] > 0.0:
            return False
    return True


@njit(cache=True)
def tri_overlaps_unit_voxel(x0, y0, z0, x1, y1, z1, x2, y2, z2):
    """True when the triangle (coordinates relative to the voxel's min corner) meets [0,1)^3."""
    A = np.empty((13, 9))
    prepare_axes(A, x0, y0, z0, x1, y1, z1, x2, y2, z2)
    return overlaps_voxel(A, 0.0, 0.0, 0.0)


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
def _mark_triangle(tri, out, off, klo, khi, A, buf_a, buf_b, buf_c):
    """Mark every voxel of ``out`` (index = floor(s) - off) the triangle passes through.

    ``tri`` (3, 3) scaled vertices, possibly degenerate (segment: last two equal).
    Only z indices in [klo, khi] are considered. Returns the number of voxels newly set.
    """
    nx, ny = out.shape[0], out.shape[1]
    i0 = max(int(np.floor(min(tri[0, 0], min(tri[1, 0], tri[2, 0])) - _MARGIN)) - off[0], 0)
    i1 = min(int(np.floor(max(tri[0, 0], max(tri[1, 0], tri[2, 0])) + _MARGIN)) - off[0], nx - 1)
    j0 = max(int(np.floor(min(tri[0, 1], min(tri[1, 1], tri[2, 1])) - _MARGIN)) - off[1], 0)
    j1 = min(int(np.floor(max(tri[0, 1], max(tri[1, 1], tri[2, 1])) + _MARGIN)) - off[1], ny - 1)
    k0 = max(int(np.floor(min(tri[0, 2], min(tri[1, 2], tri[2, 2])) - _MARGIN)) - off[2], klo)
    k1 = min(int(np.floor(max(tri[0, 2], max(tri[1, 2], tri[2, 2])) + _MARGIN)) - off[2], khi)
    if i1 < i0 or j1 < j0 or k1 < k0:
        return 0
    # base corner: vertex coordinates relative to it are exact (integer shift of a double)
    bx, by, bz = float(i0 + off[0]), float(j0 + off[1]), float(k0 + off[2])
    prepare_axes(
        A,
        tri[0, 0] - bx,
        tri[0, 1] - by,
        tri[0, 2] - bz,
        tri[1, 0] - bx,
        tri[1, 1] - by,
        tri[1, 2] - bz,
        tri[2, 0] - bx,
        tri[2, 1] - by,
        tri[2, 2] - bz,
    )
    added = 0
    if (i1 - i0 + 1) * (j1 - j0 + 1) * (k1 - k0 + 1) <= _SMALL_BOX:
        # small triangle: testing its bounding box is cheaper than clipping
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    if out[i, j, k] == 0 and overlaps_voxel(A, float(i - i0), float(j - j0), float(k - k0)):
                        out[i, j, k] = 1
                        added += 1
        return added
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
        ja = max(int(np.floor(lo_y - _MARGIN)) - off[1], j0)
        jb = min(int(np.floor(hi_y + _MARGIN)) - off[1], j1)
        for j in range(ja, jb + 1):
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
            ka = max(int(np.floor(lo_z - _MARGIN)) - off[2], k0)
            kb = min(int(np.floor(hi_z + _MARGIN)) - off[2], k1)
            for k in range(ka, kb + 1):
                if out[i, j, k] == 0 and overlaps_voxel(A, float(i - i0), float(j - j0), float(k - k0)):
                    out[i, j, k] = 1
                    added += 1
    return added


@njit(cache=True)
def voxelize_exact_kernel(verts, tris, out, off, start, stop):
    """Exact surface voxelisation of triangles [start, stop) into ``out`` (uint8)."""
    A = np.empty((13, 9))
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
        added += _mark_triangle(tri, out, off, 0, nz - 1, A, buf_a, buf_b, buf_c)
    return added


@njit(cache=True)
def voxelize_slices_kernel(verts, tris, out, off, start, stop):
    """Thesis slicing of triangles [start, stop): planes z = k (scaled), contour -> layer k.

    ``verts`` z must already be snapped onto integer planes where meant to lie on them.
    A triangle lying in a plane is its own section (filled); otherwise the section is the
    segment (or point) where the plane cuts it, rasterised in the 2D layer.
    """
    A = np.empty((13, 9))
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
                added += _mark_triangle(tri, out, off, layer, layer, A, buf_a, buf_b, buf_c)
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
            added += _mark_triangle(sec, out, off, layer, layer, A, buf_a, buf_b, buf_c)
    return added
