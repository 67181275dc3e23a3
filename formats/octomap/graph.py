"""OctoMap scan graphs (``.graph`` binary, ``.log`` text) as a scan source (kind ``graph``).

Binary layout, as ``ScanGraph::writeBinary`` writes it (native little endian)::

    uint32 n_nodes
    n_nodes x node:  uint32 n_points, n_points x (int32 3, 3 x float64)   Pointcloud
                     int32 3, 3 x float64 (x y z)                        Pose6D translation
                     int32 4, 4 x float64 (u=w x y z)                    Pose6D rotation
                     uint32 id
    uint32 n_edges
    n_edges x edge:  uint32 first_id, uint32 second_id, Pose6D constraint, float64 weight

OctoMap reads every float64 into a float32. Points are in the sensor frame of their node.
The text ``.log`` form (what ``log2graph`` converts) is ``NODE x y z roll pitch yaw`` lines
each followed by ``x y z`` point lines; ``#`` lines, empty lines and lines starting with a
space are skipped, like ``ScanGraph::readPlainASCII`` (which, unlike us, also loses a last
line that has no newline). Each NODE is linked to the previous one, as log2graph does.

As a scan source, each node yields a `Scan` whose points are transformed into the map
frame and whose origin is computed exactly as ``graph2tree`` does before
``insertPointCloud`` (float32 octomath arithmetic, see `octomap_pose`), so a map built by
mapqual from the yielded scans can be compared bit for bit with OctoMap on the same file.
Scan graphs carry no time: stamps are nominal, node index x 0.1 s.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.core.base.scan import Scan
from mapqual.formats.files.atomic import atomic_path
from mapqual.formats.octomap.pose import Pose6D, graph2tree_scan
from mapqual.formats.sources.base import IngestOptions, IngestSummary

NOMINAL_PERIOD_NS = 100_000_000  # scan graphs have no stamps: 10 Hz nominal
_POINT = np.dtype([("n", "<i4"), ("xyz", "<f8", (3,))])
_POSE = struct.Struct("<i3di4d")
_U32 = struct.Struct("<I")
_EDGE_HEAD = struct.Struct("<II")
_F64 = struct.Struct("<d")


@dataclass
class GraphNode:
    """One node: id, pose (OctoMap float32 Pose6D) and points in the sensor frame (float32)."""

    id: int
    pose: Pose6D
    points: np.ndarray  # (N, 3) float32, sensor frame


@dataclass
class GraphEdge:
    first: int
    second: int
    constraint: Pose6D
    weight: float = 1.0


@dataclass
class ScanGraph:
    nodes: list[GraphNode] = field(default_factory=list)
    edges: list[GraphEdge] = field(default_factory=list)
    format: str = "binary"


def _need(raw: bytes, pos: int, n: int, path: Path, what: str) -> None:
    if pos + n > len(raw):
        raise FormatError(
            f"{path}: scan graph is truncated while reading {what} (byte {pos}, {n} bytes needed, "
            f"{len(raw) - pos} left)"
        )


def _read_pose(raw: bytes, pos: int, path: Path, what: str) -> tuple[Pose6D, int]:
    _need(raw, pos, _POSE.size, path, what)
    n3, x, y, z, n4, u, qx, qy, qz = _POSE.unpack_from(raw, pos)
    if n3 != 3 or n4 != 4:
        raise FormatError(
            f"{path}: {what} at byte {pos} is corrupt: vector sizes {n3}, {n4}; expected 3 and 4"
        )
    return Pose6D((x, y, z), (u, qx, qy, qz)), pos + _POSE.size


def read_graph_binary(path: Path) -> ScanGraph:
    raw = Path(path).read_bytes()
    _need(raw, 0, 4, path, "the node count")
    (n_nodes,) = _U32.unpack_from(raw, 0)
    pos = 4
    graph = ScanGraph(format="binary")
    for i in range(n_nodes):
        _need(raw, pos, 4, path, f"node {i} point count")
        (n_pts,) = _U32.unpack_from(raw, pos)
        pos += 4
        _need(raw, pos, n_pts * _POINT.itemsize, path, f"node {i} points ({n_pts} announced)")
        rec = np.frombuffer(raw, dtype=_POINT, count=n_pts, offset=pos)
        if n_pts and not np.all(rec["n"] == 3):
            raise FormatError(
                f"{path}: node {i} points are corrupt (a point vector does not have 3 components)"
            )
        pos += n_pts * _POINT.itemsize
        pose, pos = _read_pose(raw, pos, path, f"node {i} pose")
        _need(raw, pos, 4, path, f"node {i} id")
        (node_id,) = _U32.unpack_from(raw, pos)
        pos += 4
        graph.nodes.append(GraphNode(node_id, pose, rec["xyz"].astype(np.float32)))
    if pos == len(raw):  # OctoMap always writes the edge count; tolerate its absence
        return graph
    _need(raw, pos, 4, path, "the edge count")
    (n_edges,) = _U32.unpack_from(raw, pos)
    pos += 4
    ids = {n.id for n in graph.nodes}
    for i in range(n_edges):
        _need(raw, pos, _EDGE_HEAD.size, path, f"edge {i}")
        first, second = _EDGE_HEAD.unpack_from(raw, pos)
        pos += _EDGE_HEAD.size
        if first not in ids or second not in ids:
            raise FormatError(
                f"{path}: edge {i} links nodes {first} -> {second}, but the graph has no node "
                f"{first if first not in ids else second}"
            )
        constraint, pos = _read_pose(raw, pos, path, f"edge {i} constraint")
        _need(raw, pos, 8, path, f"edge {i} weight")
        (weight,) = _F64.unpack_from(raw, pos)
        pos += 8
        graph.edges.append(GraphEdge(first, second, constraint, weight))
    if pos != len(raw):
        raise FormatError(
            f"{path}: {len(raw) - pos} unexpected bytes after the last edge (not a scan graph?)"
        )
    return graph


def _parse_floats(words: list[str], n: int, path: Path, line_no: int, what: str) -> list[float]:
    try:
        vals = [float(w) for w in words[:n]]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise FormatError(f"{path}: line {line_no}: expected {what}; got {' '.join(words)!r}")
    return [float(np.float32(v)) for v in vals]  # OctoMap reads them as float


def read_graph_log(path: Path) -> ScanGraph:
    graph = ScanGraph(format="log")
    points: list[list[float]] = []
    pose: Pose6D | None = None

    def close_node() -> None:
        assert pose is not None  # called after a NODE line
        pts = np.array(points, dtype=np.float32).reshape(-1, 3)
        node = GraphNode(len(graph.nodes), pose, pts)
        if graph.nodes:
            prev = graph.nodes[-1]
            graph.edges.append(GraphEdge(prev.id, node.id, prev.pose.inv() * node.pose))
        graph.nodes.append(node)

    with open(path, errors="replace") as fh:
        for line_no, line in enumerate(fh, start=1):
            line = line.rstrip("\r\n")
            if not line or line.startswith("#") or line.startswith(" "):
                continue
            words = line.split()
            if line.startswith("NODE"):
                if pose is not None:
                    close_node()
                x, y, z, roll, pitch, yaw = _parse_floats(
                    words[1:], 6, path, line_no, "'NODE x y z roll pitch yaw'"
                )
                pose = Pose6D.from_euler(x, y, z, roll, pitch, yaw)
                points = []
            else:
                if pose is None:
                    raise FormatError(f"{path}: line {line_no}: point before the first NODE line")
                points.append(_parse_floats(words, 3, path, line_no, "a point 'x y z'"))
    if pose is not None:
        close_node()
    if not graph.nodes:
        raise FormatError(f"{path}: no NODE line; not an OctoMap scan-graph log")
    return graph


def read_graph(path: str | Path) -> ScanGraph:
    """Read a ``.graph`` (binary) or ``.log`` (text) scan graph."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: file is empty")
    if path.suffix.lower() == ".log":
        return read_graph_log(path)
    return read_graph_binary(path)


