"""Lidar ray casting against analytic hits, sensor presets and YAML, range-noise mixture
statistics (SciPy distributions) and localisation noise."""

import numpy as np
import pytest
from scipy import stats

from mapqual.core.base.errors import SimulationError
from mapqual.core.base.transforms import euler_to_quat, make_pose, matrix_to_quat, quat_to_euler
from mapqual.core.sim.assets import TriMesh, make_rect
from mapqual.core.sim.lidar import PRESETS, LidarSimulator, load_sensor, sensor_from_dict
from mapqual.core.sim.noise import POSE_NOISE_LEVELS, RangeNoise, apply_range_noise, perturb_pose


def _plane(half=50.0):
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    return TriMesh(v, np.array([[0, 1, 2], [0, 2, 3]]))


def test_presets_match_data_sheets():
    os1 = PRESETS["os1-16"]
    assert (os1.channels, os1.columns, os1.rate_hz, os1.min_range, os1.max_range) == (
        16,
        512,
        10.0,
        0.3,
        120.0,
    )
    np.testing.assert_allclose(np.degrees(os1.elevations), np.linspace(22.5, -22.5, 16))  # row 0 = top beam
    assert os1.channels * os1.columns * os1.rate_hz == 81920  # thesis: 82e3 points/s
    vlp = PRESETS["vlp-16"]
    np.testing.assert_allclose(np.diff(np.degrees(vlp.elevations)), 2.0)  # 2 degree rings, ring 0 lowest
    bp = PRESETS["bpearl"]
    assert bp.channels * bp.columns * bp.rate_hz == 576000  # thesis: 576e3 points/s
    assert min(bp.elevations) >= 0 and max(bp.elevations) <= np.pi / 2
    d = os1.directions()
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    np.testing.assert_allclose(d[:, 0, 1], 0.0, atol=1e-15)  # column 0 along +x
    assert d[8, 1, 1] < 0  # clockwise spin


def test_plane_hits_match_analytic_ranges():
    h = 0.6
    sim = LidarSimulator(_plane(), "os1-16", mount_height=h)
    yaw = 0.7
    base = make_pose([1.25, -2.5, 0.0], euler_to_quat(0, 0, yaw))
    sweep = sim.scan(base)
    el = np.asarray(sim.sensor.elevations)
    down = el < 0
    expected = h / np.sin(-el[down])
    np.testing.assert_allclose(
        sweep.ranges[down], np.broadcast_to(expected[:, None], sweep.ranges[down].shape), rtol=0, atol=1e-6
    )
    assert np.isnan(sweep.ranges[~down]).all()  # upward beams: no return, NaN
    assert np.isnan(sweep.points[~down]).all()
    # points in the lidar frame are range x direction; in the world they lie on the plane
    T = sim.lidar_pose(base)
    world = sweep.points[down].reshape(-1, 3).astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(world[:, 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(sweep.points[down], axis=-1), sweep.ranges[down], rtol=1e-6)


def test_box_hits_match_analytic_ranges():
    """Lidar inside a closed 4 x 6 x 3 m box: range = min over axes of distance / |d_i|."""
    box = make_rect(size=1.0, height=1.0).transformed(
        0.0, (4.0, 6.0, 3.0), (0.0, 0.0, -1.5)
    )  # x ±2, y ±3, z ±1.5
    sim = LidarSimulator(box, "os1-16", mount=np.eye(4))
    origin = np.array([0.3, -0.4, 0.2])
    sweep = sim.scan(make_pose(origin, [0, 0, 0, 1]))
    d = sim.sensor.directions().reshape(-1, 3).astype(np.float32).astype(np.float64)
    walls_pos = np.array([2.0, 3.0, 1.5]) - origin
    walls_neg = np.array([2.0, 3.0, 1.5]) + origin
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, walls_pos / d, np.where(d < 0, walls_neg / -d, np.inf))
    expected = t.min(axis=1) * np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(sweep.ranges.reshape(-1), expected, rtol=0, atol=1e-6)
    assert np.isfinite(sweep.ranges).all()


