"""`mapqual build-reference` and `mapqual align` end to end, on files written into tmp_path."""

from __future__ import annotations

import json

import cli_helpers
import numpy as np
import pytest
from cli_helpers import run_cli

from mapqual.core.base.grid import KEY_OFFSET
from mapqual.formats.clouds.meshes import Mesh, write_mesh
from mapqual.formats.clouds.reader import Station, write_stations
from mapqual.formats.products.control_points import write_control_points
from mapqual.formats.products.grid_npz import load_grid_npz
from mapqual.formats.products.transform_file import read_transform, write_transform


def run(args, capsys):
    return run_cli(args, capsys, quiet=False)


def error_line(err):
    return cli_helpers.error_line(err, prefix=False)


def box(lo, hi):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    V = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float)
    F = []
    for a, b, c, d in [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]:
        F += [[a, b, c], [a, c, d]]
    return Mesh(V, np.array(F))


def occupied(grid):
    return {tuple(int(v) for v in r) for r in np.argwhere(grid.values > 0.5) + grid.origin_key - KEY_OFFSET}


def shell(lo, hi):
    r = range(lo, hi + 1)
    return {(i, j, k) for i in r for j in r for k in r if {i, j, k} & {lo, hi}}


def pose(yaw, t):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def test_mesh_to_npz_with_preview_and_provenance(tmp_path, capsys):
    write_mesh(tmp_path / "box.obj", box((0, 0, 0), (1, 1, 1)))
    out, png = tmp_path / "ref.npz", tmp_path / "ref.png"
    code, _, err = run(
        [
            "build-reference",
            str(tmp_path / "box.obj"),
            "-o",
            str(out),
            "--res",
            "0.25",
            "--preview",
            str(png),
        ],
        capsys,
    )
    assert code == 0, err
    g = load_grid_npz(out)
    assert g.kind == "binary" and g.res == 0.25 and occupied(g) == shell(0, 4)
    assert g.metadata["provenance"]["parameters"]["method"] == "exact"
    assert "build-reference" in g.metadata["provenance"]["command"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "occupied voxels" in err and "98" in err


@pytest.mark.parametrize("suffix", [".bt", ".ot"])
def test_octomap_output_read_by_pyoctomap(tmp_path, capsys, suffix):
    pyoctomap = pytest.importorskip("pyoctomap")
    write_mesh(tmp_path / "box.stl", box((0, 0, 0), (1, 1, 1)))
    out = tmp_path / f"ref{suffix}"
    code, _, err = run(
        ["build-reference", str(tmp_path / "box.stl"), "-o", str(out), "--res", "0.25"], capsys
    )
    assert code == 0, err
    if suffix == ".bt":
        tree = pyoctomap.OcTree(0.25)
        assert tree.readBinary(str(out))
    else:
        tree = pyoctomap.OcTree(0.25).read(str(out))
    occ, free = set(), 0
    for leaf in tree.begin_leafs():
        size = leaf.getSize()
        n = int(round(size / 0.25))
        c = np.asarray(leaf.getCoordinate()) - size / 2
        cells = {
            tuple(int(v) for v in np.round(c / 0.25).astype(int) + (i, j, k))
            for i in range(n)
            for j in range(n)
            for k in range(n)
        }
        if tree.isNodeOccupied(leaf):
            occ |= cells
        else:
            free += len(cells)
    assert occ == shell(0, 4) and free == 125 - 98


def test_world_folder_with_slices_and_crop(tmp_path, capsys):
    world = tmp_path / "world"
    world.mkdir()
    write_mesh(world / "world.ply", box((0.03, 0.03, 0.03), (0.97, 0.97, 0.97)))
    (world / "world.json").write_text(json.dumps({"mesh": "world.ply"}))
    out = tmp_path / "ref.npz"
    code, _, err = run(
        [
            "build-reference",
            str(world),
            "-o",
            str(out),
            "--res",
            "0.25",
            "--method",
            "slices",
            "--crop",
            "0",
            "0",
            "0",
            "0.5",
            "1",
            "1",
        ],
        capsys,
    )
    assert code == 0, err
    g = load_grid_npz(out)
    ring = {(i, j) for i in range(4) for j in range(4) if {i, j} & {0, 3}}
    assert occupied(g) == {(i, j, k) for k in (1, 2, 3) for (i, j) in ring if i < 2}
    assert g.shape == (2, 4, 4)


def test_world_type_travels_with_the_grid(tmp_path, capsys, monkeypatch):
    from mapqual.formats.products.study_inputs import load_reference_cuboids

    world = tmp_path / "w"
    world.mkdir()
    write_mesh(world / "world.ply", box((0.03, 0.03, 0.03), (1.97, 1.97, 1.97)))
    (world / "world.json").write_text(json.dumps({"mesh": "world.ply", "parameters": {"asset": "cross"}}))
    monkeypatch.chdir(tmp_path)
    for src, name in (("w", "a.npz"), ("w/world.ply", "b.npz")):  # relative, as a user types them
        code, _, err = run(["build-reference", src, "-o", name, "--res", "0.25"], capsys)
        assert code == 0, err
        assert load_grid_npz(tmp_path / name).metadata["world_type"] == "cross"
    other = tmp_path / "w2"
    other.mkdir()
    write_mesh(other / "world.ply", box((0.03, 0.03, 0.03), (0.97, 0.97, 0.97)))
    (other / "world.json").write_text(json.dumps({"mesh": "world.ply", "parameters": {"asset": "rect"}}))
    code, _, err = run(["build-reference", "w", "w2", "-o", "c.npz", "--res", "0.25"], capsys)
    assert code == 0, err
    assert "world_type" not in load_grid_npz(tmp_path / "c.npz").metadata  # two types: none recorded
    (world / "world.json").unlink()
    code, _, err = run(
        ["build-reference", "w/world.ply", "-o", "d.npz", "--res", "0.25"], capsys
    )  # a bare mesh
    assert code == 0, err
    assert "world_type" not in load_grid_npz(tmp_path / "d.npz").metadata
    monkeypatch.chdir(world)  # elsewhere the recorded relative source no longer leads to world.json
    assert load_reference_cuboids(tmp_path / "a.npz", cuboid=1.0).world == "cross"


def test_two_ply_stations_with_transform_files(tmp_path, capsys, rng):
    world_a = rng.uniform([0, 0, 0], [2, 1, 1], (200, 3))
    world_b = rng.uniform([1, 0, 0], [3, 2, 1], (200, 3))
    Ta, Tb = pose(0.7, [4, -1, 0.2]), pose(-0.3, [-2, 3, 0.5])
    for name, T, p in (("a", Ta, world_a), ("b", Tb, world_b)):
        local = (p - T[:3, 3]) @ T[:3, :3]
        write_stations(tmp_path / f"{name}.ply", [Station(local)])
        write_transform(tmp_path / f"{name}.txt", T)
    out = tmp_path / "tls.npz"
    code, _, err = run(
        [
            "build-reference",
            str(tmp_path / "a.ply"),
            str(tmp_path / "b.ply"),
            "-o",
            str(out),
            "--transform",
            str(tmp_path / "a.txt"),
            "--transform",
            str(tmp_path / "b.txt"),
        ],
        capsys,
    )
    assert code == 0, err
    expected = {tuple(r) for r in np.floor(np.concatenate([world_a, world_b]) / 0.1).astype(int)}
    assert occupied(load_grid_npz(out)) == expected
    # one transform for two stations: refused with one line
    code, _, err = run(
        [
            "build-reference",
            str(tmp_path / "a.ply"),
            str(tmp_path / "b.ply"),
            "-o",
            str(out),
            "--transform",
            str(tmp_path / "a.txt"),
        ],
        capsys,
    )
    assert code == 1 and "1 --transform given for 2 stations" in error_line(err)


@pytest.mark.parametrize("suffix", [".ptx", ".e57"])
def test_tls_header_poses_and_override(tmp_path, capsys, rng, suffix):
    world_a = rng.uniform([0, 0, 0], [1, 1, 1], (150, 3))
    world_b = rng.uniform([2, 0, 0], [3, 1, 1], (150, 3))
    Ta, Tb = pose(0.5, [1.0, 2.0, 0.0]), pose(-2.0, [4.0, -1.0, 0.5])
    write_stations(
        tmp_path / f"s{suffix}",
        [Station(world_a, transform=Ta, name="st0"), Station(world_b, transform=Tb, name="st1")],
    )
    out = tmp_path / "r.npz"
    code, _, err = run(["build-reference", str(tmp_path / f"s{suffix}"), "-o", str(out)], capsys)
    assert code == 0, err
    expected = {tuple(r) for r in np.floor(np.concatenate([world_a, world_b]) / 0.1).astype(int)}
    assert occupied(load_grid_npz(out)) == expected
    # replace the header poses: station 0 stays in its scanner frame, station 1 keeps its pose
    write_transform(tmp_path / "eye.txt", np.eye(4))
    write_transform(tmp_path / "tb.txt", Tb)
    code, _, err = run(
        [
            "build-reference",
            str(tmp_path / f"s{suffix}"),
            "-o",
            str(out),
            "--transform",
            str(tmp_path / "eye.txt"),
            "--transform",
            str(tmp_path / "tb.txt"),
        ],
        capsys,
    )
    assert code == 0, err
    local_a = (world_a - Ta[:3, 3]) @ Ta[:3, :3]
    expected = {tuple(r) for r in np.floor(np.concatenate([local_a, world_b]) / 0.1).astype(int)}
    assert occupied(load_grid_npz(out)) == expected


def test_align_writes_a_transform_build_reference_accepts(tmp_path, capsys, rng):
    T = pose(1.1, [100.0, -50.0, 2.0])
    src = rng.uniform(-10, 10, (5, 3))
    dst = src @ T[:3, :3].T + T[:3, 3]
    dst[2] += [0.03, 0.0, 0.0]  # one imperfect measurement
    write_control_points(tmp_path / "cp.csv", [f"P{i}" for i in range(5)], src, dst)
    code, _, err = run(["align", str(tmp_path / "cp.csv"), "-o", str(tmp_path / "T.txt")], capsys)
    assert code == 0, err
    est = read_transform(tmp_path / "T.txt")
    np.testing.assert_allclose(est[:3, :3], T[:3, :3], atol=5e-3)
    assert "P0" in err and "P4" in err and "RMS" in err
    residuals = np.linalg.norm(src @ est[:3, :3].T + est[:3, 3] - dst, axis=1)
    assert f"{np.sqrt(np.mean(residuals**2)):.4f}" in err
    code, _, err = run(["align", str(tmp_path / "cp.csv"), "-o", str(tmp_path / "T.json")], capsys)
    data = json.loads((tmp_path / "T.json").read_text())
    np.testing.assert_allclose(data["residuals"], residuals, atol=1e-9)
    assert data["control_points"] == [f"P{i}" for i in range(5)]
    # the mesh, moved by the aligned transform
    write_mesh(tmp_path / "box.off", box((0, 0, 0), (1, 1, 1)))
    code, _, err = run(
        [
            "build-reference",
            str(tmp_path / "box.off"),
            "-o",
            str(tmp_path / "m.npz"),
            "--frame-transform",
            str(tmp_path / "T.txt"),
            "--res",
            "0.5",
        ],
        capsys,
    )
    assert code == 0, err
    g = load_grid_npz(tmp_path / "m.npz")
    assert np.all(g.bbox_min <= est[:3, 3]) and np.all(g.bbox_max >= est[:3, 3])


@pytest.mark.parametrize(
    "rows, message",
    [
        ([[0, 0, 0], [1, 0, 0]], "cp.csv: need at least 3 control-point pairs for a rigid transform; got 2"),
        ([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]], "collinear"),
        ([[0, 0, 0], [1, 0, 0], [0, float("nan"), 0]], "not finite"),
    ],
)
def test_align_bad_control_points(tmp_path, capsys, rows, message):
    src = np.array(rows, float)
    write_control_points(tmp_path / "cp.csv", [f"P{i}" for i in range(len(src))], src, src + 1)
    code, _, err = run(["align", str(tmp_path / "cp.csv"), "-o", str(tmp_path / "T.txt")], capsys)
    assert code == 1 and message in error_line(err)
    assert not (tmp_path / "T.txt").exists()