def _pose_bytes(p: Pose6D) -> bytes:
    return _POSE.pack(3, *(float(c) for c in p.t), 4, *(float(c) for c in p.q))


def _as_node(item, index: int) -> GraphNode:
    if isinstance(item, GraphNode):
        return item
    if isinstance(item, Scan):
        from mapqual.core.base.transforms import quat_normalize

        x, y, z, w = quat_normalize(item.orientation)
        pose = Pose6D(item.origin, (w, x, y, z))
        R = pose.matrix()[:3, :3]
        local = (np.asarray(item.points, dtype=np.float64) - np.asarray(pose.t, dtype=np.float64)) @ R
        return GraphNode(index, pose, local.astype(np.float32))
    raise TypeError(f"write_graph takes Scan or GraphNode items; got {type(item).__name__}")


def write_graph(
    path: str | Path, scans: Iterable, edges: str = "chain", parameters: dict | None = None
) -> Path:
    """Write a binary ``.graph`` as ``ScanGraph::writeBinary`` (atomic, sidecar provenance).

    ``scans``: `Scan` (map-frame points, moved into the sensor frame of their pose) or
    `GraphNode` items. ``edges="chain"`` links consecutive nodes as log2graph does
    (constraint ``prev.inv() * next`` in OctoMap arithmetic, weight 1); ``"none"`` writes
    no edge. Points are stored as float64 of float32 values, so OctoMap reads them exactly.
    """
    from mapqual.core.base.provenance import provenance
    from mapqual.formats.files.atomic import write_json

    path = Path(path)
    nodes = [_as_node(s, i) for i, s in enumerate(scans)]
    if edges not in ("chain", "none"):
        raise FormatError(f"{path}: edges must be 'chain' or 'none'; got {edges!r}")
    links = (
        [GraphEdge(a.id, b.id, a.pose.inv() * b.pose) for a, b in zip(nodes, nodes[1:])]
        if edges == "chain"
        else []
    )
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(_U32.pack(len(nodes)))
        for node in nodes:
            pts = np.ascontiguousarray(node.points, dtype=np.float32).reshape(-1, 3)
            rec = np.empty(len(pts), dtype=_POINT)
            rec["n"] = 3
            rec["xyz"] = pts.astype(np.float64)
            fh.write(_U32.pack(len(pts)))
            fh.write(rec.tobytes())
            fh.write(_pose_bytes(node.pose))
            fh.write(_U32.pack(node.id))
        fh.write(_U32.pack(len(links)))
        for e in links:
            fh.write(_EDGE_HEAD.pack(e.first, e.second) + _pose_bytes(e.constraint) + _F64.pack(e.weight))
    write_json(
        Path(str(path) + ".json"),
        provenance(parameters=parameters or {}, format="octomap-scan-graph", nodes=len(nodes)),
    )
    return path


