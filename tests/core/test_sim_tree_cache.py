"""The on-disk tree-library cache: equal to a fresh growth, read instead of regrowing,
corrupt entries regrown, MAPQUAL_CACHE_DIR redirects and disables it."""

import numpy as np
import pytest

from mapqual.core.sim import assets as A
from mapqual.core.sim import cache as C

SEED = 5  # a small library of 2 trees keeps the test fast


@pytest.fixture(autouse=True)
def fresh_memory_cache():
    A.tree_library.cache_clear()
    yield
    A.tree_library.cache_clear()


def _assert_equal_to_fresh_growth(lib):
    for i, m in enumerate(lib):
        ref = A.grow_tree(SEED * 1000 + i)  # the independent reference: growing it again
        np.testing.assert_array_equal(m.vertices, ref.vertices)
        np.testing.assert_array_equal(m.triangles, ref.triangles)


def test_cache_is_written_then_read_instead_of_regrowing(tmp_path, monkeypatch):
    monkeypatch.setenv(C.CACHE_ENV, str(tmp_path / "cache"))
    lib = A.tree_library(2, SEED)
    files = list((tmp_path / "cache").glob("trees-*.npz"))
    assert len(files) == 1
    A.tree_library.cache_clear()

    def no_growth(*args, **kwargs):
        raise AssertionError("the cached library was regrown")

    with monkeypatch.context() as m:
        m.setattr(A, "grow_tree", no_growth)
        again = A.tree_library(2, SEED)
    assert len(again) == 2 and again[0].triangles.dtype == np.int32
    for a, b in zip(lib, again):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.triangles, b.triangles)
    _assert_equal_to_fresh_growth(again)
    # another parameter set is another entry, never the same file
    A.tree_library(1, SEED + 1)
    assert len(list((tmp_path / "cache").glob("trees-*.npz"))) == 2


def test_corrupt_entry_is_regrown_and_rewritten(tmp_path, monkeypatch):
    monkeypatch.setenv(C.CACHE_ENV, str(tmp_path))
    A.tree_library(1, SEED)
    (entry,) = tmp_path.glob("trees-*.npz")
    entry.write_bytes(entry.read_bytes()[:1000])  # truncated by a crash or a full disk
    A.tree_library.cache_clear()
    lib = A.tree_library(1, SEED)
    _assert_equal_to_fresh_growth(lib)
    with np.load(entry) as z:  # rewritten complete
        assert int(z["count"]) == 1 and z["v0"].shape == lib[0].vertices.shape


@pytest.mark.parametrize("value", ["", "off", "0"])
def test_cache_can_be_disabled(tmp_path, monkeypatch, value):
    monkeypatch.setenv(C.CACHE_ENV, value)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert C.cache_dir() is None
    A.tree_library(1, SEED)
    assert list(tmp_path.rglob("*.npz")) == []


def test_default_location_follows_xdg(tmp_path, monkeypatch):
    monkeypatch.delenv(C.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert C.cache_dir() == tmp_path / "xdg" / "mapqual"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert C.cache_dir() == tmp_path / ".cache" / "mapqual"


def test_key_depends_on_parameters_and_code(tmp_path):
    src = tmp_path / "grower.py"
    src.write_text("a = 1\n")
    k1 = C.cache_key("trees", {"count": 2}, [src])
    assert k1 == C.cache_key("trees", {"count": 2}, [src])
    assert k1 != C.cache_key("trees", {"count": 3}, [src])
    src.write_text("a = 2\n")
    assert k1 != C.cache_key("trees", {"count": 2}, [src])


def test_unwritable_cache_is_skipped_and_no_temporary_is_left(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv(C.CACHE_ENV, str(blocker / "cache"))  # cannot be created
    _assert_equal_to_fresh_growth(A.tree_library(1, SEED))
    A.tree_library.cache_clear()
    monkeypatch.setenv(C.CACHE_ENV, str(tmp_path / "ok"))
    A.tree_library(1, SEED)
    assert [p.name.startswith("trees-") and p.suffix == ".npz" for p in (tmp_path / "ok").iterdir()] == [True]
    A.tree_library.cache_clear()

    def disk_full(fh, **arrays):
        fh.write(b"PK")  # half an entry, then the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setenv(C.CACHE_ENV, str(tmp_path / "full"))
    monkeypatch.setattr(C.np, "savez", disk_full)
    _assert_equal_to_fresh_growth(A.tree_library(1, SEED))
    assert list((tmp_path / "full").iterdir()) == []  # the temporary is removed, nothing published
