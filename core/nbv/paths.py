"""Costmap paths and the sweeps along them: navigation runs and the path gain (beyond the thesis).

**The path to a goal.** `path_waypoints`: the robot's position, then the centres of the cells
of the BFS path (`mapqual.core.nbv.grids.Costmap.path`) after the robot's own cell, the goal's
centre last — straight segments between 8-neighbour cells. The robot drives it at ``speed``
(m/s) and its lidar sweeps every ``period`` (s); `sample_along` gives the positions of the
sweeps taken on the way, at arc lengths ``s_k = k·speed·period`` (k = 1, 2, …) strictly
before the goal (the sweeps at the goal are the stop's own), and the heading of the segment
each lies on.

**The path gain** (``--gain path``, `path_viewpoints` and `merge_path_views`, used by
`mapqual.core.nbv.planner.NBVPlanner`; the thesis scores the goal alone, §6.2, eq. 6.1–6.2, and
calls gains along the path computationally infeasible). A candidate ``T`` is scored by every
sweep its path would take: the samples of `sample_along` plus one observation from ``T`` itself
(the point gain's). Each sample's lidar stands at the centre of the ground cell holding it (the
convention of the candidates, so the shared visibility kernel and its stencil apply), at the
same height (``--ground-z auto``: its cell's ground + mount height); consecutive samples in one
cell are one viewpoint with their count as multiplicity. The visible cuboids of each viewpoint
come from the current map (`mapqual.core.nbv.visibility`); the candidate's cuboids are the UNION
over its viewpoints — each cuboid counted once in the mean of eq. 6.2 — and each one's predicted
statistics add up every observation the path makes of it (the predicted state updated along the
way): ``n_obs`` plus the number of sweeps that see it, ``r_min`` the smallest distance, the
sectors of every viewpoint OR-ed in, ``σ_θ`` from the sum of all view directions (the four
statistics are order-free accumulations, so the order of the sweeps does not matter). For
``n_Ω`` the sectors swept by the move R → T (shorter arc, as the point gain) are added to the
cuboids visible from T. A path with no sample before the goal (shorter than one sweep spacing)
therefore scores exactly the point gain.

The visibility of every distinct viewpoint of all candidates is computed once (the candidates'
paths are branches of one BFS tree, so there are barely more viewpoints than candidates), each
visible (viewpoint, cuboid) pair's distance, direction and sector once (`_view_rays`), then a
numba kernel merges each candidate's viewpoints (`_merge_kernel`); the paths are walked and
sampled in numba too (`_path_entries`, the arithmetic of `sample_along`). With ~300 candidates
in a 60 m tree world a path-gain decision costs what a point-gain one does (docs/nbv.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mapqual.core.base.errors import ConfigError


def path_waypoints(ground, costmap, goal_ij, start_xy) -> np.ndarray:
    """(N, 2) metric waypoints from ``start_xy`` along the BFS path to array cell ``goal_ij``."""
    cells = costmap.path(goal_ij)
    pts = ground.centre(cells)
    pts[0] = np.asarray(start_xy, dtype=np.float64)[:2]
    return pts


def path_length(waypoints: np.ndarray) -> float:
    """Length (m) of the polyline ``waypoints``."""
    w = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum()) if len(w) > 1 else 0.0


def sample_along(waypoints: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions (K, 2) and headings (K,) at arc lengths ``k·spacing`` (k ≥ 1) strictly before the
    end of the polyline ``waypoints``."""
    if not (math.isfinite(spacing) and spacing > 0):
        raise ConfigError(f"the spacing of the sweeps along a path must be > 0 m; got {spacing!r}")
    w = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    seg = np.diff(w, axis=0)
    seglen = np.linalg.norm(seg, axis=1)
    cum = np.r_[0.0, np.cumsum(seglen)]
    total = float(cum[-1])
    n = int(math.ceil(total / spacing - 1e-9)) - 1 if total > 0 else 0
    if n <= 0:
        return np.zeros((0, 2)), np.zeros(0)
    s = spacing * np.arange(1, n + 1)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    a = np.divide(s - cum[idx], seglen[idx], out=np.zeros(n), where=seglen[idx] > 0)
    pos = w[idx] + a[:, None] * seg[idx]
    return pos, np.arctan2(seg[idx, 1], seg[idx, 0])


