"""The bad-input corpus (issue 21, "Tests and corpus"): every kind of crafted, damaged or absurd
input the hardening found, generated here, each given to the real ``mapqual`` console script
in a subprocess under a time cap and a memory cap (``RLIMIT_AS``).

Each case must end with exit code 1 (a crash is 139/134/-11, an abort -6, a usage error 2),
no traceback, exactly one line on stderr: mapqual's error line naming the bad file (its
basename) or the option, and no file or folder (hidden ones included) new in the case's
folder, which holds its inputs and its output location. A hang or a memory blow-up ends at
the caps and fails the case.

The cases run a few at a time (they mostly wait for imports), so the module stays short; each
case is still its own test. Cases whose inputs need the project's writers (bags, models,
worlds) build them in-process from the project's own writers, then damage the bytes.
"""

from __future__ import annotations

import io
import json
import os
import resource
import shutil
import struct
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(os.name != "posix", reason="RLIMIT_AS and preexec_fn: POSIX only")

TIME_CAP = 60.0  # seconds per case; a healthy refusal takes one or two
MEMORY_CAP = 3 << 30  # bytes of address space (numba, llvmlite and open3d start well under it)
PARALLEL = 3
ERROR_PREFIX = "mapqual: error: "
WARNING_PREFIX = "mapqual: warning: "
S = 1_000_000_000


def _mapqual() -> str:
    script = Path(sys.executable).with_name("mapqual")
    return str(script) if script.exists() else shutil.which("mapqual") or "mapqual"


def _capped() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


# ------------------------------------------------------------------------------ input writers
def _las(path: Path, version="1.2", point_format=3, n=40) -> Path:
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=point_format, version=version)
    header.scales = np.array([0.01, 0.01, 0.01])
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.random.default_rng(0).uniform(0, 10, (n, 3)).T
    las.write(str(path))
    return path


def _patch(path: Path, offset: int, fmt: str, *values) -> Path:
    data = bytearray(path.read_bytes())
    struct.pack_into(fmt, data, offset, *values)
    path.write_bytes(bytes(data))
    return path


def _cut(path: Path, keep: float | int) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: keep if isinstance(keep, int) else int(len(data) * keep)])
    return path


def _clouds():
    from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2

    xyz = np.random.default_rng(1).uniform(-3, 3, (200, 3)).astype(np.float32)
    return [("/points", S * k, encode_pointcloud2(xyz, "map", S * k)) for k in (1, 2, 3)]


def _bag(path: Path, **kw) -> Path:
    from mapqual.formats.recordings.bag_writer import write_scan_bag

    return write_scan_bag(path, _clouds(), **kw)


def _tf_bag(path: Path, tf: bool) -> Path:
    """A bag with a lidar cloud on /points and, with ``tf``, the map -> base_link -> lidar chain."""
    from mapqual.formats.recordings.bag_writer import BagWriter

    pts = np.random.default_rng(2).uniform(-3, 3, (50, 3)).astype(np.float32)
    with BagWriter(path) as w:
        w.write_tf(S, [("base_link", "lidar", [0, 0, 1], [0, 0, 0, 1])], static=True)
        for k in range(4):
            t = S + k * S // 10
            if tf:
                w.write_tf(t, [("map", "base_link", [0.2 * k, 0, 0], [0, 0, 0, 1])])
            w.write_cloud("/points", t, pts, "lidar")
    return path


def _pointfield_count_0(path: Path) -> Path:
    """A bag whose PointCloud2 says its z field has count 0 (it was read as 1)."""
    from mapqual.formats.recordings.bag_writer import write_scan_bag
    from mapqual.formats.recordings.pointcloud2 import encode_pointcloud2

    msg = encode_pointcloud2(np.ones((4, 3), np.float32), "lidar", S)
    next(f for f in msg.fields if f.name == "z").count = 0
    return write_scan_bag(path, [("/ouster/points", S, msg)])


