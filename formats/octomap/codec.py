"""numba codecs for OctoMap's tree streams: ``.ot`` node data and ``.bt`` binary data.

Leaves are described by the key of their min corner (depth-16 key units), their depth
(16 = one voxel; a pruned leaf at depth d covers 2**(16-d) voxels per edge) and a log-odds
value. The tree is serialised depth first with children in OctoMap's order
(``computeChildIdx``: bit 0 = x, bit 1 = y, bit 2 = z of the key bit at that depth), i.e.
in Morton order of the leaf keys, so writers sort by ``morton_codes`` and walk once.

Streams (OctoMap ``writeNodesRecurs`` / ``writeBinaryNode``):

* ``.ot``: per node in pre-order, float32 log-odds then a child bit-mask byte; inner
  nodes carry the max of their children (``updateOccupancyChildren``).
* ``.bt``: per inner node in pre-order, two bytes for children 0–3 and 4–7, two bits per
  child at bits (2i, 2i+1): ``(1,0)`` free leaf, ``(0,1)`` occupied leaf, ``(1,1)`` has
  children, ``(0,0)`` unknown.

Kernels return negative codes on malformed data; `mapqual.formats.octomap.tree_files` turns them
into `FormatError`s naming the file.
"""

from __future__ import annotations

import numpy as np
from numba import njit

DEPTH = 16
ERR_TRUNCATED = -1
ERR_TOO_DEEP = -2


