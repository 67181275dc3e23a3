"""eval-metrics inputs: a point cloud as --map (voxelised 0/1, warned), build-reference's
.ot/.bt as --reference, and the warnings for a map and a reference given the wrong way round."""

import numpy as np
import pytest
from cli_helpers import run_cli

from mapqual.core.base.transforms import make_pose
from mapqual.formats.clouds.reader import write_cloud
from mapqual.formats.products.study_table import read_table_csv

RES = "0.25"


@pytest.fixture
def scene(tmp_path, capsys):
    """A floor and a wall on a 0.25 m lattice: the reference (PLY -> .npz and .ot) and a one-scan map."""
    g = np.arange(-16, 17) / 4.0
    X, Y = np.meshgrid(g, g)
    floor = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    wall = np.c_[np.full(X.size, 4.0), X.ravel(), (Y.ravel() + 4) / 2]
    pts = np.r_[floor, wall]
    write_cloud(tmp_path / "ref.ply", pts)
    write_cloud(tmp_path / "scan.pcd", pts, transform=make_pose([0, 0, 1.0], [0, 0, 0, 1]))
    for args in (
        ["build-reference", tmp_path / "ref.ply", "-o", tmp_path / "ref.npz", "--res", RES],
        ["build-reference", tmp_path / "ref.ply", "-o", tmp_path / "ref.ot", "--res", RES],
        ["build-map", tmp_path / "scan.pcd", "-o", tmp_path / "map.npz", "--res", RES],
        ["build-map", tmp_path / "scan.pcd", "-o", tmp_path / "map.ot", "--res", RES],
    ):
        code, _, err = run_cli(args, capsys)
        assert code == 0, err
    return tmp_path


def _eval(capsys, out, map_path, ref_path, *extra):
    code, _, err = run_cli(
        ["eval-metrics", "--map", map_path, "--reference", ref_path, "-o", out, "--no-plots", *extra], capsys
    )
    assert code == 0, err
    cols, _ = read_table_csv(out / "cuboids.csv")
    return cols, err


def test_a_cloud_as_map_is_voxelised_and_warned_about(scene, capsys):
    cols, err = _eval(capsys, scene / "e", scene / "ref.ply", scene / "ref.npz")
    assert "--map " + str(scene / "ref.ply") + " is a point cloud, voxelised at the reference's 0.25 m" in err
    assert "DKL, L1 and WD then compare binary grids" in err
    # the map is the reference's own cloud: every occupied cuboid is reconstructed exactly
    occ = [i for i, s in enumerate(cols["set"]) if s == "occ" and cols["observed"][i] == "True"]
    assert len(occ) > 10
    for i in occ:
        assert float(cols["cov@0.8@0.05"][i]) == 1.0 and float(cols["acc@0.8@0.05"][i]) == 1.0
        assert float(cols["ahd@0.8"][i]) == 0.0 and abs(float(cols["dkl"][i])) < 1e-9
        assert cols["n_rec@0.8"][i] == cols["n_gt"][i]


def test_a_cloud_map_needs_a_reference_grid(scene, capsys):
    code, _, err = run_cli(
        ["eval-metrics", "--map", scene / "ref.ply", "--reference", scene / "ref.ply", "-o", scene / "e"],
        capsys,
    )
    assert code == 1 and "is a point cloud, voxelised at the reference's resolution: --reference must" in err


@pytest.mark.parametrize("tree", ["ref.ot", "ref.bt"])
def test_build_reference_trees_are_references(scene, capsys, tree):
    if tree == "ref.bt":
        code, _, err = run_cli(
            ["build-reference", scene / "ref.ply", "-o", scene / tree, "--res", RES], capsys
        )
        assert code == 0, err
    from_tree, err = _eval(capsys, scene / "t", scene / "map.npz", scene / tree, "--occ-threshold", "0.5")
    assert "swapped" not in err
    from_npz, _ = _eval(capsys, scene / "n", scene / "map.npz", scene / "ref.npz", "--occ-threshold", "0.5")
    assert from_tree == from_npz  # the tree read back as the 0/1 grid it was written from


def test_swapped_map_and_reference_are_named(scene, capsys):
    _, err = _eval(capsys, scene / "s", scene / "ref.npz", scene / "map.npz")
    assert f"--map {scene / 'ref.npz'} is a reference grid (0/1, from build-reference)" in err
    assert f"--reference {scene / 'map.npz'} is an occupancy map" in err
    assert err.count("--map and --reference swapped?") == 2
    _, err = _eval(capsys, scene / "t", scene / "ref.ot", scene / "map.ot")
    assert f"--map {scene / 'ref.ot'} is a reference grid" in err
    assert f"--reference {scene / 'map.ot'} is an occupancy map (kind 'logodds')" in err
    _, err = _eval(capsys, scene / "u", scene / "map.npz", scene / "ref.npz")
    assert "swapped" not in err
