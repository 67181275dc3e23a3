"""eval-metrics warns when (almost) no map voxel passes --occ-threshold (a map from one scan)."""

import json
import math

import numpy as np
import pytest
from cli_helpers import run_cli

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.core.base.scan import Scan
from mapqual.core.mapping.mapper import hits_to_exceed
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual.formats.recordings.scanlog import write_scanlog

RES = 0.1


@pytest.mark.parametrize(
    ("prob_hit", "clamp_max", "p_hat", "hits"),
    [
        # logit(0.8) / logit(0.7) = 1.386 / 0.847 = 1.64 -> 2 hits (p = 0.845)
        (0.7, 0.971, 0.8, 2),
        # logit(0.9) / logit(0.7) = 2.59 -> 3 hits (p = 0.927)
        (0.7, 0.971, 0.9, 3),
        # 4 hits: logodds 3.389 < logit(0.97) = 3.476; the 5th clamps at logit(0.971) = 3.511 > 3.476
        (0.7, 0.971, 0.97, 5),
        # the clamp holds p at 0.971: never above 0.98
        (0.7, 0.971, 0.98, None),
        # logit(0.8) / logit(0.6) = 1.386 / 0.405 = 3.42 -> 4 hits
        (0.6, 0.97, 0.8, 4),
        # one hit gives p = 0.9 exactly (float32 0.89999998): not above 0.9, so 2
        (0.9, 0.99, 0.9, 2),
    ],
)
def test_hits_to_exceed_hand_computed(prob_hit, clamp_max, p_hat, hits):
    assert hits_to_exceed(p_hat, prob_hit, clamp_max) == hits
    ratio = math.log(p_hat / (1 - p_hat)) / math.log(prob_hit / (1 - prob_hit))
    if hits is not None and p_hat < clamp_max and abs(ratio - round(ratio)) > 1e-6:
        assert hits == math.ceil(ratio)  # the unclamped formula, away from whole ratios


def test_hits_to_exceed_equals_octomaps_update_rule():
    """OctoMap's own updateNode (with its clamping), the probability read as float32 as maps are."""
    pyoctomap = pytest.importorskip("pyoctomap")
    for prob_hit, clamp_max in ((0.7, 0.971), (0.6, 0.97), (0.85, 0.95)):
        for p_hat in (0.5, 0.65, 0.8, 0.9, 0.95, 0.96, 0.99):
            tree = pyoctomap.OcTree(RES)
            tree.setProbHit(prob_hit)
            tree.setClampingThresMax(clamp_max)
            want = None
            for k in range(1, 60):
                node = tree.updateNode(np.array([0.05, 0.05, 0.05]), True)
                if float(np.float32(node.getOccupancy())) > p_hat:
                    want = k
                    break
            assert hits_to_exceed(p_hat, prob_hit, clamp_max) == want, (prob_hit, clamp_max, p_hat)


@pytest.fixture
def scene(tmp_path):
    """A wall seen from (0.05, 0.05, 1.05): x = 2.25 m for y < 0, x = 3.45 m for y > 0, and its
    reference grid; scan logs of the same scan once and six times."""
    y, z = np.meshgrid(np.arange(-0.95, 1.0, RES), np.arange(0.05, 2.0, RES))
    y, z = y.ravel(), z.ravel()
    pts = np.c_[np.where(y < 0, 2.25, 3.45), y, z].astype(np.float32)
    origin = np.array([0.05, 0.05, 1.05])
    for name, n in (("one", 1), ("six", 6)):
        write_scanlog(
            tmp_path / f"{name}.mcap", [Scan(i * 100_000_000, origin, [0, 0, 0, 1], pts) for i in range(n)]
        )
    ref = np.zeros((40, 30, 30), np.float32)  # x -0.5..3.5, y -1.5..1.5, z -0.5..2.5 m
    ref[27, 5:15, 5:25] = 1  # the wall's voxels, x [2.2, 2.3)
    ref[39, 15:25, 5:25] = 1  # x [3.4, 3.5)
    key = np.array([KEY_OFFSET - 5, KEY_OFFSET - 15, KEY_OFFSET - 5])
    save_grid_npz(VoxelGrid(ref, RES, key, kind="binary"), tmp_path / "ref.npz")
    return tmp_path, pts


def _warnings(err):
    return [ln for ln in err.splitlines() if ln.startswith("mapqual: warning:")]


