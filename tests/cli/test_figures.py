"""The commands' figures: colourbars with units, legends outside the data, map previews
without the ground, the values drawn where they belong (hand-built inputs, no command run)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual_cli.plots import _style
from mapqual_cli.plots import map_preview as MP
from mapqual_cli.plots import metrics as PM
from mapqual_cli.plots import nbv as PN
from mapqual_cli.plots import stats as PS


@pytest.fixture
def saved(monkeypatch):
    """Every figure `_style.save` writes, inspected at the moment it is saved: its colourbars'
    labels (matplotlib marks a colourbar's axes with ``_colorbar``), its images' data, the
    legends' boxes in pixels."""
    records = []
    real = _style.save

    def spy(fig, path, *a, **k):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        images = [im for ax in fig.axes for im in ax.get_images()]
        records.append(
            {
                "path": path,
                "fig": fig,
                "colourbars": [ax.get_ylabel() for ax in fig.axes if hasattr(ax, "_colorbar")],
                "images": [np.ma.filled(np.ma.asarray(im.get_array(), dtype=float), np.nan) for im in images],
                "legends": [lg.get_window_extent(renderer) for lg in fig.legends]
                + [ax.get_legend().get_window_extent(renderer) for ax in fig.axes if ax.get_legend()],
            }
        )
        return real(fig, path, *a, **k)

    monkeypatch.setattr(_style, "save", spy)
    return records


def test_units_of_the_metric_and_statistic_columns():
    assert _style.with_unit(_style.metric_label("ahd@0.8"), "ahd@0.8") == "AHD p̂=0.8 (m)"
    assert _style.with_unit(_style.metric_label("cov@0.8@0.05"), "cov@0.8@0.05").endswith("(dimensionless)")
    assert _style.with_unit("predicted ahd", "predicted_ahd") == "predicted ahd (m)"
    assert _style.with_unit("predicted l1", "predicted_l1") == "predicted l1 (voxels)"
    assert _style.with_unit("r_min") == "r_min (m)" and _style.with_unit("n_obs") == "n_obs (scans)"
    assert _style.with_unit("AHD (m)") == "AHD (m)"  # a label naming its unit is kept
    assert _style.unit_of("wd_occ_iter") is None


def test_heat_maps_have_a_colourbar_with_the_unit_and_the_values_in_place(tmp_path, saved):
    # 3 x 2 cuboids on 2 layers (1 m cuboids, x from 1 m, y from -1 m), a few cells missing
    index = np.array([[ix, iy, iz] for iz in (0, 1) for iy in (-1, 0) for ix in (1, 2, 3)])
    keep = np.ones(len(index), bool)
    keep[[4, 9]] = False
    index = index[keep]
    k = len(index)
    table = {
        "ahd@0.8": np.arange(k, dtype=float) * 0.1,
        "cov@0.8@0.05": np.linspace(0.2, 1.0, k),
        "dkl": np.r_[np.full(k - 1, np.nan), 3.0],  # one finite value: still a colour range
        "l1": np.full(k, np.nan),  # nothing to draw: no file
    }
    out = PM.heatmaps(table, index, list(table), tmp_path, "mapqual eval-metrics", 1.0, 0.5)
    assert [p.name for p in out] == [
        "heatmap_ahd_at_0.8.png",
        "heatmap_cov_at_0.8_at_0.05.png",
        "heatmap_dkl.png",
    ]
    labels = [r["colourbars"] for r in saved]
    assert labels == [["AHD p̂=0.8 (m)"], ["COV p̂=0.8 d_r=0.05 (dimensionless)"], ["DKL (nats)"]]
    for rec, col in zip(saved, table):
        layer0, layer1 = rec["images"][:2]
        assert layer0.shape == (2, 3)  # rows y, columns x
        for (ix, iy, iz), v in zip(index, table[col]):
            got = (layer0 if iz == 0 else layer1)[iy + 1, ix - 1]
            assert got == v or (np.isnan(got) and np.isnan(v))
        assert np.isnan(layer0[0 + 1, 2 - 1])  # the missing cuboid (2, 0, 0) stays blank
    with Image.open(out[0]) as im:
        assert im.size[0] == 1400  # full width at 100 dpi
    titles = [ax.get_title() for ax in saved[0]["fig"].axes if ax.get_title()]
    assert titles == ["z 0.5 to 1.5 m", "z 1.5 to 2.5 m"]


def test_distribution_and_correlation_axes_name_units(tmp_path, saved):
    rng = np.random.default_rng(0)
    k = 50
    table = {"ahd@0.8": rng.random(k), "cov@0.8@0.05": rng.random(k)}
    sel = np.ones(k, bool)
    n_rec = rng.integers(0, 5, k)
    PM.distributions(table, sel, list(table), n_rec, rng.integers(1, 9, k), tmp_path / "d.png", "p")
    fig = saved[0]["fig"]
    xlabels = [ax.get_xlabel() for ax in fig.axes if ax.get_visible() and ax.get_xlabel()]
    assert xlabels == [
        "AHD p̂=0.8 (m)",
        "COV p̂=0.8 d_r=0.05 (dimensionless)",
        "n_rec (voxels)",
        "n_gt (voxels)",
    ]
    PM.correlation(table, sel, list(table), tmp_path / "c.png", "p")
    assert saved[1]["colourbars"] == ["Pearson r (dimensionless)"]


def test_cuboid_slices_show_each_slice_in_its_place(tmp_path, saved):
    rng = np.random.default_rng(1)
    gt = (rng.random((4, 4, 4)) > 0.5).astype(np.float32)
    rec = rng.random((4, 4, 4)).astype(np.float32)
    PM.cuboid_slices(gt, rec, 0.8, tmp_path / "c.png", "one cuboid", "mapqual show-cuboid")
    rows = saved[0]["images"]
    assert len(rows) == 3 and saved[0]["colourbars"] == ["occupancy probability (dimensionless)"]
    for mosaic, arr in zip(rows, (gt, rec, (rec > 0.8).astype(np.float32))):
        for k in range(4):
            np.testing.assert_array_equal(mosaic[:, 5 * k : 5 * k + 4], arr[:, :, k].T)
        assert np.isnan(mosaic[:, 4::5]).all()  # the gaps between slices


def test_stats_layers_label_the_statistic_with_its_unit(tmp_path, saved):
    cols = {"ix": np.array([0, 1, 0]), "iy": np.array([0, 0, 1]), "iz": np.array([0, 0, 0])}
    cols["z"] = np.zeros(3)
    PS.plot_layers(cols, np.array([1.0, 2.0, 3.0]), "r_min", tmp_path / "s.png", 1.0, "mapqual stats")
    assert saved[0]["colourbars"] == ["r_min (m)"]
    np.testing.assert_array_equal(saved[0]["images"][0], [[1.0, 2.0], [3.0, np.nan]])


def _decision(start, goal):
    from mapqual.core.nbv.grids import FREE, OBSTACLE, UNKNOWN

    state = np.full((20, 20), FREE, np.uint8)
    state[0, :] = OBSTACLE
    state[:, 0] = UNKNOWN
    ground = SimpleNamespace(state=state, extent=lambda: (0.0, 10.0, 0.0, 10.0))
    cost = np.hypot(*np.meshgrid(np.arange(20.0), np.arange(20.0), indexing="ij"))
    cand = {"x": np.array([2.0, 5.0, 9.0]), "y": np.array([8.0, 5.0, 9.5]), "gain": np.array([0.1, 0.5, 1.0])}
    step = SimpleNamespace(
        costmap=SimpleNamespace(cost=cost),
        candidates=cand,
        start=start,
        goal=goal,
        gain=0.5,
        cost=0.3,
        utility=0.2,
        step=0,
        reason="",
    )
    return ground, step


@pytest.mark.parametrize("start", [(9.7, 9.7), (0.3, 0.3), (9.7, 0.3), (0.3, 9.7)])
def test_nbv_legend_is_outside_the_data_and_never_covers_the_robot(tmp_path, saved, start):
    ground, step = _decision(start, (5.0, 5.0))
    PN.plot_decision(tmp_path / "nbv.png", ground, step, "nobs: map.npz")
    rec = saved[0]
    fig = rec["fig"]
    data_ax = next(ax for ax in fig.axes if ax.get_images())
    robot = data_ax.transData.transform(start)
    (legend,) = rec["legends"]
    assert not legend.contains(*robot)
    assert not legend.overlaps(data_ax.get_window_extent())  # outside the map altogether
    assert rec["colourbars"] == ["path cost from the robot (cell moves × step cost)"]
    assert "step 0: gain 0.5, cost 0.3, utility 0.2" in data_ax.get_title()


def _grid_with_ground(ground_layer: np.ndarray):
    """A 4 x 3 x 2 m probability grid at 0.1 m: a ground surface at the given z index per
    column (occupied, hit in rings: every column), free air above, a 'trunk' column block."""
    nx, ny, nz = 40, 30, 20
    p = np.full((nx, ny, nz), 0.2, np.float32)
    for i in range(nx):
        for j in range(ny):
            p[i, j, ground_layer[i, j]] = 0.9
            p[i, j, : ground_layer[i, j]] = np.nan  # below the ground: never observed
    p[10:13, 10:12, :] = np.where(np.isnan(p[10:13, 10:12, :]), np.nan, 0.95)  # trunk up to the top
    p[30:32, 5:7, 16] = 0.95  # a branch high up, nothing below it but the ground
    origin = np.array([KEY_OFFSET, KEY_OFFSET, KEY_OFFSET - 5])  # z from -0.5 m
    return VoxelGrid(p, 0.1, origin, kind="probability")


def test_map_preview_leaves_the_ground_band_out(tmp_path, saved):
    flat = np.full((40, 30), 3)  # ground voxel centres at z = -0.5 + 0.35 = -0.15 m
    grid = _grid_with_ground(flat)
    height, ground = MP.heights_above_ground(grid.occupied(), grid.bbox_min[2], grid.res)
    np.testing.assert_allclose(ground, -0.15)
    # the trunk's top voxel (index 19, centre 1.45 m) is 1.6 m above the ground
    np.testing.assert_allclose(height[10:13, 10:12], 1.6)
    np.testing.assert_allclose(height[30:32, 5:7], (-0.5 + 16.5 * 0.1) + 0.15)
    others = np.ones((40, 30), bool)
    others[10:13, 10:12] = others[30:32, 5:7] = False
    assert np.isnan(height[others]).all()  # ground-only columns: nothing drawn
    MP.write_preview(grid, tmp_path / "map.png", "hand-built")
    rec = saved[0]
    assert rec["colourbars"] == ["height above ground (m)"]
    drawn = rec["images"][1].T  # the height layer, back to (x, y)
    assert np.isfinite(drawn).sum() == 3 * 2 + 2 * 2
    # the run's ground height when given: a band that takes the trunk's lower voxels only
    h2, _ = MP.heights_above_ground(grid.occupied(), grid.bbox_min[2], grid.res, ground_z=0.5)
    np.testing.assert_allclose(h2[10:13, 10:12], 1.45 - 0.5)
    assert np.isnan(h2[others]).all()


def test_map_preview_ground_follows_a_slope(tmp_path):
    # the ground climbs one voxel every metre in x: a single band would keep its upper part
    slope = np.repeat((np.arange(40) // 10)[:, None] + 2, 30, axis=1)
    grid = _grid_with_ground(slope)
    height, ground = MP.heights_above_ground(grid.occupied(), grid.bbox_min[2], grid.res)
    others = np.ones((40, 30), bool)
    others[10:13, 10:12] = others[30:32, 5:7] = False
    assert np.isnan(height[others]).all()
    assert np.abs(ground - (-0.5 + (slope + 0.5) * 0.1)).max() <= 0.1 + 1e-9