def path_viewpoints(ground, costmap, cand_ij: np.ndarray, start_xy, spacing: float):
    """The viewpoints of each candidate's path gain (module docstring): the ground cells of the
    sweeps `sample_along` places on its path (`path_waypoints`), consecutive ones in one cell
    merged, and the candidate's own cell last with one sweep more.

    Returns ``(cells (P, 2) global ground cells of all distinct viewpoints, ptr (K + 1,),
    vp (E,) index into cells, mult (E,) sweeps from it, goal (E,) bool)``: candidate k's
    entries are ``ptr[k]:ptr[k + 1]``."""
    if not (math.isfinite(spacing) and spacing > 0):
        raise ConfigError(f"the spacing of the sweeps along a path must be > 0 m; got {spacing!r}")
    cand = np.ascontiguousarray(np.asarray(cand_ij, dtype=np.int64).reshape(-1, 2))
    K = len(cand)
    if not K:
        z = np.zeros(0, np.int64)
        return np.zeros((0, 2), np.int64), np.zeros(1, np.int64), z, z, np.zeros(0, bool)
    reach = costmap.reachable[cand[:, 0], cand[:, 1]]
    if not reach.all():
        costmap.path(cand[np.argmin(reach)])  # raises the PlanningError naming the cell
    hops = np.rint(costmap.cost[cand[:, 0], cand[:, 1]] / costmap.step_cost).astype(np.int64)
    # runs of samples in one cell: a segment between cell centres crosses its two cells (and a
    # third where a sample falls exactly on a corner), the first one (from the robot's position,
    # off its cell's centre) one more: at most 2h + 3 runs for h hops, plus the goal's entry
    cap = 2 * int(hops.max()) + 4
    cells = np.zeros((K * cap, 2), np.int64)
    mult = np.zeros(K * cap, np.int64)
    goal = np.zeros(K * cap, np.bool_)
    counts = np.zeros(K, np.int64)
    sx, sy = (float(v) for v in np.asarray(start_xy, dtype=np.float64)[:2])
    _path_entries(
        costmap.parent, np.asarray(ground.origin, np.int64), float(ground.cell), cand, sx, sy,
        float(spacing), cap, cells, mult, goal, counts,
    )  # fmt: skip
    keep = (np.arange(cap)[None, :] < counts[:, None]).reshape(-1)
    cells, mult, goal = cells[keep], mult[keep], goal[keep]
    ptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
    uniq, inv = np.unique(cells, axis=0, return_inverse=True)
    return uniq, ptr, inv.reshape(-1).astype(np.int64), mult, goal