def test_align_refuses_points_in_different_units(tmp_path, capsys, rng):
    """Destination in millimetres, source in metres: no rigid transform explains them."""
    src = rng.uniform(-5, 5, (6, 3))
    write_control_points(tmp_path / "cp.csv", [f"P{i}" for i in range(6)], src, (src + [10.0, 0, 0]) * 1000.0)
    code, _, err = run(["align", str(tmp_path / "cp.csv"), "-o", str(tmp_path / "T.txt")], capsys)
    assert (
        code == 1
        and "spread 1000x" in error_line(err)
        and "mm vs m?" in err
        and not (tmp_path / "T.txt").exists()
    )
    write_control_points(
        tmp_path / "ok.csv", [f"P{i}" for i in range(6)], src, src + rng.normal(0, 0.01, src.shape)
    )  # survey noise: accepted
    assert run(["align", str(tmp_path / "ok.csv"), "-o", str(tmp_path / "T.txt")], capsys)[0] == 0


def test_align_bad_csv_header(tmp_path, capsys):
    (tmp_path / "cp.csv").write_text("name,x,y,z\nP1,1,2,3\n")
    code, _, err = run(["align", str(tmp_path / "cp.csv"), "-o", str(tmp_path / "T.txt")], capsys)
    assert code == 1 and "lacks columns" in error_line(err)