def test_min_and_max_range_give_no_return():
    box = make_rect(size=1.0, height=1.0).transformed(0.0, (4.0, 4.0, 4.0), (0.0, 0.0, -2.0))
    near = sensor_from_dict({"preset": "os1-16", "min_range": 2.5})
    sweep = LidarSimulator(box, near, mount=np.eye(4)).scan(np.eye(4))
    assert np.isnan(sweep.ranges[:, 0]).all()  # the wall at 2 m along +x is too close
    far = sensor_from_dict({"preset": "os1-16", "max_range": 2.5})
    sweep = LidarSimulator(box, far, mount=np.eye(4)).scan(np.eye(4))
    assert (
        np.isfinite(sweep.ranges[:, 0]).all() and np.isnan(sweep.ranges[:, 64]).all()
    )  # 2 m ok, 2.83 m at 45° not


def test_simulate_scan_gives_world_points_at_the_mapping_pose():
    sim = LidarSimulator(_plane(), "vlp-16", mount_height=0.5)
    true = make_pose([2.0, 1.0, 0.0], euler_to_quat(0, 0, 0.3))
    scan = sim.simulate_scan(true, stamp_ns=5)
    assert scan.stamp_ns == 5 and len(scan) > 0
    np.testing.assert_allclose(scan.points[:, 2], 0.0, atol=1e-5)
    np.testing.assert_allclose(scan.origin, [2.0, 1.0, 0.5])
    shifted = true.copy()
    shifted[2, 3] += 0.1
    scan2 = sim.simulate_scan(true, mapping_pose=shifted)
    np.testing.assert_allclose(scan2.points[:, 2], 0.1, atol=1e-5)


def test_sensor_yaml_and_missing_fields(tmp_path):
    good = tmp_path / "lidar.yaml"
    good.write_text(
        "name: toy\nchannels: 4\nvertical_fov_deg: [-10, 10]\ncolumns: 90\nrate_hz: 5\nmin_range: "
        "0.2\nmax_range: 40\n"
    )
    m = load_sensor(good)
    assert (m.name, m.channels, m.columns, m.period_ns) == ("toy", 4, 90, 200_000_000)
    np.testing.assert_allclose(np.degrees(m.elevations), [10, 10 / 3, -10 / 3, -10])
    for missing in ("columns", "rate_hz", "min_range", "max_range"):
        bad = tmp_path / f"no_{missing}.yaml"
        lines = [line for line in good.read_text().splitlines() if not line.startswith(missing)]
        bad.write_text("\n".join(lines) + "\n")
        with pytest.raises(SimulationError, match=f"{bad}.*'{missing}'"):
            load_sensor(bad)
    nofov = tmp_path / "nofov.yaml"
    nofov.write_text("channels: 4\ncolumns: 90\nrate_hz: 5\nmin_range: 0.2\nmax_range: 40\n")
    with pytest.raises(SimulationError, match="vertical_fov_deg"):
        load_sensor(nofov)
    with pytest.raises(SimulationError, match="min_range < max_range"):
        sensor_from_dict({"preset": "os1-16", "min_range": 50, "max_range": 10})
    with pytest.raises(SimulationError, match="unknown sensor"):
        load_sensor("hdl-32")


# range noise -------------------------------------------------------------------------------
def test_each_noise_component_has_the_thesis_spread():
    rng = np.random.default_rng(1)
    r0, rmin, n = 10.0, 0.3, 200_000
    g = apply_range_noise(np.full(n, r0), rmin, rng, RangeNoise(1.0, 0.008, 0.0, 0.01, 0.0, 0.03))
    assert stats.kstest(g - r0, stats.norm(0, 0.008).cdf).pvalue > 1e-3
    s = apply_range_noise(np.full(n, r0), rmin, rng, RangeNoise(0.0, 0.008, 1.0, 0.01, 0.0, 0.03))
    assert stats.kstest(r0 - s, stats.halfnorm(scale=0.01 * r0).cdf).pvalue > 1e-3
    u = apply_range_noise(np.full(n, r0), rmin, rng, RangeNoise(0.0, 0.008, 0.0, 0.01, 1.0, 0.03))
    assert stats.kstest(u, stats.uniform(rmin, r0 + 0.03 - rmin).cdf).pvalue > 1e-3


