"""An output replaces only a file mapqual wrote as the same kind of output."""

import json

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.files.ownership import check_replaceable, check_replaceable_map, file_kind
from mapqual.formats.octomap.tree_files import write_ot
from mapqual.formats.products.grid_npz import save_grid_npz


def test_kinds_of_files_and_what_may_replace_them(tmp_path):
    g = VoxelGrid(np.full((2, 2, 2), 0.7, np.float32), 0.1, np.full(3, KEY_OFFSET), kind="probability")
    grid = save_grid_npz(g, tmp_path / "g.npz")
    ot = write_ot(tmp_path / "m.ot", g, provenance={"producer": "mapqual"})
    plain_ot = write_ot(tmp_path / "other.ot", g)  # e.g. octomap_server's: no mapqual provenance
    np.savez(tmp_path / "user.npz", a=np.zeros(3))
    (tmp_path / "rec.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)  # someone's recording
    (tmp_path / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 64)
    (tmp_path / "t.csv").write_text("# mapqual: {}\na,b\n1,2\n")
    bag = tmp_path / "sim.mcap"
    bag.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 64)
    (tmp_path / "sim.mcap.json").write_text(json.dumps({"producer": "mapqual simulate"}))
    assert [
        file_kind(p)
        for p in (
            grid,
            ot,
            plain_ot,
            tmp_path / "user.npz",
            tmp_path / "rec.mcap",
            tmp_path / "photo.png",
            tmp_path / "t.csv",
            bag,
        )
    ] == ["mapqual-grid", "mapqual-octomap", None, None, None, None, "mapqual-table", "mapqual-bag"]
    check_replaceable_map(grid, "-o")
    check_replaceable_map(ot, "-o")
    check_replaceable(tmp_path / "absent.npz", "-o", "mapqual-stats")
    check_replaceable(bag, "-o", "mapqual-bag")
    with pytest.raises(
        ConfigError,
        match=r"g\.npz: exists and is a mapqual-grid file; refusing to replace it with a mapqual-stats",
    ):
        check_replaceable(grid, "-o", "mapqual-stats")
    for p, kind in (
        (plain_ot, "mapqual-octomap"),
        (tmp_path / "user.npz", "mapqual-grid"),
        (tmp_path / "rec.mcap", "mapqual-scanlog"),
        (tmp_path / "photo.png", "mapqual-picture"),
    ):
        with pytest.raises(
            ConfigError, match="exists and was not written by mapqual; refusing to replace it"
        ):
            check_replaceable(p, "-o", kind)


def test_a_parquet_table_with_a_large_footer_is_recognised(tmp_path):
    pytest.importorskip("pyarrow")
    from mapqual.formats.products.study_table import write_table_parquet

    big = {
        "producer": "mapqual",
        "command": "mapqual stats",
        "notes": "x" * 400_000,
    }  # a footer beyond 64 KiB
    p = write_table_parquet({"a": np.arange(3.0)}, tmp_path / "t.parquet", big)
    assert file_kind(p) == "mapqual-table"
    (tmp_path / "other.parquet").write_bytes(b"PAR1" + b"\x00" * 100 + b"PAR1")
    assert file_kind(tmp_path / "other.parquet") is None


def test_pools_grow_less_when_doubling_would_not_fit(monkeypatch):
    from mapqual.core.mapping import block_store

    bb = block_store.BLOCK_BYTES
    monkeypatch.setattr(block_store, "_available_bytes", lambda: 1000 * bb)
    assert block_store._grown_capacity(400, 401, 1) == 800  # doubling fits
    assert block_store._grown_capacity(700, 701, 1) == 875  # 1.25x fits, doubling does not
    assert block_store._grown_capacity(900, 990, 1) == 990  # only what is needed
    with pytest.raises(MemoryError, match="the map would grow to 1,200 blocks"):
        block_store._grown_capacity(900, 1200, 1)