@njit(cache=True)
def _spread(v):
    """Spread the 16 low bits of v to every third bit (bit b -> bit 3b)."""
    x = np.uint64(v) & np.uint64(0xFFFF)
    x = (x | (x << np.uint64(32))) & np.uint64(0x001F00000000FFFF)
    x = (x | (x << np.uint64(16))) & np.uint64(0x001F0000FF0000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
    return x


@njit(cache=True)
def morton_codes(keys):
    """48-bit Morton codes of (M, 3) keys: x at bit 3b, y at 3b+1, z at 3b+2."""
    n = keys.shape[0]
    out = np.empty(n, np.uint64)
    for i in range(n):
        out[i] = (
            _spread(keys[i, 0])
            | (_spread(keys[i, 1]) << np.uint64(1))
            | (_spread(keys[i, 2]) << np.uint64(2))
        )
    return out


@njit(cache=True)
def _digit(code, depth):
    """Child index taken at tree depth `depth` (0 = root's children) of a Morton code."""
    return np.int64((code >> np.uint64(3 * (DEPTH - 1 - depth))) & np.uint64(7))


@njit(cache=True)
def _shared_depth(a, b, da, db):
    """Number of leading child digits two leaves share (= depth of their deepest common node)."""
    m = min(da, db)
    x = a ^ b  # the leading digits whose three bits of the xor are zero are shared
    if x == 0:
        return m
    top = 0  # the highest set bit of x, by halving
    for w in (32, 16, 8, 4, 2, 1):
        if x >> np.uint64(w):
            x >>= np.uint64(w)
            top += w
    return min(m, DEPTH - 1 - top // 3)


@njit(cache=True)
def count_nodes(codes, depth):
    """Nodes of the tree whose leaves are the sorted (codes, depth): root + every node on paths."""
    n = codes.shape[0]
    if n == 0:
        return 0
    total = 1 + depth[0]
    for i in range(1, n):
        total += depth[i] - _shared_depth(codes[i - 1], codes[i], depth[i - 1], depth[i])
    return total


@njit(cache=True)
def sorted_morton_codes(keys):
    """`morton_codes` of (M, 3) keys and whether they are strictly increasing (tree order)."""
    codes = morton_codes(keys)
    for i in range(1, codes.shape[0]):
        if codes[i] <= codes[i - 1]:
            return codes, False
    return codes, True


@njit(cache=True)
def encode_ot(codes, depth, values, out, start):
    """The ``.ot`` node records of the tree (sorted leaves) into the bytes ``out[start:]``: per node
    in pre-order its float32 log-odds (little-endian, inner nodes the max of their children) and
    its child bit-mask byte, 5 bytes a node. Returns the node count (`count_nodes`)."""
    n = codes.shape[0]
    if n == 0:
        return 0
    st_pos = np.empty(DEPTH + 1, np.int64)  # byte offset of the open node at each depth
    st_max = np.empty(DEPTH + 1, np.float32)
    fv = np.empty(1, np.float32)
    fb = fv.view(np.uint8)
    pos = start
    top = -1  # depth of the deepest open node
    for i in range(n):
        d = depth[i]
        s = 0 if i == 0 else _shared_depth(codes[i - 1], codes[i], depth[i - 1], d)
        # close open nodes deeper than s
        while top > s:
            fv[0] = st_max[top]  # its bytes (fb views fv), written inline: a call taking arrays costs
            at = st_pos[top]  # reference counting per node
            out[at] = fb[0]
            out[at + 1] = fb[1]
            out[at + 2] = fb[2]
            out[at + 3] = fb[3]
            if st_max[top] > st_max[top - 1]:
                st_max[top - 1] = st_max[top]
            top -= 1
        # open nodes s+1 .. d (or the root for the first leaf)
        first = 0 if i == 0 else s + 1
        for L in range(first, d + 1):
            if L > 0:
                out[st_pos[L - 1] + 4] |= np.uint8(1 << _digit(codes[i], L - 1))
            st_pos[L] = pos
            out[pos + 4] = 0
            st_max[L] = -np.float32(3.4028234663852886e38)
            pos += 5
        top = d
        st_max[d] = values[i]
    while top >= 0:
        fv[0] = st_max[top]
        at = st_pos[top]
        out[at] = fb[0]
        out[at + 1] = fb[1]
        out[at + 2] = fb[2]
        out[at + 3] = fb[3]
        if top > 0 and st_max[top] > st_max[top - 1]:
            st_max[top - 1] = st_max[top]
        top -= 1
    return (pos - start) // 5


@njit(cache=True)
def encode_bt(codes, depth, occupied, out):
    """Pre-order two-byte records of inner nodes (sorted leaves); returns bytes written."""
    n = codes.shape[0]
    if n == 0:
        return 0
    st_pos = np.empty(DEPTH + 1, np.int64)
    pos = 0
    for i in range(n):
        d = depth[i]
        s = 0 if i == 0 else _shared_depth(codes[i - 1], codes[i], depth[i - 1], d)
        start = 0 if i == 0 else s + 1
        for L in range(start, d):  # inner nodes on the path below the shared one
            if L > 0:
                _set_child(out, st_pos[L - 1], _digit(codes[i], L - 1), 3)
            st_pos[L] = pos
            out[pos] = 0
            out[pos + 1] = 0
            pos += 2
        if d > 0:
            _set_child(out, st_pos[d - 1], _digit(codes[i], d - 1), 2 if occupied[i] else 1)
        elif pos == 0:  # the root itself is the only leaf: a record without children
            out[0] = 0
            out[1] = 0
            pos = 2
    return pos


@njit(cache=True)
def _set_child(out, rec, child, state):
    """state 1 = free (bit 2c), 2 = occupied (bit 2c+1), 3 = has children (both)."""
    byte = rec + (1 if child >= 4 else 0)
    c = child & 3
    out[byte] |= np.uint8(state << (2 * c))


@njit(cache=True)
def prune_equal(codes, depth, values):
    """OctoMap ``prune()`` on sorted leaves: 8 sibling leaves with equal values -> their parent.

    Passes from depth 15 up to 1 (the root is never pruned) and stops at the first pass
    that prunes nothing, as OctoMap does. Returns the new leaf count (arrays compacted).
    """
    n = codes.shape[0]
    for parent_depth in range(DEPTH - 1, 0, -1):
        child_depth = parent_depth + 1
        w = 0
        i = 0
        pruned = 0
        while i < n:
            ok = False
            if i + 7 < n and depth[i] == child_depth and _digit(codes[i], parent_depth) == 0:
                ok = True
                v = values[i]
                for j in range(1, 8):
                    if (
                        depth[i + j] != child_depth
                        or _digit(codes[i + j], parent_depth) != j
                        or values[i + j] != v
                    ):
                        ok = False
                        break
                    if (codes[i + j] >> np.uint64(3 * (DEPTH - parent_depth))) != (
                        codes[i] >> np.uint64(3 * (DEPTH - parent_depth))
                    ):
                        ok = False
                        break
            if ok:
                codes[w] = codes[i]
                depth[w] = parent_depth
                values[w] = values[i]
                w += 1
                i += 8
                pruned += 1
            else:
                codes[w] = codes[i]
                depth[w] = depth[i]
                values[w] = values[i]
                w += 1
                i += 1
        n = w
        if pruned == 0:
            break
    return n


@njit(cache=True)
def _unspread(x):
    x = x & np.uint64(0x1249249249249249)
    x = (x | (x >> np.uint64(2))) & np.uint64(0x10C30C30C30C30C3)
    x = (x | (x >> np.uint64(4))) & np.uint64(0x100F00F00F00F00F)
    x = (x | (x >> np.uint64(8))) & np.uint64(0x001F0000FF0000FF)
    x = (x | (x >> np.uint64(16))) & np.uint64(0x001F00000000FFFF)
    x = (x | (x >> np.uint64(32))) & np.uint64(0xFFFF)
    return np.int64(x)


@njit(cache=True)
def codes_to_keys(codes):
    n = codes.shape[0]
    out = np.empty((n, 3), np.int64)
    for i in range(n):
        c = codes[i]
        out[i, 0] = _unspread(c)
        out[i, 1] = _unspread(c >> np.uint64(1))
        out[i, 2] = _unspread(c >> np.uint64(2))
    return out


@njit(cache=True)
def decode_ot(data, start, codes, depth, values):
    """Parse ``.ot`` node data from data[start:]; returns (leaves, nodes, end) or (err, 0, 0)."""
    n_bytes = data.shape[0]
    st_code = np.zeros(DEPTH + 1, np.uint64)
    st_mask = np.zeros(DEPTH + 1, np.int64)
    st_next = np.zeros(DEPTH + 1, np.int64)
    pos = start
    if pos + 5 > n_bytes:
        return ERR_TRUNCATED, 0, 0
    nleaf = 0
    nodes = 1
    v = data[pos : pos + 4].view(np.float32)[0]
    mask = np.int64(data[pos + 4])
    pos += 5
    if mask == 0:
        codes[0] = 0
        depth[0] = 0
        values[0] = v
        return 1, 1, pos
    top = 0
    st_code[0] = 0
    st_mask[0] = mask
    st_next[0] = 0
    while top >= 0:
        j = st_next[top]
        while j < 8 and not (st_mask[top] >> j) & 1:
            j += 1
        if j >= 8:
            top -= 1
            continue
        st_next[top] = j + 1
        L = top + 1
        code = st_code[top] | (np.uint64(j) << np.uint64(3 * (DEPTH - L)))
        if pos + 5 > n_bytes:
            return ERR_TRUNCATED, 0, 0
        v = data[pos : pos + 4].view(np.float32)[0]
        mask = np.int64(data[pos + 4])
        pos += 5
        nodes += 1
        if mask == 0:
            codes[nleaf] = code
            depth[nleaf] = L
            values[nleaf] = v
            nleaf += 1
        else:
            if L >= DEPTH:
                return ERR_TOO_DEEP, 0, 0
            top = L
            st_code[L] = code
            st_mask[L] = mask
            st_next[L] = 0
    return nleaf, nodes, pos


@njit(cache=True)
def decode_bt(data, start, codes, depth, occupied):
    """Parse ``.bt`` data; returns (leaves, nodes, end) or (err, 0, 0).

    A "has children" child whose record lists no children becomes, as in OctoMap, a leaf
    whose value is the max over no children (-FLT_MAX): reported with occupied = -1.
    """
    n_bytes = data.shape[0]
    st_code = np.zeros(DEPTH + 1, np.uint64)
    st_word = np.zeros(DEPTH + 1, np.int64)
    st_next = np.zeros(DEPTH + 1, np.int64)
    pos = start
    if pos + 2 > n_bytes:
        return ERR_TRUNCATED, 0, 0
    nleaf = 0
    nodes = 1
    top = 0
    st_code[0] = 0
    st_word[0] = np.int64(data[pos]) | (np.int64(data[pos + 1]) << 8)
    st_next[0] = -1
    pos += 2
    while top >= 0:
        if st_next[top] == -1:  # first visit: leaf children, count created nodes
            w = st_word[top]
            L = top + 1
            inner = 0
            for c in range(8):
                s = (w >> (2 * c)) & 3
                if s == 0:
                    continue
                nodes += 1
                if s == 3:
                    inner += 1
                    continue
                codes[nleaf] = st_code[top] | (np.uint64(c) << np.uint64(3 * (DEPTH - L)))
                depth[nleaf] = L
                occupied[nleaf] = 1 if s == 2 else 0
                nleaf += 1
            if top == 0 and w == 0:  # root without children: OctoMap leaves it at the upper clamp
                codes[nleaf] = 0
                depth[nleaf] = 0
                occupied[nleaf] = 1
                nleaf += 1
            st_next[top] = 0
        j = st_next[top]
        while j < 8 and ((st_word[top] >> (2 * j)) & 3) != 3:
            j += 1
        if j >= 8:
            top -= 1
            continue
        st_next[top] = j + 1
        L = top + 1
        if L >= DEPTH:
            return ERR_TOO_DEEP, 0, 0
        if pos + 2 > n_bytes:
            return ERR_TRUNCATED, 0, 0
        code = st_code[top] | (np.uint64(j) << np.uint64(3 * (DEPTH - L)))
        w = np.int64(data[pos]) | (np.int64(data[pos + 1]) << 8)
        pos += 2
        if w == 0:  # inner node with no children: a leaf of value -FLT_MAX in OctoMap
            codes[nleaf] = code
            depth[nleaf] = L
            occupied[nleaf] = -1
            nleaf += 1
            continue
        top = L
        st_code[L] = code
        st_word[L] = w
        st_next[L] = -1
    return nleaf, nodes, pos


@njit(cache=True)
def expand_into(keys, depth, values, lo, out):
    """Write leaves (min-corner keys, depths, values) into the dense block ``out`` at ``lo``."""
    nx, ny, nz = out.shape
    for i in range(keys.shape[0]):
        e = np.int64(1) << (DEPTH - depth[i])
        x0 = max(keys[i, 0] - lo[0], 0)
        y0 = max(keys[i, 1] - lo[1], 0)
        z0 = max(keys[i, 2] - lo[2], 0)
        x1 = min(keys[i, 0] + e - lo[0], nx)
        y1 = min(keys[i, 1] + e - lo[1], ny)
        z1 = min(keys[i, 2] + e - lo[2], nz)
        for x in range(x0, x1):
            for y in range(y0, y1):
                for z in range(z0, z1):
                    out[x, y, z] = values[i]
