"""OctoMap map files: ``.ot`` (full OcTree, log-odds) and ``.bt`` (binary max-likelihood).

Read and written by mapqual itself, byte-compatible with OctoMap (and octomap_server,
which writes the same formats). Layout, as ``AbstractOcTree::write`` and
``AbstractOccupancyOcTree::writeBinaryConst`` produce it::

    # Octomap OcTree file            (.bt: "# Octomap OcTree binary file")
    # (feel free to add / change comments, but leave the first line as it is!)
    #
    id OcTree
    size <number of tree nodes>
    res <resolution, C++ default stream format>
    data
    <node data, see mapqual.formats.octomap.codec>

mapqual adds one header comment, ``# mapqual-provenance {json}``, which OctoMap skips like
any comment. Header parsing follows ``AbstractOcTree::readHeader`` (tokens, ``#`` comments,
unknown keywords skipped, deprecated id ``1`` = OcTree); the legacy binary header
(int32 3, float64 res, uint32 size) is read too.

Semantics: ``.ot`` leaves keep their float32 log-odds, inner nodes are written as the max
of their children (OctoMap's ``updateInnerOccupancy``), no pruning (``write`` writes the
tree as is). ``.bt`` is OctoMap's ``writeBinary``: every leaf turned max-likelihood
(occupied iff log-odds >= 0, OctoMap's ``isNodeOccupied`` with threshold 0.5), then
``prune()``, then two bits per child. Reading a ``.bt`` gives occupied leaves the upper
clamping log-odds and free leaves the lower one (OctoMap defaults logit(0.971) and
logit(0.1192), as ``readBinaryNode`` on a fresh tree). Pruned leaves (depth < 16, as
octomap_server writes after ``prune()``) are kept as such in `OctreeLeaves` and expanded
voxel by voxel in `OctreeLeaves.to_grid`.

Only occupancy trees of type ``OcTree`` are read from ``.ot`` (the node layout depends on
the type: ColorOcTree and OcTreeStamped add bytes per node) — anything else is a
`FormatError` naming the type. ``.bt`` data is the same for every occupancy tree type.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.files.atomic import atomic_path
from mapqual.formats.octomap import codec

OT_HEADER = "# Octomap OcTree file"
BT_HEADER = "# Octomap OcTree binary file"
_COMMENT = "# (feel free to add / change comments, but leave the first line as it is!)\n#\n"
PROVENANCE_TAG = "# mapqual-provenance "
CLAMP_MIN_LOG = np.float32(math.log(0.1192 / (1 - 0.1192)))
CLAMP_MAX_LOG = np.float32(math.log(0.971 / (1 - 0.971)))
MAX_DENSE_VOXELS = 2_000_000_000


@dataclass
class OctreeLeaves:
    """The leaves of an OctoMap tree: min-corner keys, depths (16 = voxel), log-odds values."""

    keys: np.ndarray  # (M, 3) int64
    depth: np.ndarray  # (M,) int64
    values: np.ndarray  # (M,) float32
    res: float
    tree_type: str = "OcTree"
    binary: bool = False  # read from a max-likelihood .bt
    nodes: int = 0  # tree nodes (header "size")
    provenance: dict | None = None

    @classmethod
    def from_voxels(cls, keys, values, res: float, **kw) -> OctreeLeaves:
        keys = np.asarray(keys, np.int64).reshape(-1, 3)
        return cls(
            keys,
            np.full(len(keys), codec.DEPTH, np.int64),
            np.asarray(values, np.float32).reshape(-1),
            float(res),
            **kw,
        )

    @classmethod
    def from_grid(cls, grid: VoxelGrid) -> OctreeLeaves:
        """Known voxels of a grid as depth-16 leaves (probability/binary -> log-odds)."""
        idx = np.argwhere(grid.known)
        v = grid.values[tuple(idx.T)].astype(np.float64)
        if grid.kind == "logodds":
            lv = v.astype(np.float32)
        elif grid.kind == "binary":
            lv = np.where(v >= 0.5, CLAMP_MAX_LOG, CLAMP_MIN_LOG).astype(np.float32)
        else:
            with np.errstate(divide="ignore"):
                lv = np.log(v / (1.0 - v))
            lv = np.clip(lv, CLAMP_MIN_LOG, CLAMP_MAX_LOG).astype(np.float32)
        return cls.from_voxels(idx + grid.origin_key, lv, grid.res)

    def __len__(self) -> int:
        return int(self.keys.shape[0])

    def edges(self) -> np.ndarray:
        return np.left_shift(np.int64(1), codec.DEPTH - self.depth)

    def key_bbox(self) -> tuple[np.ndarray, np.ndarray] | None:
        if len(self) == 0:
            return None
        return self.keys.min(axis=0), (self.keys + self.edges()[:, None]).max(axis=0)

    def counts(self) -> dict:
        vox = self.edges() ** 3
        occ = self.values > 0
        return {"known": int(vox.sum()), "occupied": int(vox[occ].sum()), "free": int(vox[~occ].sum())}

    def expanded(self) -> OctreeLeaves:
        """Every pruned leaf split into its depth-16 voxels."""
        if np.all(self.depth == codec.DEPTH):
            return self
        total = int((self.edges() ** 3).sum())
        keys = np.empty((total, 3), np.int64)
        vals = np.empty(total, np.float32)
        pos = 0
        for d in np.unique(self.depth):  # vectorised per distinct depth
            sel = np.flatnonzero(self.depth == d)
            e = 1 << (codec.DEPTH - int(d))
            off = np.stack(np.meshgrid(np.arange(e), np.arange(e), np.arange(e), indexing="ij"), -1).reshape(
                -1, 3
            )
            k = (self.keys[sel][:, None, :] + off[None]).reshape(-1, 3)
            n = k.shape[0]
            keys[pos : pos + n] = k
            vals[pos : pos + n] = np.repeat(self.values[sel], e**3)
            pos += n
        return OctreeLeaves(
            keys,
            np.full(total, codec.DEPTH, np.int64),
            vals,
            self.res,
            self.tree_type,
            self.binary,
            self.nodes,
            self.provenance,
        )

    def to_grid(self, key_min=None, key_max=None, frame_id: str = "map", name: str = "tree") -> VoxelGrid:
        """Dense log-odds `VoxelGrid` over the leaves' box (or the crop [key_min, key_max))."""
        box = self.key_bbox()
        if box is None:
            lo = np.full(3, KEY_OFFSET, np.int64)
            hi = lo.copy()
        else:
            lo, hi = box
        if key_min is not None:
            lo = np.maximum(lo, np.asarray(key_min, np.int64))
        if key_max is not None:
            hi = np.minimum(hi, np.asarray(key_max, np.int64))
        shape = np.maximum(hi - lo, 0)
        if float(np.prod(shape.astype(np.float64))) > MAX_DENSE_VOXELS:
            raise FormatError(
                f"{name}: a dense grid of {shape.tolist()} voxels is too large "
                f"(pruned leaves up to {int(self.edges().max())} voxels wide); crop it with a bounding box"
            )
        out = np.full(tuple(int(s) for s in shape), np.nan, np.float32)
        if out.size and len(self):
            codec.expand_into(self.keys, self.depth, self.values, lo, out)
        meta = {"source_tree_type": self.tree_type, "source_binary": self.binary}
        if self.provenance:
            meta["source_provenance"] = self.provenance
        return VoxelGrid(out, self.res, lo, kind="logodds", frame_id=frame_id, metadata=meta)