@njit(cache=True)
def _path_entries(parent, origin, cell, cand, sx, sy, spacing, cap, cells, mult, goal, counts):
    """`path_viewpoints` per candidate: walk the BFS parents back to the robot's cell, sample the
    polyline as `sample_along` does (the same arithmetic), one entry per run of samples in a
    cell, then the goal."""
    ny = parent.shape[1]
    inv = 1.0 / cell
    buf = np.empty(cap, np.int64)
    for k in range(cand.shape[0]):
        # the path's cells, goal first
        n = 0
        f = cand[k, 0] * ny + cand[k, 1]
        while f >= 0:
            buf[n] = f
            n += 1
            f = parent[f // ny, f % ny]
        # waypoints: the robot's position, then the centres of the cells after its own
        m = n  # number of waypoints (the start cell replaced by the position)
        wx = np.empty(m)
        wy = np.empty(m)
        wx[0] = sx
        wy[0] = sy
        for q in range(1, m):
            g = buf[n - 1 - q]
            wx[q] = (g // ny + origin[0] + 0.5) * cell
            wy[q] = (g % ny + origin[1] + 0.5) * cell
        cum = np.zeros(m)
        seglen = np.zeros(max(m - 1, 1))
        for q in range(m - 1):
            dx = wx[q + 1] - wx[q]
            dy = wy[q + 1] - wy[q]
            seglen[q] = np.sqrt(dx * dx + dy * dy)
            cum[q + 1] = cum[q] + seglen[q]
        total = cum[m - 1]
        ns = int(math.ceil(total / spacing - 1e-9)) - 1 if total > 0 else 0
        base = k * cap
        e = 0
        seg = 0
        for j in range(1, ns + 1):
            s_ = spacing * j
            while seg < m - 2 and s_ >= cum[seg + 1]:
                seg += 1
            a = (s_ - cum[seg]) / seglen[seg] if seglen[seg] > 0 else 0.0
            px = wx[seg] + a * (wx[seg + 1] - wx[seg])
            py = wy[seg] + a * (wy[seg + 1] - wy[seg])
            ci = np.int64(np.floor(px * inv))
            cj = np.int64(np.floor(py * inv))
            if e > 0 and (e == cap - 1 or (cells[base + e - 1, 0] == ci and cells[base + e - 1, 1] == cj)):
                mult[base + e - 1] += 1  # (the bound above makes e == cap - 1 unreachable: a guard)
            else:
                cells[base + e, 0] = ci
                cells[base + e, 1] = cj
                mult[base + e] = 1
                e += 1
        gi = cand[k, 0] + origin[0]
        gj = cand[k, 1] + origin[1]
        if e > 0 and cells[base + e - 1, 0] == gi and cells[base + e - 1, 1] == gj:
            mult[base + e - 1] += 1
        else:
            cells[base + e, 0] = gi
            cells[base + e, 1] = gj
            mult[base + e] = 1
            e += 1
        goal[base + e - 1] = True
        counts[k] = e


@njit(cache=True)
def _view_rays(vis_ptr, vis_m, stencil, vp_cells, vp_z, box, g_lo, g_shape, cuboid, z_offset, sectors,
               excluded, flat, r, u, bit):  # fmt: skip
    """Per visible (viewpoint, offset) pair: the cuboid's flat index in G (−1: outside the box or
    G, or excluded), its distance and unit vector to the lidar, and its sector bit."""
    ny, nz = g_shape[1], g_shape[2]
    for p in range(vp_cells.shape[0]):
        ci = vp_cells[p, 0]
        cj = vp_cells[p, 1]
        ox = (ci + 0.5) * cuboid
        oy = (cj + 0.5) * cuboid
        oz = vp_z[p]
        for q in range(vis_ptr[p], vis_ptr[p + 1]):
            m = vis_m[q]
            ti = ci + stencil[m, 0]
            tj = cj + stencil[m, 1]
            tk = stencil[m, 2]
            flat[q] = -1
            if ti < box[0] or ti > box[1] or tj < box[2] or tj > box[3] or tk < box[4] or tk > box[5]:
                continue
            a = ti - g_lo[0]
            b = tj - g_lo[1]
            c = tk - g_lo[2]
            if a < 0 or b < 0 or c < 0 or a >= g_shape[0] or b >= ny or c >= nz:
                continue
            f = (a * ny + b) * nz + c
            if excluded[f]:
                continue
            flat[q] = f
            dx = ox - (ti + 0.5) * cuboid
            dy = oy - (tj + 0.5) * cuboid
            dz = oz - ((tk + 0.5) * cuboid + z_offset)
            d = np.sqrt(dx * dx + dy * dy + dz * dz)
            r[q] = d
            if d > 0.0:
                u[q, 0] = dx / d
                u[q, 1] = dy / d
                u[q, 2] = dz / d
            theta = np.arctan2(dy, dx)
            sec = np.int64(np.floor((theta + np.pi) * sectors / (2.0 * np.pi))) % sectors
            bit[q] = np.uint64(1) << np.uint64(sec)


@njit(cache=True)
def _merge_kernel(vis_ptr, flat, r, u, bit, ptr, vp, mult, goal, n_cells, fill, counts, owner, flat_out,
                  n_add, r_min, su, mask, seen_goal):  # fmt: skip
    """Pass 1 (``fill`` False): ``counts[k]`` = distinct cuboids of candidate k. Pass 2: the
    union's cuboids and their accumulated observations, candidates in order."""
    slot = np.full(n_cells, -1, np.int64)
    stamp = np.full(n_cells, -1, np.int64)
    pos = 0
    for k in range(ptr.shape[0] - 1):
        cnt = 0
        for e in range(ptr[k], ptr[k + 1]):
            p = vp[e]
            w = mult[e]
            g = goal[e]
            for q in range(vis_ptr[p], vis_ptr[p + 1]):
                f = flat[q]
                if f < 0:
                    continue
                if stamp[f] != k:
                    stamp[f] = k
                    cnt += 1
                    if fill:
                        slot[f] = pos
                        owner[pos] = k
                        flat_out[pos] = f
                        pos += 1
                if not fill:
                    continue
                s_ = slot[f]
                n_add[s_] += w
                if r[q] < r_min[s_]:
                    r_min[s_] = r[q]
                su[s_, 0] += w * u[q, 0]
                su[s_, 1] += w * u[q, 1]
                su[s_, 2] += w * u[q, 2]
                mask[s_] |= bit[q]
                if g:
                    seen_goal[s_] = True
        counts[k] = cnt


@njit(cache=True)
def popcount(mask):
    """Set bits of each uint64 of ``mask`` (as float64): the number of sectors of a sector mask."""
    out = np.empty(mask.shape[0], np.float64)
    for i in range(mask.shape[0]):
        v = mask[i]
        c = 0
        while v:
            v &= v - np.uint64(1)
            c += 1
        out[i] = c
    return out


def merge_path_views(vis, stencil, vp_cells, vp_z, ptr, vp, mult, goal, cell_box, G, excluded=None):
    """Each candidate's union of visible cuboids over its viewpoints, with the observations its
    sweeps add (module docstring). ``vis`` (P, M) bool over ``stencil`` (M, 3) for the viewpoints
    ``vp_cells`` (P, 2) whose lidars stand at ``vp_z`` (P,); ``G`` the statistics block (the
    cuboids outside it or ``excluded`` (flat over G) are left out).

    Returns a dict of arrays over all (candidate, cuboid) pairs, candidates in order:
    ``owner``, ``flat`` (in G), ``cells`` (global, (N, 3)), ``n_add`` (sweeps that see it),
    ``r_min`` (smallest distance of those), ``su`` (sum of unit vectors cuboid → lidar, (N, 3)),
    ``mask`` (sectors, uint64), ``goal`` (seen from the candidate itself); and ``counts`` (K,).
    """
    K = len(ptr) - 1
    shape = np.array(G.shape, np.int64)
    n_cells = int(np.prod(shape))
    if excluded is None:
        excluded = np.zeros(n_cells, bool)
    vis = np.asarray(vis, dtype=bool).reshape(len(vp_cells), -1)
    rows, cols = np.nonzero(vis)  # row-major: grouped by viewpoint
    vis_ptr = np.r_[0, np.cumsum(np.bincount(rows, minlength=len(vp_cells)))].astype(np.int64)
    nq = len(cols)
    flat = np.empty(nq, np.int64)
    r = np.zeros(nq)
    u = np.zeros((nq, 3))
    bit = np.zeros(nq, np.uint64)
    _view_rays(
        vis_ptr, cols.astype(np.int64), np.ascontiguousarray(stencil, dtype=np.int64),
        np.ascontiguousarray(vp_cells, dtype=np.int64).reshape(-1, 2),
        np.ascontiguousarray(vp_z, dtype=np.float64), np.asarray(cell_box, dtype=np.int64).reshape(6),
        np.asarray(G.origin_cell, dtype=np.int64), shape, float(G.cuboid), float(G.z_offset),
        np.int64(G.sectors), np.ascontiguousarray(excluded, dtype=np.bool_), flat, r, u, bit,
    )  # fmt: skip
    entries = (
        np.ascontiguousarray(ptr, dtype=np.int64),
        np.ascontiguousarray(vp, dtype=np.int64),
        np.ascontiguousarray(mult, dtype=np.float64),
        np.ascontiguousarray(goal, dtype=np.bool_),
    )
    counts = np.zeros(K, np.int64)
    z1, zi = np.zeros(0), np.zeros(0, np.int64)
    _merge_kernel(
        vis_ptr, flat, r, u, bit, *entries, n_cells, False, counts, zi, zi, z1, z1, np.zeros((0, 3)),
        np.zeros(0, np.uint64), np.zeros(0, np.bool_),
    )  # fmt: skip
    n = int(counts.sum())
    out = {
        "owner": np.zeros(n, np.int64),
        "flat": np.zeros(n, np.int64),
        "n_add": np.zeros(n),
        "r_min": np.full(n, np.inf),
        "su": np.zeros((n, 3)),
        "mask": np.zeros(n, np.uint64),
        "goal": np.zeros(n, np.bool_),
    }
    _merge_kernel(
        vis_ptr, flat, r, u, bit, *entries, n_cells, True, np.zeros(K, np.int64), out["owner"], out["flat"],
        out["n_add"], out["r_min"], out["su"], out["mask"], out["goal"],
    )  # fmt: skip
    loc = np.stack(np.unravel_index(out["flat"], tuple(shape)), axis=1) if n else np.zeros((0, 3), np.int64)
    out["cells"] = (loc + np.asarray(G.origin_cell, dtype=np.int64)).astype(np.int64)
    out["counts"] = counts
    return out