def node_scan(node: GraphNode, index: int, frame_id: str = "map") -> Scan:
    """The node as a `Scan` in the map frame, exactly as graph2tree inserts it."""
    points, origin = graph2tree_scan(node.pose, node.points)
    u, x, y, z = (float(c) for c in node.pose.q)
    return Scan(
        index * NOMINAL_PERIOD_NS,
        origin.astype(np.float64),
        np.array([x, y, z, u]),
        points,
        frame_id,
        {"node_id": node.id},
    )


class GraphSource:
    """Scan source over a scan graph; fills ``summary`` as it is iterated.

    Selection, noise and ``--transform`` go through the shared `ScanPipeline`; nodes outside
    ``--start/--end`` (nominal times) are not read. Without noise or transform the yielded
    points and origin are bit-identical to what graph2tree inserts.
    """

    def __init__(self, path: Path, options: IngestOptions | None = None):
        from mapqual.formats.sources.scan_filters import validate_options

        self.path = Path(path)
        self.options = options or IngestOptions()
        validate_options(self.options)
        self.frame_id = self.options.fixed_frame
        self.graph = read_graph(self.path)
        self.summary = IngestSummary()
        self.notes: dict[str, str] = {}  # reason -> message, printed in the summary

    def __len__(self) -> int:
        return len(self.graph.nodes)

    def __iter__(self) -> Iterator[Scan]:
        from mapqual.core.base.transforms import quat_to_matrix
        from mapqual.formats.sources.scan_filters import (
            DROP_BAD_POSE,
            DROP_EMPTY,
            NOTE_WINDOW,
            ScanPipeline,
            outside_window_note,
        )

        opts = self.options
        self.summary = IngestSummary()
        self.notes = {}
        pipe = ScanPipeline(opts, self.summary, self.frame_id, recentring=getattr(self, "recentring", None))
        for i, node in enumerate(self.graph.nodes):
            stamp = i * NOMINAL_PERIOD_NS
            if (opts.start is not None and stamp * 1e-9 < opts.start) or (
                opts.end is not None and stamp * 1e-9 > opts.end
            ):
                continue
            n = len(node.points)
            pipe.read(n)
            if not pipe.take_every(n):
                continue
            scan = node_scan(node, i, self.frame_id)
            T = np.eye(4)
            T[:3, :3] = quat_to_matrix(scan.orientation)
            T[:3, 3] = scan.origin
            if not np.isfinite(T).all():  # a NaN/inf node pose: its points would all turn non-finite
                pipe.drop(DROP_BAD_POSE, n)
                continue
            if not pipe.accept_pose(stamp, T, n):
                continue
            ok = np.isfinite(scan.points).all(axis=1)
            pts = scan.points if ok.all() else scan.points[ok]
            self.summary.drop_points("non-finite", int(n - len(pts)))
            if len(pts) == 0:
                pipe.drop(DROP_EMPTY, 0)
                continue
            yield pipe.finish(stamp, T, pts, points_in_fixed=True, extra=scan.extra)
        note = outside_window_note(len(self.graph.nodes), self.summary.scans_read, opts)
        if note:
            self.notes[NOTE_WINDOW] = note