def _eval(tmp, name, capsys, *extra):
    code, _, err = run_cli(["build-map", tmp / f"{name}.mcap", "-o", tmp / f"{name}.ot"], capsys)
    assert code == 0, err
    code, _, err = run_cli(
        [
            "eval-metrics",
            "--map",
            tmp / f"{name}.ot",
            "--reference",
            tmp / "ref.npz",
            "-o",
            tmp / f"res_{name}",
        ]
        + ["--cuboid", "0.5", "--no-plots", "--metrics", "cov,ahd", *extra],
        capsys,
    )
    assert code == 0, err
    return err, json.loads((tmp / f"res_{name}" / "summary.json").read_text())


def test_one_scan_map_warns_with_the_hits_it_needs(scene, capsys):
    tmp, pts = scene
    err, summary = _eval(tmp, "one", capsys)
    (line,) = _warnings(err)
    # one scan: every hit voxel at logodds(0.7); the 400 wall voxels of the compared cuboids
    # (x < 3.5: the 20 x 20 of the y < 0 half at x 2.2 and the y > 0 half at 3.4) are occupied
    assert "--occ-threshold 0.8: no map voxel of the compared cuboids has p > 0.8 (400 have p > 0.5)" in line
    assert "the highest probability is 0.7 " in line
    assert "sensor model (prob_hit 0.7, clamp_max 0.971) a voxel needs 2 hits without a miss" in line
    assert "the map holds 1 scan." in line and line.endswith("use --occ-threshold 0.5")
    (check,) = summary["occ_threshold_check"]
    assert check["warning"] and check["voxels_above"] == 0 and check["voxels_occupied"] == 400
    assert check["hits_needed"] == 2 and check["sensor_model_recorded"] and check["scans"] == 1
    assert summary["warnings"] == [line[len("mapqual: warning: ") :]]
    assert summary["statistics"]["cov@0.8@0.05"]["median"] == 0.0  # the silent trap itself
    # at 0.5 the same map passes: no warning
    err, summary = _eval(tmp, "one", capsys, "--occ-threshold", "0.5")
    assert _warnings(err) == [] and not summary["occ_threshold_check"][0]["warning"]
    assert summary["statistics"]["cov@0.5@0.05"]["median"] == 1.0


def test_many_scan_map_does_not_warn(scene, capsys):
    tmp, _ = scene
    err, summary = _eval(tmp, "six", capsys)
    assert _warnings(err) == []
    (check,) = summary["occ_threshold_check"]
    assert not check["warning"] and check["voxels_above"] == check["voxels_occupied"] == 400
    assert check["scans"] == 6


def test_api_result_carries_the_warning(scene, capsys):
    import mapqual

    tmp, _ = scene
    code, _, err = run_cli(["build-map", tmp / "one.mcap", "-o", tmp / "one.npz"], capsys)
    assert code == 0, err
    seen = []
    res = mapqual.evaluate(
        tmp / "one.npz", tmp / "ref.npz", cuboid=0.5, metrics="cov", on_warning=seen.append
    )
    assert len(seen) == 1 and res.warnings == seen and "needs 2 hits" in seen[0]
    assert res.summary["occ_threshold_check"][0]["warning"]


def test_fewer_than_one_percent_above_warns_and_one_percent_does_not():
    import mapqual

    ref = np.zeros((20, 20, 20), np.float32)
    ref[:, :, 5] = 1
    mp = np.full(ref.shape, 0.2, np.float32)  # a probability grid with no sensor model recorded
    mp[:, :, 5] = 0.7  # 400 occupied voxels
    key = np.full(3, KEY_OFFSET)
    mp[:3, 0, 5] = 0.95  # 3 of 400 above 0.8: 0.75 %
    grid = VoxelGrid(mp, RES, key, kind="probability")
    res = mapqual.evaluate(grid, VoxelGrid(ref, RES, key, kind="binary"), metrics="cov")
    (text,) = res.warnings
    assert (
        "only 3 of the 400 occupied map voxels (p > 0.5) of the compared cuboids have p > 0.8 (0.75 %)"
        in text
    )
    assert "the highest probability is 0.95 and with OctoMap's default (the map records none)" in text
    mp[:4, 0, 5] = 0.95  # 4 of 400: 1 %, no warning
    res = mapqual.evaluate(
        VoxelGrid(mp, RES, key, kind="probability"), VoxelGrid(ref, RES, key, kind="binary")
    )
    assert res.warnings == [] and res.summary["occ_threshold_check"][0]["voxels_above"] == 4
