"""The ``.ot`` writer against a plain-Python transcription of OctoMap's ``writeNodesRecurs``."""

import struct

import numpy as np

from mapqual.formats.octomap import tree_files
from mapqual.formats.octomap.tree_files import OctreeLeaves, ot_bytes, write_ot


def reference_ot_data(keys, depth, values) -> bytes:
    """Pre-order nodes: float32 log-odds (inner: max child, updateOccupancyChildren) + child mask."""
    root: dict = {}
    for k, d, v in zip(keys.tolist(), depth.tolist(), values.tolist(), strict=True):
        node = root
        for level in range(d):
            bit = 15 - level
            child = ((k[0] >> bit) & 1) | (((k[1] >> bit) & 1) << 1) | (((k[2] >> bit) & 1) << 2)
            node = node.setdefault(child, {}) if level < d - 1 else node
            if level == d - 1:
                node[child] = np.float32(v)

    def value(node):
        return node if not isinstance(node, dict) else max(value(c) for c in node.values())

    out = bytearray()

    def write(node):
        if not isinstance(node, dict):
            out.extend(struct.pack("<fB", node, 0))
            return
        mask = sum(1 << c for c in node)
        out.extend(struct.pack("<fB", value(node), mask))
        for c in sorted(node):
            write(node[c])

    write(root)
    return bytes(out)


def _data(b: bytes) -> bytes:
    return b[b.index(b"\ndata\n") + 6 :]


def test_random_unsorted_voxels_as_octomap_writes_them(tmp_path):
    rng = np.random.default_rng(11)
    keys = np.unique(rng.integers(32768 - 40, 32768 + 40, (600, 3)), axis=0)
    keys = np.vstack([keys, [[0, 0, 0], [65535, 65535, 65535]]])  # the key range's corners
    rng.shuffle(keys)
    values = rng.normal(0, 1.5, len(keys)).astype(np.float32)
    got = ot_bytes((keys, values), res=0.1)
    assert _data(got) == reference_ot_data(keys, np.full(len(keys), 16), values)
    path = write_ot(tmp_path / "m.ot", (keys, values), res=0.1)
    assert path.read_bytes() == got


def test_pruned_leaves_of_several_depths():
    rng = np.random.default_rng(12)
    keys, depth, values = [], [], []
    for d, n in ((16, 50), (14, 10), (12, 4), (9, 2)):
        edge = 1 << (16 - d)
        for _ in range(n):
            base = rng.integers(0, 1 << d, 3) * edge  # the min corner of a depth-d node
            keys.append(base)
            depth.append(d)
            values.append(rng.normal())
    keys = np.array(keys, np.int64)
    depth = np.array(depth, np.int64)
    values = np.array(values, np.float32)
    # drop leaves inside another (coarser) leaf: a tree holds one of them
    codes = tree_files.codec.morton_codes(keys)
    keep = []
    for i in np.argsort(depth):
        inside = any(
            (codes[i] >> np.uint64(3 * (16 - depth[j]))) == (codes[j] >> np.uint64(3 * (16 - depth[j])))
            for j in keep
        )
        if not inside:
            keep.append(i)
    keep = np.array(keep)
    lv = OctreeLeaves(keys[keep], depth[keep], values[keep], 0.2)
    assert _data(ot_bytes(lv)) == reference_ot_data(keys[keep], depth[keep], values[keep])


def test_a_single_voxel_and_no_voxel():
    one = (np.array([[32768, 32769, 32770]]), np.array([0.25], np.float32))
    assert _data(ot_bytes(one, res=0.1)) == reference_ot_data(one[0], np.array([16]), one[1])
    empty = ot_bytes((np.zeros((0, 3), np.int64), np.zeros(0, np.float32)), res=0.1)
    assert _data(empty) == b"" and b"size 0\n" in empty
