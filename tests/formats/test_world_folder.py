"""World folders (``gen-world``'s files): a round trip equal to the generated world, the
mesh read back by an independent reader (open3d), a bare mesh as a world, and the rule
that only a previous world folder is replaced."""

import json

import numpy as np
import pytest

from mapqual.core.base.errors import SimulationError
from mapqual.core.sim.world import generate_world
from mapqual.formats.products.world_folder import load_world, save_world


def test_save_load_round_trip_and_independent_reader(tmp_path):
    import open3d as o3d

    w = generate_world("mixed", 8, size=40, seed=5)
    folder = save_world(w, tmp_path / "w")
    meta = json.loads((folder / "world.json").read_text())
    assert meta["mesh"] == "world.ply" and meta["seed"] == 5 and "provenance" in meta
    assert meta["parameters"]["asset"] == "mixed"
    header = (folder / "world.ply").read_bytes()[:2000]
    assert b"comment mapqual provenance" in header
    back = load_world(folder)
    np.testing.assert_array_equal(back.mesh.vertices, w.mesh.vertices)
    np.testing.assert_array_equal(back.mesh.triangles, w.mesh.triangles)
    assert back.placements == w.placements and back.size == 40
    m = o3d.io.read_triangle_mesh(str(folder / "world.ply"))
    np.testing.assert_allclose(np.asarray(m.vertices), w.mesh.vertices, atol=1e-6)
    assert len(m.triangles) == w.mesh.n_triangles
    # a bare mesh is a world too (no placements: free space from the mesh itself)
    save_world(w, folder)  # a world folder may be replaced ...
    other = tmp_path / "data"
    other.mkdir()
    (other / "precious.txt").write_text("keep me")
    with pytest.raises(SimulationError, match="not a world folder; refusing"):
        save_world(w, other)  # ... any other folder is left alone
    assert (other / "precious.txt").read_text() == "keep me"
    bare = load_world(folder / "world.ply")
    p = w.placements[0]
    assert not bare.is_free([[p.x + 0.8 * p.footprint, p.y]]).any()
    assert bare.size == pytest.approx(40)
