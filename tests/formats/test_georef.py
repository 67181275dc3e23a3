"""`--recentre`'s decisions (formats/clouds/georef.py) on hand-computed boxes, and its records."""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.clouds.georef import (
    ComparisonFrame,
    Recentring,
    parse_recentre,
    recentre_limit,
    same_crs,
    stored_georef,
)


def test_parse_recentre_reads_modes_shifts_and_refuses_the_rest():
    assert parse_recentre("auto").mode == "auto" and parse_recentre(None).mode == "auto"
    assert parse_recentre("NONE").mode == "none"
    assert parse_recentre("551000 5800000 0").shift == (551000.0, 5800000.0, 0.0)
    assert parse_recentre("1,2,3").shift == (1.0, 2.0, 3.0)
    assert parse_recentre((1, 2, 3)).shift == (1.0, 2.0, 3.0)
    for bad in ("somewhere", "1 2", "1 2 nan", "missing.npz"):
        with pytest.raises(ConfigError) as err:
            parse_recentre(bad)
        assert err.value.parameter == "recentre"


def test_the_limit_is_10_km_or_half_the_key_range():
    assert recentre_limit(None) == 10_000.0
    assert recentre_limit(0.1) == pytest.approx(KEY_OFFSET * 0.1 / 2)  # 1638.4 m
    assert recentre_limit(1.0) == 10_000.0  # the key range (±32 768 m) is not the limit then


def test_auto_shifts_only_the_axes_beyond_the_limit_by_the_floor_of_the_minimum():
    rc = Recentring("auto", res=0.1)
    rc.decide([551152.7, 5800300.2, 229.5], [551170.0, 5800320.0, 233.0])
    assert rc.shift.tolist() == [551152.0, 5800300.0, 0.0]  # z at 230 m stays
    las = Recentring(
        "auto",
        res=0.1,
        hint={
            "offset": [551000.4, 5799999.6, 200.0],
            "box": ([551152, 5800300, 229], [551170, 5800320, 233]),
        },
    )
    assert las.shift.tolist() == [551000.0, 5800000.0, 0.0]  # the header's offset, rounded to 1 m
    zero = Recentring(
        "auto",
        res=0.1,
        hint={"offset": [0.0, 0.0, 0.0], "box": ([551152.5, 5800300, 229], [551170, 5800320, 233])},
    )
    assert zero.shift.tolist() == [551152.0, 5800300.0, 0.0]  # an offset of 0 does not help: the box minimum
    near = Recentring("auto", res=0.1)
    near.decide([-3.0, -2.0, -1.0], [4000.0, 3.0, 1.0])  # far returns of a scan near 0: no shift helps
    assert not near.shifting and near.shift.tolist() == [0.0, 0.0, 0.0]
    small = Recentring("auto", res=0.1)
    small.decide([100.0, 200.0, 0.0], [150.0, 260.0, 5.0])
    assert not small.shifting and "not needed" in small.how


def test_a_stored_base_is_kept_and_explicit_shifts_are_relative_to_it():
    base = {"shift": [551000.0, 5800000.0, 0.0]}
    keep = Recentring("auto", hint={"stored": base})
    assert not keep.pending and not keep.shifting and keep.shift.tolist() == base["shift"]
    more = Recentring("551100 5800000 0", hint={"stored": base})
    assert more.delta.tolist() == [100.0, 0.0, 0.0] and more.shift.tolist() == [551100.0, 5800000.0, 0.0]
    none = Recentring("none", hint={"stored": base})
    assert none.record()["shift"] == base["shift"]  # the coordinates still carry the base


def test_stored_georef_is_found_through_provenance_and_source_provenance():
    rec = {"shift": [1.0, 2.0, 3.0]}
    assert stored_georef({"georef": rec}) == rec
    assert stored_georef({"provenance": {"georef": rec}}) == rec
    assert stored_georef({"provenance": {"source_provenance": {"georef": rec}}}) == rec
    assert stored_georef({"meta": {"georef": rec}}) == rec
    assert stored_georef({"provenance": '{"georef": {"shift": [1, 2, 3]}}'}) == {"shift": [1, 2, 3]}
    assert stored_georef({"provenance": {}}) is None


def test_same_crs_compares_epsg_then_wkt_and_unknown_never_contradicts():
    assert same_crs({"epsg": 32633}, {"epsg": 32633, "wkt": "x"})
    assert not same_crs({"epsg": 32633}, {"epsg": 32632})
    assert not same_crs({"wkt": "A"}, {"wkt": "B"}) and same_crs({"wkt": "A  B"}, {"wkt": "A B"})
    assert same_crs(None, {"epsg": 32633})


def grid(shift, res=0.5):
    meta = {"provenance": {"georef": {"shift": shift}}} if shift is not None else {}
    return VoxelGrid(np.zeros((2, 2, 2), np.float32), res, np.array([KEY_OFFSET] * 3), "binary", "map", meta)


def test_comparison_frame_refuses_moves_by_whole_voxels_or_keeps():
    frame = ComparisonFrame("auto")
    frame.take(grid([10.0, 0.0, 0.0]), "--map m.ot")
    with pytest.raises(ConfigError, match="--map m.ot is recentred by .* --reference r.npz by"):
        frame.take(grid([11.0, 0.0, 0.0]), "--reference r.npz")
    legacy = ComparisonFrame("auto")
    legacy.take(grid(None), "--map m.ot")  # no record: shift 0
    legacy.take(grid([0.0, 0.0, 0.0]), "--reference r.npz")
    to = ComparisonFrame("10 0 0")
    moved = to.take(grid([11.5, 0.0, -1.0]), "--map m.ot")  # x_10 = x_11.5 + 1.5 m = 3 voxels of 0.5 m
    assert (moved.origin_key - KEY_OFFSET).tolist() == [3, 0, -2]
    assert stored_georef(moved.metadata)["shift"] == [10.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match="not a whole number of 0.5 m voxels"):
        to.take(grid([10.25, 0.0, 0.0]), "--map m.ot")
    assert (
        ComparisonFrame("none").take(grid([5.0, 0, 0]), "--map m.ot").origin_key.tolist() == [KEY_OFFSET] * 3
    )