def open_graph_source(path: Path, options: IngestOptions) -> GraphSource:
    return GraphSource(path, options)


def describe_graph(path: str | Path) -> dict:
    """Nodes, edges, points, bounding box of the map-frame points and trajectory length."""
    path = Path(path)
    graph = read_graph(path)
    counts = [len(n.points) for n in graph.nodes]
    lo, hi, origins = None, None, []
    for i, node in enumerate(graph.nodes):
        scan = node_scan(node, i)
        origins.append(scan.origin)
        pts = scan.points[np.isfinite(scan.points).all(axis=1)]
        if len(pts):
            lo = pts.min(axis=0) if lo is None else np.minimum(lo, pts.min(axis=0))
            hi = pts.max(axis=0) if hi is None else np.maximum(hi, pts.max(axis=0))
    origins_arr = np.array(origins).reshape(-1, 3)
    length = (
        float(np.linalg.norm(np.diff(origins_arr, axis=0), axis=1).sum()) if len(origins_arr) > 1 else 0.0
    )
    return {
        "path": str(path),
        "kind": "graph",
        "format": graph.format,
        "nodes": len(graph.nodes),
        "edges": len(graph.edges),
        "points": int(sum(counts)),
        "points_per_node": {"min": min(counts), "mean": float(np.mean(counts)), "max": max(counts)}
        if counts
        else None,
        "bbox": None
        if lo is None or hi is None
        else {"min": lo.astype(float).tolist(), "max": hi.astype(float).tolist()},
        "trajectory_length": length,
    }