def test_build_reference_bad_input(tmp_path, capsys):
    write_mesh(tmp_path / "box.stl", box((0, 0, 0), (1, 1, 1)))
    out = tmp_path / "r.npz"
    code, _, err = run(["build-reference", str(tmp_path / "box.stl"), "-o", str(out), "--res", "0"], capsys)
    assert code == 1 and "--res must be a positive" in error_line(err)
    (tmp_path / "nan.txt").write_text("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    code, _, err = run(
        [
            "build-reference",
            str(tmp_path / "box.stl"),
            "-o",
            str(out),
            "--frame-transform",
            str(tmp_path / "nan.txt"),
        ],
        capsys,
    )
    assert code == 1 and "NaN or inf" in error_line(err)
    (tmp_path / "empty.xyz").write_text("# no points\n")
    code, _, err = run(["build-reference", str(tmp_path / "empty.xyz"), "-o", str(out)], capsys)
    assert code == 1 and "empty.xyz" in error_line(err)
    code, _, err = run(["build-reference", str(tmp_path / "box.stl"), "-o", str(tmp_path / "r.png")], capsys)
    assert code == 1 and "unknown grid suffix" in error_line(err)
    (tmp_path / "few.xyz").write_text("0.01 0.01 0.01\n0.02 0.02 0.02\n1.5 1.5 1.5\n")
    code, _, err = run(
        ["build-reference", str(tmp_path / "few.xyz"), "-o", str(out), "--min-points", "5"], capsys
    )
    assert code == 1 and "no voxel holds --min-points 5 points (the fullest holds 2)" in error_line(err)
    code, _, err = run(
        ["build-reference", str(tmp_path / "box.stl"), "-o", str(out), "--preview", str(tmp_path / "p.txt")],
        capsys,
    )
    assert code == 1 and "unsupported picture suffix" in error_line(err)
    assert not out.exists()
