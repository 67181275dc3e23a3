"""Meshes: STL/OBJ/PLY/OFF readers and writers, topology, world folders.

References: open3d (writes files we read, reads files we write, its own watertightness and
edge-manifold tests and surface area) and hand-written files.
"""

import json

import numpy as np
import pytest

from mapqual.core.base.errors import FormatError
from mapqual.formats.clouds.meshes import Mesh, describe_mesh, read_mesh, resolve_world_mesh, write_mesh

o3d = pytest.importorskip("open3d")


def _o3d_mesh(kind="sphere"):
    m = (
        o3d.geometry.TriangleMesh.create_sphere(radius=2.0, resolution=8)
        if kind == "sphere"
        else o3d.geometry.TriangleMesh.create_box(1, 2, 3)
    )
    m.compute_triangle_normals()
    return m


def _same_surface(a_vertices, a_tris, b_vertices, b_tris, atol=0.0):
    """Same set of triangles (as corner coordinates), whatever the vertex numbering."""

    def canon(v, t):
        c = np.round(np.asarray(v)[np.asarray(t)], 5)
        c = np.array([sorted(map(tuple, tri)) for tri in c])
        return c[np.lexsort(c.reshape(len(c), -1).T[::-1])]

    np.testing.assert_allclose(canon(a_vertices, a_tris), canon(b_vertices, b_tris), atol=atol)


@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply", ".off"])
def test_files_written_by_open3d_are_read(tmp_path, suffix):
    m = _o3d_mesh()
    f = tmp_path / f"sphere{suffix}"
    assert o3d.io.write_triangle_mesh(str(f), m)
    mesh = read_mesh(f)
    assert mesh.n_triangles == len(m.triangles)
    _same_surface(mesh.vertices, mesh.triangles, np.asarray(m.vertices), np.asarray(m.triangles), atol=1e-5)
    d = describe_mesh(f)
    assert d["watertight"] == m.is_watertight() is True
    assert d["edge_manifold"] == m.is_edge_manifold()
    assert d["area"] == pytest.approx(m.get_surface_area(), rel=1e-5)
    if suffix == ".stl":  # STL corners are welded into shared vertices
        assert d["vertices"] == len(m.vertices)


@pytest.mark.parametrize(
    "suffix, encoding",
    [
        (".stl", "binary"),
        (".stl", "ascii"),
        (".obj", None),
        (".ply", None),
        (".ply", "ascii"),
        (".off", None),
    ],
)
def test_files_written_by_mapqual_are_read_by_open3d(tmp_path, suffix, encoding):
    m = _o3d_mesh("box")
    mesh = Mesh(np.asarray(m.vertices), np.asarray(m.triangles))
    f = tmp_path / f"box{suffix}"
    write_mesh(f, mesh, encoding=encoding)
    back = o3d.io.read_triangle_mesh(str(f))
    assert len(back.triangles) == 12
    _same_surface(np.asarray(back.vertices), np.asarray(back.triangles), mesh.vertices, mesh.triangles)
    ours = read_mesh(f)
    _same_surface(ours.vertices, ours.triangles, mesh.vertices, mesh.triangles)
    text = (
        (tmp_path / f"box{suffix}.json").read_text()
        if suffix == ".stl"
        else f.read_bytes()[:4000].decode("ascii", "replace")
    )
    assert "mapqual" in text and "provenance" in text or json.loads(text)["producer"] == "mapqual"


def test_open_box_is_not_watertight(tmp_path):
    m = _o3d_mesh("box")
    tris = np.asarray(m.triangles)[1:].copy()  # a copy: open3d frees the old buffer on assignment
    m.triangles = o3d.utility.Vector3iVector(tris)
    f = tmp_path / "open.ply"
    write_mesh(f, Mesh(np.asarray(m.vertices), tris))
    d = describe_mesh(f)
    assert d["watertight"] is False and m.is_watertight() is False
    assert d["boundary_edges"] == 3  # the removed triangle's three edges
    assert d["edge_manifold"] is True and m.is_edge_manifold(allow_boundary_edges=True)
    # a fin: three triangles on one edge is not edge-manifold
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    t = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    write_mesh(f, Mesh(v, t))
    ref = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))
    assert describe_mesh(f)["edge_manifold"] is False and ref.is_edge_manifold() is False


def test_off_polygons_and_obj_negative_indices(tmp_path):
    f = tmp_path / "quad.off"
    f.write_text("OFF\n# a unit square as one quad\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    mesh = read_mesh(f)
    np.testing.assert_array_equal(mesh.triangles, [[0, 1, 2], [0, 2, 3]])
    assert describe_mesh(f)["area"] == pytest.approx(1.0)
    g = tmp_path / "neg.obj"
    g.write_text("v 0 0 0\nv 2 0 0\nv 0 2 0\nvt 0 0\nf -3/1 -2/1 -1/1\n")
    assert describe_mesh(g)["area"] == pytest.approx(2.0)


def test_mesh_errors(tmp_path):
    f = tmp_path / "bad.obj"
    f.write_text("v 0 0 0\nv 1 0 0\nf 1 2 5\n")
    with pytest.raises(
        FormatError, match=r"bad\.obj: triangle 0 refers to vertex \[0, 1, 4\]; the mesh has 2 vertices"
    ):
        read_mesh(f)
    f.write_text("v 0 0 x\n")
    with pytest.raises(FormatError, match=r"line 1: bad OBJ 'v' line"):
        read_mesh(f)
    s = tmp_path / "cut.stl"
    m = _o3d_mesh("box")
    o3d.io.write_triangle_mesh(str(s), m)
    s.write_bytes(s.read_bytes()[:-10])
    with pytest.raises(FormatError, match=r"cut\.stl: not an STL file \(binary size"):
        read_mesh(s)
    e = tmp_path / "empty.stl"
    e.write_bytes(b"")
    with pytest.raises(FormatError, match="file is empty"):
        read_mesh(e)
    c = tmp_path / "cloud.ply"
    c.write_text(
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float "
        "z\nend_header\n1 2 3\n"
    )
    with pytest.raises(FormatError, match="no face element"):
        read_mesh(c)
    o = tmp_path / "short.off"
    o.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n")
    with pytest.raises(FormatError, match="announces 3 vertices and 1 faces but has only 2"):
        read_mesh(o)
    with pytest.raises(FormatError, match="unknown mesh file type '.dae'"):
        read_mesh(tmp_path / "x.dae")


def test_world_folder_resolves_to_its_mesh(tmp_path):
    world = tmp_path / "w1"
    world.mkdir()
    m = _o3d_mesh("box")
    write_mesh(world / "world.ply", Mesh(np.asarray(m.vertices), np.asarray(m.triangles)))
    (world / "placements.csv").write_text("asset,model\n")
    (world / "world.json").write_text(
        json.dumps({"name": "w1", "mesh": "world.ply", "placements": "placements.csv"})
    )
    assert resolve_world_mesh(world) == world / "world.ply"
    assert resolve_world_mesh(world / "world.json") == world / "world.ply"
    assert read_mesh(world).n_triangles == 12
    assert describe_mesh(world)["path"] == str(world / "world.ply")
    (world / "world.json").write_text(json.dumps({"name": "w1"}))
    with pytest.raises(FormatError, match="no readable 'mesh' entry"):
        read_mesh(world)
    (world / "world.json").write_text(json.dumps({"mesh": "gone.ply"}))
    with pytest.raises(FormatError, match="names mesh 'gone.ply', which does not exist"):
        read_mesh(world)
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(FormatError, match="not a world folder"):
        read_mesh(empty)
