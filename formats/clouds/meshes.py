"""Triangle meshes: STL (ascii and binary), OBJ, PLY, OFF — read, write, describe.

Our own parsers (no silent empty meshes: every problem is a `FormatError` naming the file
and the line or byte), cross-checked in the tests against open3d. Polygons are split into
triangle fans. STL stores each triangle with its own three corners, so identical corners
are welded into shared vertices when read.

World folders: ``mapqual gen-world`` writes a folder with ``world.json`` whose ``"mesh"``
key names the mesh file relative to the folder (``"world.ply"``) beside
``placements.csv``. `resolve_world_mesh` turns such a folder (or its ``world.json``) into
the mesh path, and `read_mesh` accepts one, so every command that takes a mesh also takes
a world folder.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError
from mapqual.formats.clouds.cloud_formats import MESH_SUFFIXES
from mapqual.formats.files.atomic import atomic_path


@dataclass
class Mesh:
    vertices: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) int64 indices into vertices

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.triangles = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])


def resolve_world_mesh(path: str | Path) -> Path:
    """The mesh file of a world folder (``world.json`` → ``"mesh"``), or ``path`` itself."""
    path = Path(path)
    meta = path / "world.json" if path.is_dir() else path if path.name == "world.json" else None
    if meta is None:
        return path
    if not meta.is_file():
        raise FormatError(f"{path}: folder is not a world folder (no world.json naming its mesh)")
    try:
        desc = json.loads(meta.read_text())
        mesh = meta.parent / desc["mesh"]
    except (ValueError, KeyError, TypeError) as err:
        raise FormatError(f"{meta}: world description has no readable 'mesh' entry ({err})") from err
    if not mesh.is_file():
        raise FormatError(f"{meta}: names mesh {desc['mesh']!r}, which does not exist")
    return mesh


def _polygons_to_triangles(faces: list, path: Path, n_vertices: int) -> np.ndarray:
    tris: list[tuple] = []
    for i, f in enumerate(faces):
        f = np.asarray(f, dtype=np.int64)
        if f.size < 3:
            raise FormatError(f"{path}: face {i} has {f.size} vertices; a face needs at least 3")
        tris.extend((f[0], f[k], f[k + 1]) for k in range(1, f.size - 1))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _check(mesh: Mesh, path: Path) -> Mesh:
    if mesh.n_triangles == 0:
        raise FormatError(f"{path}: mesh has no triangles")
    if not np.all(np.isfinite(mesh.vertices)):
        raise FormatError(f"{path}: mesh has non-finite vertex coordinates")
    bad = (mesh.triangles < 0) | (mesh.triangles >= len(mesh.vertices))
    if bad.any():
        t = int(np.nonzero(bad.any(axis=1))[0][0])
        raise FormatError(
            f"{path}: triangle {t} refers to vertex {mesh.triangles[t].tolist()}; the mesh has "
            f"{len(mesh.vertices)} vertices"
        )
    return mesh


def _weld(corners: np.ndarray) -> Mesh:
    verts, inverse = np.unique(corners.reshape(-1, 3), axis=0, return_inverse=True)
    return Mesh(verts, inverse.reshape(-1, 3))


def _read_stl(path: Path) -> Mesh:
    raw = path.read_bytes()
    if len(raw) >= 84:
        (n,) = struct.unpack_from("<I", raw, 80)
        if len(raw) == 84 + 50 * n:
            rec = np.frombuffer(
                raw, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=n, offset=84
            )
            return _weld(rec["v"].astype(np.float64))
    text = raw.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise FormatError(
            f"{path}: not an STL file (binary size {len(raw)} does not match its triangle count, and no "
            "'solid' header)"
        )
    corners = []
    for line_no, line in enumerate(text.splitlines(), 1):
        words = line.split()
        if words and words[0].lower() == "vertex":
            try:
                corners.append([float(w) for w in words[1:4]])
            except ValueError as err:
                raise FormatError(f"{path}: line {line_no}: bad STL vertex {line.strip()!r}") from err
            if len(corners[-1]) != 3:
                raise FormatError(
                    f"{path}: line {line_no}: STL vertex needs 3 coordinates; got {line.strip()!r}"
                )
    if len(corners) % 3:
        raise FormatError(f"{path}: ascii STL has {len(corners)} vertices, not a multiple of 3 (truncated?)")
    return _weld(np.asarray(corners, dtype=np.float64).reshape(-1, 3, 3))


def _read_obj(path: Path) -> Mesh:
    verts, faces = [], []
    for line_no, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        try:
            if words[0] == "v":
                verts.append([float(w) for w in words[1:4]])
                if len(verts[-1]) != 3:
                    raise ValueError("a vertex needs 3 coordinates")
            elif words[0] == "f":
                idx = [int(w.split("/")[0]) for w in words[1:]]
                faces.append(
                    [i - 1 if i > 0 else len(verts) + i for i in idx]
                )  # OBJ: 1-based, negative = relative
        except ValueError as err:
            raise FormatError(
                f"{path}: line {line_no}: bad OBJ {words[0]!r} line {line.strip()!r} ({err})"
            ) from err
    return Mesh(
        np.asarray(verts, dtype=np.float64).reshape(-1, 3), _polygons_to_triangles(faces, path, len(verts))
    )


def _read_off(path: Path) -> Mesh:
    rows = []
    for line_no, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        s = line.split("#", 1)[0].split()
        if s:
            rows.append((line_no, s))
    if not rows or not rows[0][1][0].upper().endswith("OFF"):
        raise FormatError(f"{path}: not an OFF file (first line must be 'OFF')")
    head = rows[0][1][1:] or (rows[1][1] if len(rows) > 1 else [])
    body = rows[1:] if rows[0][1][1:] else rows[2:]
    try:
        nv, nf = int(head[0]), int(head[1])
    except (IndexError, ValueError) as err:
        raise FormatError(
            f"{path}: OFF counts line must be 'n_vertices n_faces n_edges'; got {' '.join(head)!r}"
        ) from err
    if len(body) < nv + nf:
        raise FormatError(
            f"{path}: OFF announces {nv} vertices and {nf} faces but has only {len(body)} data lines"
        )
    try:
        verts = np.array([[float(w) for w in r[1][:3]] for r in body[:nv]], dtype=np.float64).reshape(-1, 3)
    except ValueError as err:
        raise FormatError(f"{path}: OFF vertex lines must start with 3 numbers ({err})") from err
    faces = []
    for line_no, words in body[nv : nv + nf]:
        try:
            k = int(words[0])
            face = [int(w) for w in words[1 : 1 + k]]
        except (ValueError, IndexError) as err:
            raise FormatError(f"{path}: line {line_no}: bad OFF face {' '.join(words)!r}") from err
        if len(face) != k:
            raise FormatError(
                f"{path}: line {line_no}: OFF face announces {k} vertices but lists {len(face)}"
            )
        faces.append(face)
    return Mesh(verts, _polygons_to_triangles(faces, path, nv))


def _read_ply_mesh(path: Path) -> Mesh:
    from mapqual.formats.clouds.ply import read_ply

    elements, _ = read_ply(path)
    vertex, face = elements.get("vertex"), elements.get("face")
    if vertex is None or not all(a in vertex for a in "xyz"):
        raise FormatError(f"{path}: PLY mesh has no vertex element with x, y, z")
    if face is None or not ({"vertex_indices", "vertex_index"} & set(face)):
        raise FormatError(
            f"{path}: PLY file has no face element with vertex_indices (a point cloud, not a mesh?)"
        )
    idx = face.get("vertex_indices", face.get("vertex_index"))
    verts = np.stack([vertex[a].astype(np.float64) for a in "xyz"], axis=1)
    if isinstance(idx, np.ndarray) and idx.ndim == 2 and idx.shape[1] == 3:
        return Mesh(verts, idx.astype(np.int64))
    return Mesh(verts, _polygons_to_triangles(list(idx), path, len(verts)))


_READERS = {".stl": _read_stl, ".obj": _read_obj, ".off": _read_off, ".ply": _read_ply_mesh}


def read_mesh(path: str | Path) -> Mesh:
    """Read a mesh file (STL/OBJ/PLY/OFF) or the mesh of a world folder."""
    path = resolve_world_mesh(path)
    suffix = path.suffix.lower()
    if suffix not in _READERS:
        raise FormatError(
            f"{path}: unknown mesh file type {suffix!r}; expected one of {', '.join(MESH_SUFFIXES)} or a "
            "world folder"
        )
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise FormatError(f"{path}: file is empty")
    return _check(_READERS[suffix](path), path)


def write_mesh(
    path: str | Path, mesh: Mesh, encoding: str | None = None, parameters: dict | None = None
) -> Path:
    """Write a mesh atomically; format from the suffix. STL: ``encoding`` binary (default) or
    ascii; PLY: binary_little_endian (default), binary_big_endian or ascii. Provenance goes in
    a comment (OBJ, OFF, PLY) or, for STL, a sidecar ``<file>.json``."""
    from mapqual.core.base.provenance import provenance
    from mapqual.formats.clouds.station import provenance_line

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _READERS:
        raise FormatError(
            f"{path}: unknown mesh file type {suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}"
        )
    mesh = _check(Mesh(mesh.vertices, mesh.triangles), path)
    prov = provenance(parameters=parameters or {}, format=suffix[1:])
    line = provenance_line(prov)
    v, t = mesh.vertices, mesh.triangles
    if suffix == ".ply":
        from mapqual.formats.clouds.ply import write_ply

        vertex = {"x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}
        write_ply(
            path,
            {"vertex": vertex, "face": {"vertex_indices": t.astype(np.int32)}},
            encoding,
            [f"mapqual provenance {line}"],
        )
        return path
    with atomic_path(path) as tmp:
        if suffix == ".stl" and (encoding or "binary") == "binary":
            rec = np.zeros(len(t), dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
            corners = v[t]
            normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
            norm = np.linalg.norm(normal, axis=1, keepdims=True)
            rec["n"] = np.divide(normal, norm, out=np.zeros_like(normal), where=norm > 0)
            rec["v"] = corners
            header = f"mapqual {prov['versions']['mapqual']} binary STL".encode()[:80].ljust(80, b" ")
            tmp.write_bytes(header + struct.pack("<I", len(t)) + rec.tobytes())
        elif suffix == ".stl":
            corners = v[t]
            out = ["solid mapqual"]
            for c in corners:
                out += [
                    "facet normal 0 0 0",
                    "outer loop",
                    *(f"vertex {p[0]!r} {p[1]!r} {p[2]!r}" for p in c.tolist()),
                    "endloop",
                    "endfacet",
                ]
            tmp.write_text("\n".join(out + ["endsolid mapqual"]) + "\n")
        elif suffix == ".obj":
            lines = [f"# mapqual provenance {line}"] + [f"v {a!r} {b!r} {c!r}" for a, b, c in v.tolist()]
            lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in t.tolist()]
            tmp.write_text("\n".join(lines) + "\n")
        else:
            lines = ["OFF", f"# mapqual provenance {line}", f"{len(v)} {len(t)} 0"] + [
                f"{a!r} {b!r} {c!r}" for a, b, c in v.tolist()
            ]
            lines += [f"3 {a} {b} {c}" for a, b, c in t.tolist()]
            tmp.write_text("\n".join(lines) + "\n")
    if suffix == ".stl":
        from mapqual.formats.files.atomic import write_json

        write_json(Path(str(path) + ".json"), prov)
    return path


def mesh_topology(mesh: Mesh) -> dict:
    """Edge counts on the welded mesh: boundary, manifold, oriented, watertight."""
    welded = _weld(mesh.vertices[mesh.triangles])
    t = welded.triangles
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    degenerate = directed[:, 0] == directed[:, 1]
    directed = directed[~degenerate]
    undirected = np.sort(directed, axis=1)
    _, counts = np.unique(undirected, axis=0, return_counts=True)
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    boundary = int(np.count_nonzero(counts == 1))
    non_manifold = int(np.count_nonzero(counts > 2))
    oriented = bool(np.all(dcounts == 1))
    return {
        "boundary_edges": boundary,
        "non_manifold_edges": non_manifold,
        "edge_manifold": non_manifold == 0,
        "oriented": oriented,
        "watertight": boundary == 0 and non_manifold == 0 and oriented,
        "welded_vertices": int(len(welded.vertices)),
    }


def describe_mesh(path: str | Path) -> dict:
    """Triangles, vertices, bbox, area, watertightness and edge-manifoldness of a mesh.

    ``watertight`` means: on the mesh with identical vertices welded, every edge is shared
    by exactly two triangles that traverse it in opposite directions (closed, manifold and
    consistently oriented). Self-intersections are not tested.
    """
    mesh_path = resolve_world_mesh(path)
    mesh = read_mesh(mesh_path)
    c = mesh.vertices[mesh.triangles]
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    return {
        "path": str(mesh_path),
        "kind": "mesh",
        "format": mesh_path.suffix.lower().lstrip("."),
        "vertices": int(len(mesh.vertices)),
        "triangles": mesh.n_triangles,
        "bbox": {"min": mesh.vertices.min(axis=0).tolist(), "max": mesh.vertices.max(axis=0).tolist()},
        "area": float(area.sum()),
        "degenerate_triangles": int(np.count_nonzero(area == 0)),
        **mesh_topology(mesh),
    }