# ------------------------------------------------------------------------------ header
def _parse_header(data: bytes, name: str) -> dict:
    nl = data.find(b"\n")
    first = data[: nl if nl >= 0 else len(data)].decode("latin-1")
    if first.startswith(BT_HEADER):
        kind = "bt"
    elif first.startswith(OT_HEADER):
        kind = "ot"
    elif len(data) >= 4 and struct.unpack_from("<i", data, 0)[0] == 3:
        if len(data) < 16:
            raise FormatError(f"{name}: truncated legacy OctoMap binary header")
        res, size = struct.unpack_from("<dI", data, 4)
        if not res > 0:
            raise FormatError(f"{name}: invalid tree resolution {res!r} in legacy binary header")
        return {
            "format": "bt-legacy",
            "id": "OcTree",
            "size": size,
            "res": res,
            "data_start": 16,
            "provenance": None,
        }
    else:
        raise FormatError(
            f"{name}: not an OctoMap file (first line {first[:40]!r}; expected {OT_HEADER!r} or "
            f"{BT_HEADER!r})"
        )
    pos = nl + 1
    n = len(data)
    tid, size, res, prov = "", 0, 0.0, None

    def token(p):
        while p < n and data[p : p + 1].isspace():
            p += 1
        q = p
        while q < n and not data[q : q + 1].isspace():
            q += 1
        return data[p:q].decode("latin-1"), q

    def skip_line(p):
        q = data.find(b"\n", p)
        return n if q < 0 else q + 1

    done = False
    while pos < n and not done:
        tok, pos = token(pos)
        if tok == "data":
            pos = skip_line(pos)
            done = True
        elif tok.startswith("#"):
            end = skip_line(pos)
            line = data[pos - len(tok) : end].decode("utf-8", "replace")
            if line.startswith(PROVENANCE_TAG):
                try:
                    prov = json.loads(line[len(PROVENANCE_TAG) :])
                except ValueError:
                    prov = None
            pos = end
        elif tok == "id":
            tid, pos = token(pos)
        elif tok == "res":
            val, pos = token(pos)
            try:
                res = float(val)
            except ValueError as err:
                raise FormatError(f"{name}: header res {val!r} is not a number") from err
        elif tok == "size":
            val, pos = token(pos)
            try:
                size = int(val)
            except ValueError as err:
                raise FormatError(f"{name}: header size {val!r} is not an integer") from err
        elif tok == "":
            break
        else:
            pos = skip_line(pos)
    if not done:
        raise FormatError(f"{name}: truncated OctoMap header (no 'data' line)")
    if tid == "":
        raise FormatError(f"{name}: OctoMap header has no tree id")
    if tid == "1":
        tid = "OcTree"
    if not (res > 0 and math.isfinite(res)):
        raise FormatError(f"{name}: OctoMap header res must be > 0; got {res!r}")
    return {"format": kind, "id": tid, "size": size, "res": res, "data_start": pos, "provenance": prov}


