"""Thesis §5.3.1 in miniature: FRONT vs LAT drives past one cross-shaped asset.

Same duration (so the same number of scans) and the same closest approach: n_obs and
r_min of the asset's cuboids stay close, while n_Ω and σ_θ are clearly larger for LAT —
and LAT's map of the asset is better (AHD, computed here independently with SciPy's
cKDTree from the map and the mesh's reference voxels, and through eval-metrics' cuboids
and the stats/metrics join, which must agree).
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mapqual.core.base.scan import Scan
from mapqual.core.base.transforms import matrix_to_quat
from mapqual.core.mapping.mapper import OccupancyMapper
from mapqual.core.reference.reference_grid import voxelize_mesh
from mapqual.core.sim.experiments import Experiment, ExperimentConfig
from mapqual.core.sim.lidar import LidarSimulator
from mapqual.core.sim.world import generate_world
from mapqual.core.stats.viewpoint_stats import ViewpointStats

MAX_RANGE = 10.0


def _run(world, sim, kind):
    cfg = ExperimentConfig(kind=kind, line_length=4.0, speed=1.0, clearance=1.5, seed=0)
    mapper = OccupancyMapper(res=0.1, max_range=MAX_RANGE, threads=1)
    vs = ViewpointStats(cuboid=1.0, sectors=32, max_range=MAX_RANGE)
    for fr in Experiment(world, sim, cfg):
        T = sim.lidar_pose(fr.mapping_pose)
        pts = fr.sweep.valid_points().astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        scan = Scan(fr.stamp_ns, T[:3, 3], matrix_to_quat(T[:3, :3]), pts.astype(np.float32))
        mapper.insert_scan(scan)
        vs.update(scan)
    return mapper.to_grid(), vs.result()


def _ahd(map_grid, gt_centres, lo):
    """AHD (thesis eq. 4.5–4.7) on one 1 m cuboid: max of the two mean directed distances;
    diagonal if empty."""
    occ = map_grid.centers(np.argwhere(map_grid.occupied(0.8)))
    rec = occ[np.all((occ >= lo) & (occ < lo + 1.0), axis=1)]
    gt = gt_centres[np.all((gt_centres >= lo) & (gt_centres < lo + 1.0), axis=1)]
    if len(rec) == 0:
        return np.sqrt(3.0)
    return max(cKDTree(gt).query(rec)[0].mean(), cKDTree(rec).query(gt)[0].mean())


@pytest.fixture(scope="module")
def front_lat():
    world = generate_world("cross", 1, size=16.0, distribution="grid", seed=0)
    sim = LidarSimulator(world.mesh, "os1-16", mount_height=0.6)
    ref = voxelize_mesh(world.mesh.vertices, world.mesh.triangles, 0.1, bbox=(-3, -3, 0, 3, 3, 3))
    centre, radius = world.asset_centres()[0], world.placements[0].footprint
    gt = ref.centers(np.argwhere(ref.values > 0.5))  # every occupied reference voxel (ground too)
    on_asset = (np.linalg.norm(gt[:, :2] - centre, axis=1) <= radius + 0.05) & (gt[:, 2] > 0.15)
    cells = np.unique(np.floor(gt[on_asset]).astype(np.int64), axis=0)
    cells = cells[cells[:, 2] <= 1]  # the layers the 16-beam lidar sees well at these ranges
    return {k: _run(world, sim, k) for k in ("front", "lat")}, gt, cells, ref


def test_diversity_statistics_separate_front_and_lat(front_lat):
    runs, _, cells, _ = front_lat
    assert len(cells) >= 4
    s = {}
    for kind, (_, g) in runs.items():
        flat, inside = g.local(cells)
        assert inside.all()
        s[kind] = {k: g.statistic(k).reshape(-1)[flat] for k in ("n_obs", "r_min", "n_omega", "sigma_theta")}
    assert runs["front"][1].scans == runs["lat"][1].scans  # same duration
    # n_obs and r_min stay close ...
    assert 0.7 <= np.median(s["lat"]["n_obs"]) / np.median(s["front"]["n_obs"]) <= 1.3
    assert np.max(np.abs(s["lat"]["r_min"] - s["front"]["r_min"])) < 0.3
    # ... while the diversity statistics differ clearly
    assert np.median(s["lat"]["n_omega"]) >= 3 * np.median(s["front"]["n_omega"])
    assert np.all(s["lat"]["n_omega"] > s["front"]["n_omega"])
    assert np.mean(s["lat"]["sigma_theta"]) > np.mean(s["front"]["sigma_theta"]) + 0.05


def test_lat_maps_the_asset_better(front_lat):
    runs, gt, cells, _ = front_lat
    ahd = {kind: np.array([_ahd(m, gt, c.astype(float)) for c in cells]) for kind, (m, _) in runs.items()}
    assert np.mean(ahd["lat"]) < 0.6 * np.mean(ahd["front"])
    assert np.median(ahd["lat"]) < np.median(ahd["front"])


def test_through_eval_metrics_and_the_join(front_lat):
    """The same conclusion through eval-metrics' cuboids and the stats/metrics join."""
    from mapqual.core.quality.cuboids import extract_cuboids
    from mapqual.core.quality.metrics import evaluate_cuboids
    from mapqual.core.stats.dataset import join_experiment

    runs, gt, cells, ref = front_lat
    joined = {}
    for kind, (m, g) in runs.items():
        cs = extract_cuboids(m, ref, cuboid=1.0)
        t = evaluate_cuboids(cs, metrics=("ahd", "l1"))
        table = {
            "cuboid_id": cs.ids,
            "ix": cs.index[:, 0],
            "iy": cs.index[:, 1],
            "iz": cs.index[:, 2],
            "set": cs.set_labels,
            "observed": cs.observed,
            **t,
        }
        joined[kind], counts = join_experiment(g.to_table(), table, 1.0, experiment=kind)
        assert counts["kept_occ"] > 0 and counts["kept_empty"] > 0
    ahd, n_omega = {}, {}
    for kind, d in joined.items():
        key = {
            (a, b, c): i
            for i, (a, b, c) in enumerate(zip(d["ix"].tolist(), d["iy"].tolist(), d["iz"].tolist()))
        }
        assert all(tuple(c) in key for c in cells.tolist())  # the asset's cuboids: observed, in U_occ
        rows = [key[tuple(c)] for c in cells.tolist()]
        assert set(d["set"][rows].tolist()) == {"occ"}
        ahd[kind], n_omega[kind] = d["quality"][rows], d["n_omega"][rows]
    assert np.mean(ahd["lat"]) < 0.6 * np.mean(ahd["front"])
    assert np.median(n_omega["lat"]) >= 3 * np.median(n_omega["front"])
    # eval-metrics' AHD agrees with the cKDTree computation on these cuboids
    for kind, (m, _) in runs.items():
        mine = np.array([_ahd(m, gt, c.astype(float)) for c in cells])
        np.testing.assert_allclose(ahd[kind], mine, atol=1e-9)