def test_mixture_proportions_on_a_million_points():
    rng = np.random.default_rng(2)
    r0, rmin, n = 10.0, 0.3, 1_000_000
    r = apply_range_noise(np.full(n, r0), rmin, rng)
    assert np.isfinite(r).all()
    # far below r0: only the uniform component (0.1 %) reaches there
    p_far = 0.001 * (r0 - 0.6 - rmin) / (r0 + 0.03 - rmin)
    k = np.count_nonzero(r < r0 - 0.6)
    assert abs(k - n * p_far) < 5 * np.sqrt(n * p_far)
    # more than 5 cm short: short returns beyond 0.5 sigma plus uniform returns there
    p_short = (
        0.039 * 2 * stats.norm.sf(0.05 / 0.1)
        + 0.001 * (r0 - 0.05 - rmin) / (r0 + 0.03 - rmin)
        + 0.96 * stats.norm.cdf(-0.05 / 0.008)
    )
    k = np.count_nonzero(r < r0 - 0.05)
    assert abs(k - n * p_short) < 5 * np.sqrt(n * p_short)

    # the whole distribution against the analytic mixture CDF
    def cdf(x):
        return (
            0.96 * stats.norm.cdf(x, r0, 0.008)
            + 0.039 * 2 * stats.norm.sf(r0 - x, 0, 0.1) * (x <= r0)
            + 0.039 * (x > r0)
            + 0.001 * stats.uniform.cdf(x, rmin, r0 + 0.03 - rmin)
        )

    assert stats.kstest(r[:200_000], cdf).pvalue > 1e-3


def test_points_at_or_below_min_range_are_dropped():
    rng = np.random.default_rng(3)
    r0, rmin, n = 0.31, 0.3, 400_000
    r = apply_range_noise(np.full(n, r0), rmin, rng)
    ok = np.isfinite(r)
    assert (r[ok] > rmin).all()
    p_drop = 0.96 * stats.norm.cdf((rmin - r0) / 0.008) + 0.039 * 2 * stats.norm.sf((r0 - rmin) / (0.01 * r0))
    k = np.count_nonzero(~ok)
    assert abs(k - n * p_drop) < 5 * np.sqrt(n * p_drop)
    # no-returns stay no-returns
    assert np.isnan(apply_range_noise(np.array([np.nan, np.inf]), rmin, rng)).all()


def test_noise_is_seeded():
    a = apply_range_noise(np.linspace(1, 20, 1000), 0.3, np.random.default_rng(9))
    b = apply_range_noise(np.linspace(1, 20, 1000), 0.3, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)


# localisation noise ----------------------------------------------------------------------
@pytest.mark.parametrize("level", [1, 2])
def test_pose_noise_levels_statistics(level):
    sp, so = POSE_NOISE_LEVELS[level]
    rng = np.random.default_rng(level)
    T = make_pose([1.0, 2.0, 0.0], euler_to_quat(0, 0, 0.4))
    n = 6000
    out = [perturb_pose(T, level, rng) for _ in range(n)]
    dp = np.array([o[:3, 3] - T[:3, 3] for o in out])
    eul = np.array([quat_to_euler(matrix_to_quat(o[:3, :3])) for o in out])
    # sample std within the 99.9 % chi-square band of the table's sigma
    lo, hi = np.sqrt(stats.chi2.ppf([0.0005, 0.9995], n - 1) / (n - 1))
    for k in range(3):
        assert lo * sp < dp[:, k].std(ddof=1) < hi * sp
    assert lo * so < (eul[:, 2] - 0.4).std(ddof=1) < hi * so
    np.testing.assert_allclose(eul[:, :2], 0.0, atol=1e-12)  # yaw only by default
    rpy = np.array(
        [
            quat_to_euler(matrix_to_quat(perturb_pose(T, level, rng, all_axes=True)[:3, :3]))
            for _ in range(1500)
        ]
    )
    assert 0.8 * so < rpy[:, 0].std() < 1.2 * so


def test_pose_noise_level_zero_and_bad_level():
    T = make_pose([1.0, 2.0, 0.0], euler_to_quat(0, 0, 0.4))
    np.testing.assert_array_equal(perturb_pose(T, 0, np.random.default_rng(0)), T)
    with pytest.raises(SimulationError, match="pose-noise-level"):
        perturb_pose(T, 3, np.random.default_rng(0))