# ------------------------------------------------------------------------------ reading
def parse_octree_bytes(
    data: bytes, name: str = "<bytes>", clamp_log: tuple[float, float] | None = None
) -> OctreeLeaves:
    """Leaves of an OctoMap ``.ot``/``.bt`` byte string (see the module docstring)."""
    hdr = _parse_header(data, name)
    buf = np.frombuffer(data, np.uint8)
    start = hdr["data_start"]
    size = hdr["size"]
    binary = hdr["format"] != "ot"
    if not binary and hdr["id"] != "OcTree":
        raise FormatError(
            f"{name}: tree type {hdr['id']!r} is not supported; mapqual reads OcTree .ot files (and any .bt)"
        )
    cmin, cmax = (
        (CLAMP_MIN_LOG, CLAMP_MAX_LOG)
        if clamp_log is None
        else (np.float32(clamp_log[0]), np.float32(clamp_log[1]))
    )
    if size == 0:
        empty = np.empty((0, 3), np.int64)
        return OctreeLeaves(
            empty,
            np.empty(0, np.int64),
            np.empty(0, np.float32),
            hdr["res"],
            hdr["id"],
            binary,
            0,
            hdr["provenance"],
        )
    body = buf[start:]
    if binary:
        recs = body[: (len(body) // 2) * 2].reshape(-1, 2)
        word = recs[:, 0].astype(np.int64) | (recs[:, 1].astype(np.int64) << 8)
        states = (word[:, None] >> (2 * np.arange(8))) & 3
        cap = int(np.count_nonzero((states == 1) | (states == 2)) + np.count_nonzero(word == 0) + 1)
        codes = np.empty(cap, np.uint64)
        depth = np.empty(cap, np.int64)
        occ = np.empty(cap, np.int8)
        nleaf, nodes, end = codec.decode_bt(buf, start, codes, depth, occ)
    else:
        cap = max(len(body) // 5, 1)
        codes = np.empty(cap, np.uint64)
        depth = np.empty(cap, np.int64)
        vals = np.empty(cap, np.float32)
        nleaf, nodes, end = codec.decode_ot(buf, start, codes, depth, vals)
    if nleaf == codec.ERR_TRUNCATED:
        raise FormatError(f"{name}: truncated OctoMap data (header promises {size} nodes)")
    if nleaf == codec.ERR_TOO_DEEP:
        raise FormatError(f"{name}: corrupt OctoMap data (nodes deeper than 16 levels)")
    if nodes != size:
        raise FormatError(f"{name}: OctoMap tree size mismatch: read {nodes} nodes, header says {size}")
    codes, depth = codes[:nleaf], depth[:nleaf]
    if binary:
        o = occ[:nleaf]
        vals = np.where(o == 1, cmax, np.where(o == 0, cmin, np.float32(-3.4028234663852886e38))).astype(
            np.float32
        )
    else:
        vals = vals[:nleaf].copy()
    keys = codec.codes_to_keys(codes)
    lv = OctreeLeaves(keys, depth.copy(), vals, hdr["res"], hdr["id"], binary, nodes, hdr["provenance"])
    lv._format = hdr["format"]  # type: ignore[attr-defined]
    lv._trailing = len(data) - end  # type: ignore[attr-defined]
    return lv


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: file not found") from None
    except OSError as err:
        raise FormatError(f"{path}: cannot read ({err})") from err


def read_octree_leaves(path: str | Path) -> OctreeLeaves:
    path = Path(path)
    return parse_octree_bytes(_read_bytes(path), str(path))


def metric_box_keys(bbox, res: float) -> tuple[np.ndarray, np.ndarray]:
    """Key box [kmin, kmax) of the voxels containing any point of a metric box.

    ``bbox`` is ``(xmin, ymin, zmin, xmax, ymax, zmax)`` or ``((xmin, ymin, zmin), (xmax, ymax, zmax))``.
    """
    b = np.asarray(bbox, dtype=np.float64).reshape(-1)
    if b.shape != (6,) or not np.all(np.isfinite(b)) or np.any(b[:3] > b[3:]):
        raise FormatError(
            f"bounding box must be XMIN YMIN ZMIN XMAX YMAX ZMAX with min <= max; got {b.tolist()!r}"
        )
    kmin = np.floor(b[:3] * (1.0 / res)).astype(np.int64) + KEY_OFFSET
    kmax = np.floor(b[3:] * (1.0 / res)).astype(np.int64) + KEY_OFFSET + 1
    return kmin, kmax


def read_octree(path: str | Path, bbox: tuple | None = None, frame_id: str = "map") -> VoxelGrid:
    """An OctoMap ``.ot``/``.bt`` file as a dense log-odds `VoxelGrid` (optional metric crop)."""
    path = Path(path)
    lv = read_octree_leaves(path)
    kmin, kmax = (None, None) if bbox is None else metric_box_keys(bbox, lv.res)
    g = lv.to_grid(kmin, kmax, frame_id=frame_id, name=str(path))
    g.metadata["source"] = str(path)
    trailing = int(getattr(lv, "_trailing", 0))  # set by read_octree_leaves
    if trailing:
        g.metadata["trailing_bytes"] = trailing  # after the tree: ignored, as OctoMap does
    return g


# ------------------------------------------------------------------------------ writing
def _as_leaves(source, res: float | None) -> OctreeLeaves:
    if isinstance(source, OctreeLeaves):
        return source
    if isinstance(source, VoxelGrid):
        return OctreeLeaves.from_grid(source)
    if isinstance(source, tuple) and len(source) == 2:
        if res is None:
            raise FormatError("writing OctoMap leaves given as (keys, values) needs res")
        return OctreeLeaves.from_voxels(source[0], source[1], res)
    raise FormatError(f"cannot write {type(source).__name__} as an OctoMap tree")


def _sorted(lv: OctreeLeaves):
    keys = lv.keys
    if len(keys) and (keys.min() < 0 or keys.max() >= 2 * KEY_OFFSET):
        raise FormatError("voxel keys outside OctoMap's key range (±32768 voxels around the origin)")
    codes, in_order = codec.sorted_morton_codes(np.ascontiguousarray(keys, np.int64))
    if in_order:  # already in tree order (e.g. the mapper's)
        return codes, np.ascontiguousarray(lv.depth, np.int64), np.ascontiguousarray(lv.values, np.float32)
    order = np.argsort(codes, kind="stable")
    codes = codes[order]
    if len(codes) > 1 and np.any(codes[1:] == codes[:-1]):
        raise FormatError("duplicate voxel keys; an OctoMap tree has one leaf per voxel")
    return codes, lv.depth[order].astype(np.int64), lv.values[order].astype(np.float32)


def _header(first: str, tree_type: str, nodes: int, res: float, provenance: dict | None) -> bytes:
    h = first + "\n" + _COMMENT
    if provenance is not None:
        h += PROVENANCE_TAG + json.dumps(provenance, default=str, separators=(",", ":")) + "\n"
    h += f"id {tree_type}\nsize {nodes}\nres {res:g}\ndata\n"
    return h.encode("utf-8")


def _ot_buffer(source, res: float | None, provenance: dict | None) -> np.ndarray:
    """The ``.ot`` file as one uint8 array: the header, then the node records written in place."""
    lv = _as_leaves(source, res)
    codes, depth, vals = _sorted(lv)
    nodes = int(codec.count_nodes(codes, depth))
    head = _header(OT_HEADER, "OcTree", nodes, lv.res, provenance)
    out = np.empty(len(head) + 5 * nodes, np.uint8)
    out[: len(head)] = np.frombuffer(head, np.uint8)
    got = codec.encode_ot(codes, depth, vals, out, len(head))
    assert got == nodes
    if np.dtype("<f4") != np.float32:  # big-endian machine: the records were written natively
        recs = out[len(head) :].reshape(-1, 5)
        recs[:, :4] = recs[:, :4].copy().view(np.float32).byteswap().view(np.uint8)
    return out


def ot_bytes(source, res: float | None = None, provenance: dict | None = None) -> bytes:
    """OctoMap ``.ot`` bytes of leaves / a grid (tree as OctoMap writes it, inner = max child)."""
    return _ot_buffer(source, res, provenance).tobytes()


def bt_bytes(source, res: float | None = None, provenance: dict | None = None) -> bytes:
    """OctoMap ``.bt`` bytes: max-likelihood leaves, pruned, two bits per child (writeBinary)."""
    lv = _as_leaves(source, res)
    codes, depth, vals = _sorted(lv)
    state = (vals >= 0).astype(np.float32)  # isNodeOccupied: log-odds >= logit(0.5) = 0
    n = int(codec.prune_equal(codes, depth, state))
    codes, depth, state = codes[:n], depth[:n], state[:n]
    nodes = int(codec.count_nodes(codes, depth))
    out = np.zeros(2 * nodes + 2, np.uint8)
    nbytes = codec.encode_bt(codes, depth, state > 0, out)
    return _header(BT_HEADER, "OcTree", nodes, lv.res, provenance) + out[:nbytes].tobytes()


def add_provenance(data: bytes, provenance: dict) -> bytes:
    """Insert mapqual's provenance comment after the first header line of OctoMap bytes."""
    nl = data.index(b"\n") + 1
    line = PROVENANCE_TAG + json.dumps(provenance, default=str, separators=(",", ":")) + "\n"
    return data[:nl] + line.encode("utf-8") + data[nl:]


def _write(path: str | Path, data: bytes | memoryview) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path


def write_ot(path: str | Path, source, res: float | None = None, provenance: dict | None = None) -> Path:
    return _write(path, _ot_buffer(source, res, provenance).data)  # no copy into a bytes object


def write_bt(path: str | Path, source, res: float | None = None, provenance: dict | None = None) -> Path:
    return _write(path, bt_bytes(source, res, provenance))


def describe_octree(path: str | Path) -> dict:
    """Resolution, tree type, node/leaf counts, pruned leaves, known/occupied/free voxels, bbox."""
    path = Path(path)
    lv = read_octree_leaves(path)
    box = lv.key_bbox()
    d = {
        "path": str(path),
        "format": getattr(lv, "_format", "bt" if lv.binary else "ot"),
        "tree_type": lv.tree_type,
        "res": lv.res,
        "nodes": lv.nodes,
        "leaves": len(lv),
        "pruned_leaves": int(np.count_nonzero(lv.depth < codec.DEPTH)),
        **{f"voxels_{k}": v for k, v in lv.counts().items()},
        "trailing_bytes": int(getattr(lv, "_trailing", 0)),
    }
    if box is not None:
        d["bbox_min"] = ((box[0] - KEY_OFFSET) * lv.res).tolist()
        d["bbox_max"] = ((box[1] - KEY_OFFSET) * lv.res).tolist()
    if lv.provenance:
        d["provenance"] = lv.provenance
        georef = lv.provenance.get("georef")
        if isinstance(georef, dict):  # --recentre: the shift its coordinates carry (formats/clouds/georef.py)
            d["recentred_by"] = georef.get("shift")
    return d