def _scanlog(path: Path, n=3) -> Path:
    from mapqual.core.base.scan import Scan
    from mapqual.formats.recordings.scanlog import write_scanlog

    rng = np.random.default_rng(4)
    scans = []
    for i in range(n):
        o = np.array([0.4 * i, 0.0, 1.0])
        d = rng.normal(size=(300, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        scans.append(
            Scan(i * 10**8, o, [0, 0, 0, 1], (o + d * rng.uniform(1, 4, (300, 1))).astype(np.float32))
        )
    return write_scanlog(path, scans)


def _grid(path: Path, origin=(0.0, 0.0, 0.0), kind="probability", shape=(20, 20, 10)) -> Path:
    from mapqual.core.base.grid import VoxelGrid, coord_to_key
    from mapqual.formats.products.grid_npz import save_grid_npz

    v = np.full(shape, 0.2 if kind == "probability" else 0.0, np.float32)
    v[:, :, 0] = 0.9 if kind == "probability" else 1.0
    return save_grid_npz(VoxelGrid(v, 0.1, coord_to_key(np.asarray(origin), 0.1), kind), path)


def _stats(path: Path) -> Path:
    from mapqual.core.stats.grid import StatsGrid
    from mapqual.formats.products.stats_file import save_stats_npz

    rng = np.random.default_rng(2)
    shape = (4, 4, 2)
    n_obs = rng.integers(1, 40, shape)
    r_min = rng.uniform(0.5, 15, shape)
    sum_u = rng.normal(0, 1, shape + (3,))
    sum_u *= (n_obs * 0.5 / np.linalg.norm(sum_u, axis=-1))[..., None]
    g = StatsGrid.from_arrays(
        1.0,
        (0, 0, 0),
        n_obs,
        r_min,
        r_min * n_obs * 1.5,
        r_min * 2,
        sum_u,
        rng.integers(0, 2**32, shape, dtype=np.uint64),
        np.zeros(shape, np.int32),
    )
    return save_stats_npz(g, path, {"producer": "test"})


def _npz_rewrite(src: Path, dst: Path, **changes) -> Path:
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez_compressed(dst, **arrays)
    if src != dst:
        src.unlink()
    return dst


def _pcd(path: Path, text_rows: str, count="1 1 1", points=3) -> Path:
    path.write_text(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
        f"COUNT {count}\nWIDTH {points}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA ascii\n"
        + text_rows
    )
    return path


def _ply(path: Path, ascii: bool = False) -> Path:
    """A 10-vertex PLY whose header claims 10^9 vertices."""
    if ascii:
        rows = "".join(f"{i} {i} {i}\n" for i in range(10))
        head = (
            "ply\nformat ascii 1.0\nelement vertex 10\nproperty float x\nproperty float y\nproperty float z\n"
        )
        path.write_text(head + "end_header\n" + rows)
    else:
        from mapqual.formats.clouds.reader import write_cloud

        write_cloud(path, np.random.default_rng(3).uniform(0, 5, (10, 3)))
    data = path.read_bytes()
    head_end = data.index(b"end_header\n")
    head = data[:head_end].replace(b"element vertex 10\n", b"element vertex 1000000000\n")
    assert head != data[:head_end], "the PLY writer names its vertex count differently"
    path.write_bytes(head + data[head_end:])
    return path


# ---------------------------------------------------------------------------- shared products
@dataclass
class Shared:
    """Valid inputs built once (copied into each case that damages or uses them)."""

    folder: Path

    def copy(self, name: str, dest: Path) -> Path:
        src = self.folder / name
        target = dest / name
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, target)
        return target


def _build_shared(folder: Path) -> Shared:
    from mapqual.core.sim.world import generate_world
    from mapqual.core.stats.predictor import train_quality_models
    from mapqual.formats.products import predictor_file as pf
    from mapqual.formats.products.world_folder import save_world

    rng = np.random.default_rng(5)
    n = 160
    n_obs = rng.integers(1, 60, n).astype(float)
    r_min = rng.uniform(0.5, 20, n)
    sigma = rng.uniform(0, 0.6, n)
    data = {
        "set": np.where(np.arange(n) % 2 == 0, "occ", "empty"),
        "quality": 1.0 / n_obs + 0.02 * r_min - 0.3 * sigma + rng.normal(0, 0.01, n),
        "n_obs": n_obs,
        "r_min": r_min,
        "n_omega": rng.integers(1, 33, n).astype(float),
        "sigma_theta": sigma,
    }
    models, _ = train_quality_models(data, n_estimators=3, n_repeats=1)
    pf.save_predictor(models, folder / "model.skops", {"producer": "test"})
    save_world(generate_world("rect", 3, 16.0, "uniform", 5), folder / "world")
    _stats(folder / "stats.npz")
    return Shared(folder)


def _skops_schema(path: Path) -> dict:
    with zipfile.ZipFile(path) as z:
        return json.loads(z.read("schema.json"))


def _first_tree_nodes_member(schema: dict) -> str:
    forest = schema["content"]["groups"]["content"]["all"]["content"]["occ"]["content"]["forest"]
    est = forest["content"]["content"]["estimators_"]["content"][0]
    return est["content"]["content"]["tree_"]["content"]["content"]["nodes"]["file"]


def _rezip(src: Path, dst: Path, edit: Callable[[str, bytes], bytes], compression=zipfile.ZIP_STORED) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", compression=compression) as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, edit(info.filename, zin.read(info.filename)))
    src.unlink()
    return dst


def _tampered_model(sh: Shared, d: Path, field: str, value) -> Path:
    model = sh.copy("model.skops", d)
    member = _first_tree_nodes_member(_skops_schema(model))

    def edit(name, data):
        if name != member:
            return data
        nodes = np.load(io.BytesIO(data)).copy()
        nodes[field][0] = value
        buf = io.BytesIO()
        np.save(buf, nodes, allow_pickle=False)
        return buf.getvalue()

    return _rezip(model, d / "tampered.skops", edit)


def _bomb_model(sh: Shared, d: Path) -> Path:
    model = sh.copy("model.skops", d)
    return _rezip(
        model,
        d / "bomb.skops",
        lambda name, data: data + b" " * (8 << 20) if name == "schema.json" else data,
        zipfile.ZIP_DEFLATED,
    )


def _string_forest_model(sh: Shared, d: Path) -> Path:
    import skops.io as sio

    from mapqual.formats.products import predictor_file as pf

    obj = sio.load(sh.folder / "model.skops", trusted=pf.TRUSTED_TYPES)
    obj["groups"]["all"]["occ"]["forest"] = "forest"
    sio.dump(obj, d / "string.skops")
    return d / "string.skops"


def _predict(model: Path, d: Path, sh: Shared) -> list:
    return [
        "predict-quality",
        "--model",
        model,
        "--stats",
        sh.copy("stats.npz", d),
        "--no-plots",
        "-o",
        d / "out",
    ]


def _ros1_index_assertion(d: Path) -> Path:
    bag = _bag(d / "index.bag", format="ros1")
    data = bytearray(bag.read_bytes())
    at = [
        i
        for i in range(len(data) - 60)
        if data[i : i + 4] == struct.pack("<I", 47) and b"op=\x04" in data[i : i + 55]
    ]
    assert at, "no index-data record found in the ROS 1 bag"
    struct.pack_into("<I", data, at[0], 48)
    bag.write_bytes(bytes(data))
    return bag


def _cut_ros2_folder(d: Path, storage: str) -> Path:
    bag = _bag(d / f"ros2_{storage}", storage=storage)
    inner = next(f for f in bag.iterdir() if f.name != "metadata.yaml")
    data = inner.read_bytes()
    inner.write_bytes(data[: 21 if storage == "mcap" else (len(data) // 4096 - 1) * 4096 + 5])
    return bag


def _train_metrics(d: Path, sh: Shared) -> tuple[Path, Path]:
    """stats.npz and a metrics folder whose cuboids.csv is cut mid-line."""
    from mapqual.core.quality.cuboids import cuboid_flat_id
    from mapqual.formats.products.stats_file import load_stats_npz
    from mapqual.formats.products.study_table import write_table_csv

    stats = sh.copy("stats.npz", d)
    g = load_stats_npz(stats)
    cells = np.argwhere(g.n_obs >= 0) + g.origin_cell
    k = len(cells)
    metrics = d / "metrics"
    metrics.mkdir()
    table = {
        "cuboid_id": cuboid_flat_id(cells),
        "ix": cells[:, 0],
        "iy": cells[:, 1],
        "iz": cells[:, 2],
        "set": np.where(np.arange(k) % 2 == 0, "occ", "empty"),
        "observed": np.ones(k, bool),
        "n_gt": np.full(k, 5),
        "n_rec": np.full(k, 4),
        "ahd@0.8": np.linspace(0.1, 0.5, k),
        "l1": np.linspace(10, 300, k),
    }
    csv = write_table_csv(table, metrics / "cuboids.csv", {"producer": "test", "parameters": {"cuboid": 1.0}})
    text = csv.read_text()
    csv.write_text(text[: len(text) // 2 + 3])
    return stats, metrics


# ------------------------------------------------------------------------------------ the table
@dataclass
class Case:
    """``make(case_folder, shared)`` writes the inputs and returns the arguments after ``mapqual -q``;
    ``names`` is the file (basename) or option the error line must name, ``says`` a fragment of it;
    ``warns``: a fragment of the one ``mapqual: warning:`` line allowed above it."""

    make: Callable[[Path, Shared], list]
    names: str
    says: str = ""
    warns: str | None = None  # a warning line about the input that may stand above the error


def las_vlrs(d, sh):
    return ["info", _patch(_las(d / "vlrs.las"), 100, "<I", 0xFFFFFFFF)]


def lasf_random(suffix, command):
    def make(d, sh):
        f = d / f"random{suffix}"
        f.write_bytes(b"LASF" + np.random.default_rng(3).bytes(400))
        return [command, f] if command == "info" else [command, f, "-o", d / "out" / "ref.npz"]

    return make


def _rand_mcap(d: Path) -> Path:
    bad = d / "random.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + np.random.default_rng(7).bytes(300))
    return bad


def _world_with_list_json(d: Path, sh: Shared) -> Path:
    world = sh.copy("world", d)
    (world / "world.json").write_text("[1, 2]")
    return world


def _ptx_truncated(d: Path) -> Path:
    f = d / "short.ptx"
    rows = ["2", "2", "0 0 0", "1 0 0", "0 1 0", "0 0 1", "1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"]
    f.write_text("\n".join(rows + ["1 1 1 0.5", "2 2 2 0.5", "3 3 3 0.5"]) + "\n")
    return f


CASES: dict[str, Case] = {
    # LAS / LAZ headers that lie (laspy once looped for minutes, memory past 2 GB)
    "las-4e9-vlrs-info": Case(las_vlrs, "vlrs.las", "number of variable length records 4294967295"),
    "las-4e9-vlrs-build-reference": Case(
        lambda d, sh: ["build-reference", las_vlrs(d, sh)[1], "-o", d / "out" / "ref.npz"],
        "vlrs.las",
        "4294967295",
    ),
    "lasf-random-las-info": Case(lasf_random(".las", "info"), "random.las", "is not a LAS version"),
    "lasf-random-laz-info": Case(lasf_random(".laz", "info"), "random.laz", "is not a LAS version"),
    "lasf-random-laz-build-reference": Case(
        lasf_random(".laz", "build-reference"), "random.laz", "is not a LAS version"
    ),
    "las-scale-0-build-reference": Case(
        lambda d, sh: [
            "build-reference",
            _patch(_las(d / "scale0.las"), 131, "<d", 0.0),
            "-o",
            d / "out" / "ref.npz",
        ],
        "scale0.las",
        "x scale factor 0.0 must be finite and non-zero",
    ),
    "las-point-count-beyond-file": Case(
        lambda d, sh: [
            "build-map",
            _patch(_las(d / "count.las"), 107, "<I", 10**6),
            "--origin",
            "0",
            "0",
            "0",
            "-o",
            d / "out" / "m.ot",
        ],
        "count.las",
        "number of point records 1000000",
    ),
    "laz-point-count-4e9": Case(
        lambda d, sh: ["info", _patch(_las(d / "count.laz"), 107, "<I", 0xFFFFFFFF)],
        "count.laz",
        "number of point records 4294967295",
    ),
    "las-cut-mid-header": Case(
        lambda d, sh: ["info", _cut(_las(d / "cut.las"), 100)], "cut.las", "truncated"
    ),
    # bags
    "ros1-bag-truncated-info": Case(
        lambda d, sh: ["info", _cut(_bag(d / "cut.bag", format="ros1"), 0.5)], "cut.bag", "cannot read"
    ),
    "ros1-bag-truncated-build-map": Case(
        lambda d, sh: ["build-map", _cut(_bag(d / "cut.bag", format="ros1"), 0.5), "-o", d / "out" / "m.ot"],
        "cut.bag",
        "cannot read",
    ),
    "ros1-bag-head-only-ingest": Case(
        lambda d, sh: ["ingest", _cut(_bag(d / "head.bag", format="ros1"), 13), "-o", d / "out" / "log.mcap"],
        "head.bag",
        "cannot read",
    ),
    "ros1-bag-corrupt-index": Case(
        lambda d, sh: ["info", _ros1_index_assertion(d)],
        "index.bag",
        "AssertionError raised without a message",
    ),
    "ros2-sqlite3-bag-cut": Case(
        lambda d, sh: ["info", _cut_ros2_folder(d, "sqlite3")], "ros2_sqlite3", "cannot read"
    ),
    "ros2-mcap-bag-cut-build-map": Case(
        lambda d, sh: ["build-map", _cut_ros2_folder(d, "mcap"), "-o", d / "out" / "m.ot"],
        "ros2_mcap",
        "cannot read",
    ),
    "ros2-bag-damaged-metadata": Case(
        lambda d, sh: (
            (d / "meta").mkdir(),
            (d / "meta" / "metadata.yaml").write_text("garbage: [\n"),
            (d / "meta" / "meta_0.mcap").write_bytes(b""),
            ["build-map", d / "meta", "-o", d / "out" / "m.ot"],
        )[-1],
        "metadata.yaml",
        "not valid YAML",
    ),
    "mcap-truncated-info": Case(lambda d, sh: ["info", _cut(_bag(d / "cut.mcap"), 0.5)], "cut.mcap", ""),
    "mcap-truncated-stats": Case(
        lambda d, sh: ["stats", _cut(_bag(d / "cut.mcap"), 0.6), "--no-plots", "-o", d / "out" / "s.npz"],
        "cut.mcap",
        "",
    ),
    "mcap-random-bytes-build-map": Case(
        lambda d, sh: ["build-map", _rand_mcap(d), "-o", d / "out" / "m.ot"], "random.mcap", ""
    ),
    "scanlog-truncated-build-map": Case(
        lambda d, sh: ["build-map", _cut(_scanlog(d / "log.mcap"), 0.7), "-o", d / "out" / "m.ot"],
        "log.mcap",
        "",
    ),
    "missing-topic": Case(
        lambda d, sh: [
            "ingest",
            _tf_bag(d / "run.mcap", tf=True),
            "--cloud-topic",
            "/nope",
            "-o",
            d / "out" / "log.mcap",
        ],
        "run.mcap",
        "/nope",
    ),
    "missing-transform": Case(
        lambda d, sh: ["ingest", _tf_bag(d / "notf.mcap", tf=False), "-o", d / "out" / "log.mcap"],
        "notf.mcap",
        "frame 'map' does not appear in /tf or /tf_static",
    ),
    "pointfield-count-0": Case(
        lambda d, sh: [
            "build-map",
            _pointfield_count_0(d / "c.mcap"),
            "--pose",
            "static",
            "-o",
            d / "out" / "m.ot",
        ],
        "c.mcap",
        "field 'z' has PointField count 0",
    ),
    # point clouds
    "pcd-count-0": Case(
        lambda d, sh: [
            "build-map",
            _pcd(d / "count0.pcd", "1 3\n4 6\n7 9\n", count="1 0 1"),
            "-o",
            d / "out" / "m.ot",
        ],
        "count0.pcd",
        "",
    ),
    "pcd-huge-coordinates-build-reference": Case(
        lambda d, sh: [
            "build-reference",
            _pcd(d / "huge.pcd", "1e30 -1e30 0\n2e30 5 1e30\n-3e38 3e38 1\n"),
            "-o",
            d / "out" / "ref.npz",
        ],
        "huge.pcd",
        "the reference spans [-3.0000000054977558e+38, -1.0000000150474662e+30, 0.0] .. [2.000000",
        warns="coordinates stored as float32",
    ),
    "pcd-nan-only-build-reference": Case(
        lambda d, sh: [
            "build-reference",
            _pcd(d / "nan.pcd", "nan nan nan\nnan nan nan\nnan nan nan\n"),
            "-o",
            d / "out" / "ref.npz",
        ],
        "nan.pcd",
        "",
    ),
    "pcd-nan-only-build-map": Case(
        lambda d, sh: [
            "build-map",
            _pcd(d / "nan.pcd", "nan nan nan\nnan nan nan\nnan nan nan\n"),
            "-o",
            d / "out" / "m.ot",
        ],
        "nan.pcd",
        "",
    ),
    "pcd-rows-fewer-than-points": Case(
        lambda d, sh: ["info", _pcd(d / "rows.pcd", "1 2 3\n", points=3)], "rows.pcd", "1 rows"
    ),
    "ply-lying-vertex-count-build-reference": Case(
        lambda d, sh: ["build-reference", _ply(d / "lie.ply"), "-o", d / "out" / "ref.npz"], "lie.ply", ""
    ),
    "ply-lying-vertex-count-info": Case(
        lambda d, sh: ["info", _ply(d / "lie.ply", ascii=True)], "lie.ply", ""
    ),
    "ptx-truncated": Case(
        lambda d, sh: ["build-reference", _ptx_truncated(d), "-o", d / "out" / "ref.npz"],
        "short.ptx",
        "file ends",
    ),
    "e57-garbage": Case(
        lambda d, sh: (
            (d / "junk.e57").write_bytes(b"ASTM-E57" + b"\x01" * 2000),
            ["build-reference", d / "junk.e57", "-o", d / "out" / "ref.npz"],
        )[-1],
        "junk.e57",
        "cannot open E57",
    ),
    # crafted models (only trusted types, hostile content)
    "skops-feature-1e9": Case(
        lambda d, sh: _predict(_tampered_model(sh, d, "feature", 10**9), d, sh),
        "tampered.skops",
        "splits on feature 1000000000",
    ),
    "skops-child-out-of-range": Case(
        lambda d, sh: _predict(_tampered_model(sh, d, "left_child", 10**6), d, sh),
        "tampered.skops",
        "has children (1000000, ",
    ),
    "skops-zip-bomb": Case(
        lambda d, sh: _predict(_bomb_model(sh, d), d, sh), "bomb.skops", "zip member 'schema.json' inflates"
    ),
    "skops-forest-a-string": Case(
        lambda d, sh: _predict(_string_forest_model(sh, d), d, sh), "string.skops", "forest is a str"
    ),
    "skops-random-bytes": Case(
        lambda d, sh: (
            (d / "junk.skops").write_bytes(np.random.default_rng(9).bytes(500)),
            _predict(d / "junk.skops", d, sh),
        )[-1],
        "junk.skops",
        "",
    ),
    # grids, stats, tables
    "eval-metrics-reference-elsewhere": Case(
        lambda d, sh: [
            "eval-metrics",
            "--map",
            _grid(d / "map.npz"),
            "--reference",
            _grid(d / "far.npz", origin=(1000.0, 1000.0, 0.0), kind="binary"),
            "--no-plots",
            "-o",
            d / "out",
        ],
        "far.npz",
        "",
    ),
    "grid-npz-bad-origin-key": Case(
        lambda d, sh: ["info", _npz_rewrite(_grid(d / "g.npz"), d / "okey.npz", origin_key=np.array([1, 2]))],
        "okey.npz",
        "'origin_key' must be 3 integer OctoMap keys",
    ),
    "grid-npz-zero-res-degrade-study": Case(
        lambda d, sh: [
            "degrade-study",
            "-r",
            _npz_rewrite(_grid(d / "g.npz", kind="binary"), d / "res0.npz", res=np.float64(0)),
            "--serial",
            "--no-plots",
            "-o",
            d / "out",
        ],
        "res0.npz",
        "grid resolution must be a positive finite length",
    ),
    "stats-npz-zero-cuboid": Case(
        lambda d, sh: ["info", _npz_rewrite(_stats(d / "s.npz"), d / "bad_stats.npz", cuboid=np.float64(0))],
        "bad_stats.npz",
        "'cuboid' must be a positive finite length",
    ),
    "csv-cut-mid-line-train-predictor": Case(
        lambda d, sh: (
            lambda sm: [
                "train-predictor",
                "--stats",
                sm[0],
                "--metrics",
                sm[1],
                "--no-plots",
                "-o",
                d / "out",
            ]
        )(_train_metrics(d, sh)),
        "cuboids.csv",
        "",
    ),
    "octomap-truncated-convert": Case(
        lambda d, sh: (lambda m: ["convert", _cut(m, 0.5), d / "out" / "m.npz"])(
            _run_build_map_in_process(d)
        ),
        "m.ot",
        "truncated",
    ),
    "octomap-not-a-tree": Case(
        lambda d, sh: ((d / "x.ot").write_text("hello\n"), ["info", d / "x.ot"])[-1],
        "x.ot",
        "not an OctoMap file",
    ),
    "graph-truncated-ingest": Case(
        lambda d, sh: ["ingest", _graph_cut(d), "-o", d / "out" / "log.mcap"], "cut.graph", "truncated"
    ),
    "world-json-a-list-explore": Case(
        lambda d, sh: [
            "explore",
            "--world",
            _world_with_list_json(d, sh),
            "--max-goals",
            "1",
            "-o",
            d / "out",
        ],
        "world.json",
        "world description",
    ),
    "transform-file-not-text": Case(
        lambda d, sh: (
            (d / "t.txt").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe"),
            [
                "build-reference",
                _pcd(d / "ok.pcd", "1 2 3\n4 5 6\n7 8 9\n"),
                "--transform",
                d / "t.txt",
                "-o",
                d / "out" / "ref.npz",
            ],
        )[-1],
        "t.txt",
        "",
    ),
    # absurd parameters
    "gen-world-size-1e7": Case(
        lambda d, sh: ["gen-world", "--size", "1e7", "-o", d / "out"], "--size", "at most"
    ),
    "explore-max-goals-0": Case(
        lambda d, sh: ["explore", "--world", sh.copy("world", d), "--max-goals", "0", "-o", d / "out"],
        "--max-goals",
        "positive integer",
    ),
    "explore-res-1e-9": Case(
        lambda d, sh: [
            "explore",
            "--world",
            sh.copy("world", d),
            "--res",
            "1e-9",
            "--max-goals",
            "1",
            "-o",
            d / "out",
        ],
        "--res",
        "too fine",
    ),
    "compare-policies-res-1e-9": Case(
        lambda d, sh: [
            "compare-policies",
            "--world",
            sh.copy("world", d),
            "--policies",
            "nobs",
            "--noise-levels",
            "0",
            "--runs",
            "1",
            "--res",
            "1e-9",
            "--max-goals",
            "1",
            "--serial",
            "-o",
            d / "out",
        ],
        "--res",
        "too fine",
    ),
    "train-predictor-1e8-trees": Case(
        lambda d, sh: [
            "train-predictor",
            "--stats",
            sh.copy("stats.npz", d),
            "--metrics",
            d,
            "--n-estimators",
            "100000000",
            "-o",
            d / "out",
        ],
        "--n-estimators",
        "at most 10,000 trees",
    ),
    "build-map-res-1e-7": Case(
        lambda d, sh: ["build-map", _scanlog(d / "log.mcap"), "--res", "1e-7", "-o", d / "out" / "m.ot"],
        "--res",
        "",
    ),
}


def _run_build_map_in_process(d: Path) -> Path:
    """A real small .ot written by the project's OctoMap writer."""
    from mapqual.core.base.grid import VoxelGrid, coord_to_key
    from mapqual.formats.octomap.tree_files import write_ot

    v = np.full((6, 6, 4), -0.4, np.float32)
    v[:, :, 0] = 2.0
    return write_ot(d / "m.ot", VoxelGrid(v, 0.1, coord_to_key(np.zeros(3), 0.1), "logodds"))


def _graph_cut(d: Path) -> Path:
    from mapqual.core.base.scan import Scan
    from mapqual.formats.octomap.graph import write_graph

    rng = np.random.default_rng(6)
    scans = [Scan(0, np.zeros(3), [0, 0, 0, 1], rng.uniform(-2, 2, (5, 3))) for _ in range(2)]
    f = write_graph(d / "cut.graph", scans)
    return _cut(Path(f), 100)


# ------------------------------------------------------------------------------------ the runner
def listing(folder: Path) -> set[str]:
    """Every path under ``folder``, hidden ones included."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@dataclass
class Result:
    args: list
    returncode: int
    stderr: str
    seconds: float
    before: set[str]
    after: set[str]


def _selected(request) -> list[str]:
    """The case ids this session runs (``-k`` and node ids select some)."""
    ids = []
    for item in request.session.items:
        callspec = getattr(item, "callspec", None)
        if item.module is request.module and callspec is not None and "case" in callspec.params:
            ids.append(callspec.params["case"])
    return ids or list(CASES)


@pytest.fixture(scope="module")
def results(request, tmp_path_factory) -> dict[str, Result]:
    """Every selected case made, then run ``PARALLEL`` at a time (each subprocess capped)."""
    shared = _build_shared(tmp_path_factory.mktemp("shared"))
    logs = tmp_path_factory.mktemp("logs")
    pending = []
    for name in _selected(request):
        d = tmp_path_factory.mktemp(name)
        args = [str(a) for a in CASES[name].make(d, shared)]
        pending.append((name, d, args, listing(d)))
    out: dict[str, Result] = {}
    running: list = []
    env = {**os.environ, "COLUMNS": "200"}
    while pending or running:
        while pending and len(running) < PARALLEL:
            name, d, args, before = pending.pop(0)
            err = open(logs / f"{name}.err", "w+")  # closed below
            proc = subprocess.Popen(
                [_mapqual(), "-q", *args],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=err,
                text=True,
                cwd=d,
                env=env,
                preexec_fn=_capped,
            )
            running.append((name, d, args, before, proc, err, time.monotonic()))
        time.sleep(0.02)
        for entry in list(running):
            name, d, args, before, proc, err, t0 = entry
            if proc.poll() is None and time.monotonic() - t0 < TIME_CAP:
                continue
            if proc.poll() is None:  # the time cap: a hang
                proc.kill()
            proc.wait()
            err.seek(0)
            out[name] = Result(args, proc.returncode, err.read(), time.monotonic() - t0, before, listing(d))
            err.close()
            running.remove(entry)
    if os.environ.get("CORPUS_DEBUG"):  # CORPUS_DEBUG=1 pytest -s: each case's time, exit code and line
        use = resource.getrusage(resource.RUSAGE_CHILDREN)
        print(f"children's CPU: {use.ru_utime + use.ru_stime:.1f} s")
        for name, r in out.items():
            print(f"{r.seconds:6.2f} s rc {r.returncode:4d} {name}: {r.stderr.strip()[-300:]}")
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input(results, case):
    c, r = CASES[case], results[case]
    where = f"mapqual -q {' '.join(r.args)}\n{r.stderr}"
    assert r.seconds < TIME_CAP, f"no answer within {TIME_CAP:.0f} s (a hang)\n{where}"
    assert "Traceback" not in r.stderr, where
    assert r.returncode == 1, f"exit code {r.returncode}\n{where}"
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    if c.warns is not None and len(lines) == 2 and lines[0].startswith(WARNING_PREFIX):
        assert c.warns in lines.pop(0), where
    assert len(lines) == 1 and lines[0].startswith(ERROR_PREFIX), where
    assert c.names in lines[0] and c.says in lines[0], where
    assert r.after == r.before, f"new: {sorted(r.after - r.before)}; gone: {sorted(r.before - r.after)}"
