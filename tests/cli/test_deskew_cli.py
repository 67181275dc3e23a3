"""Deskewing end to end: a simulated drive at 1.5 m/s and 0.5 rad/s whose lidar moves during
each sweep (``simulate --motion-during-sweep``), mapped with and without motion compensation.

References, both independent of the deskewing code: the world mesh (a deskewed point lies on
it, an uncorrected one up to a metre off) and the map of the same sweeps simulated without
motion during the sweep (the occupied voxels of the deskewed map match it, the uncorrected
map's do not). The comparison leaves out the ground layer: its occupancy is a contest of hits
and grazing rays that depends on where each ring happens to land (measured in
docs/real-data.md), not on the points' accuracy.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import error_line, run_cli

from mapqual.core.base.grid import KEY_OFFSET
from mapqual_cli import main as cli_main

RES = 0.4


def _main(args) -> None:
    try:
        cli_main.main(["-q", *[str(a) for a in args]])
    except SystemExit as exc:
        assert not exc.code, f"mapqual {args[0]} failed ({exc.code})"


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    d = tmp_path_factory.mktemp("deskew")
    world = d / "world"
    _main(
        ["gen-world", "--asset", "rect", "--count", "4", "--size", "30", "--distribution", "uniform"]
        + ["--seed", "1", "-o", world]
    )
    sensor = d / "dense.yaml"  # 64 beams, 256 columns: surfaces sampled densely at 0.4 m voxels
    sensor.write_text("preset: os1-64\ncolumns: 256\nname: dense-64\n")
    wps = d / "wps.txt"  # 2 m straight, a 90 deg turn in place, 1 m straight
    wps.write_text("-4 -4\n-2 -4\n-2 -3\n")
    bags = {}
    for name, extra in (("still", []), ("moving", ["--motion-during-sweep"])):
        bags[name] = d / f"{name}.mcap"
        _main(
            ["simulate", "--world", world, "--sensor", sensor, "--experiment", "waypoints", wps]
            + ["--speed", "1.5", "--yaw-rate", "0.5", "--no-range-noise", "-o", bags[name], *extra]
        )
    shift = d / "half_voxel_up.txt"  # the ground plane z = 0 mid-voxel, not on a voxel boundary
    shift.write_text(f"1 0 0 0\n0 1 0 0\n0 0 1 {RES / 2}\n0 0 0 1\n")
    return d, world, bags, shift


def _bag_messages(path, topic):
    from mapqual.formats.recordings.bags import Bag

    with Bag(path) as bag:
        return [m for _, _, m in bag.read([topic])]


def test_simulate_writes_ouster_t_and_the_poses_along_each_sweep(drive):
    _, _, bags, _ = drive
    cloud = _bag_messages(bags["moving"], "/points")[3]  # a custom sensor's topic
    rec = np.frombuffer(
        bytes(cloud.data),
        dtype=np.dtype({"names": ["t"], "formats": ["<u4"], "offsets": [20], "itemsize": cloud.point_step}),
    ).reshape(cloud.height, cloud.width)
    expected = np.rint(np.arange(256) * (100_000_000 / 256)).astype(
        np.uint32
    )  # column j fires at j/256 of 0.1 s
    assert (rec["t"] == expected[None, :]).all()
    stamp = cloud.header.stamp.sec * 10**9 + cloud.header.stamp.nanosec
    for name, n in (("moving", 11), ("still", 2)):
        tf = _bag_messages(bags[name], "/tf")[3].transforms
        stamps = [t.header.stamp.sec * 10**9 + t.header.stamp.nanosec for t in tf]
        assert len(tf) == n and stamps[0] == stamp and stamps[-1] == stamp + int(expected[-1])
        xs = [t.transform.translation.x for t in tf]
        assert (max(xs) - min(xs) > 0.1) == (name == "moving")  # 1.5 m/s x 0.1 s; the still sweep holds


def test_info_names_the_per_point_time(drive, capsys):
    code, out, err = run_cli(["info", "--json", drive[2]["moving"]], capsys)
    assert code == 0, err
    assert json.loads(out)["clouds"]["/points"]["point_time"] == "t (Ouster)"


def test_deskewed_points_lie_on_the_world_mesh(drive):
    import open3d as o3d

    from mapqual.formats.products.world_folder import load_world
    from mapqual.formats.sources.base import IngestOptions
    from mapqual.formats.sources.registry import open_scan_source

    _, world, bags, _ = drive
    mesh = load_world(world).mesh
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
        o3d.core.Tensor(np.asarray(mesh.triangles, np.uint32)),
    )
    dist = {}
    for mode in ("on", "off"):
        scans = [
            s
            for i, s in enumerate(open_scan_source(bags["moving"], IngestOptions(deskew=mode)))
            if i % 10 == 5
        ]
        dist[mode] = np.concatenate(
            [scene.compute_distance(o3d.core.Tensor(s.points)).numpy() for s in scans]
        )
    assert dist["on"].max() < 1e-3  # float32 points tens of metres away
    assert np.quantile(dist["off"], 0.99) > 0.1 and dist["off"].max() > 0.5


def _occupied(path) -> set:
    from mapqual.formats.products.maps import occupied_voxels

    keys = occupied_voxels(path)[0]
    return set(map(tuple, keys[keys[:, 2] != KEY_OFFSET].tolist()))  # above the ground layer [0, RES)


def test_deskewed_map_matches_the_map_taken_without_motion(drive, capsys):
    d, _, bags, shift = drive
    maps = {}
    for name, bag, deskew in (
        ("still", "still", "auto"),
        ("auto", "moving", "auto"),
        ("off", "moving", "off"),
    ):
        maps[name] = d / f"{name}.ot"
        args = ["build-map", bags[bag], "-o", maps[name], "--res", RES, "--transform", shift]
        code, out, err = run_cli([*args, "--deskew", deskew, "--json"], capsys)
        assert code == 0, err
        summary = json.loads(out)
        if name == "off":
            assert "sweeps_deskewed" not in summary
        else:  # the still sweeps hold their pose: nothing to correct; the moving ones all need it
            assert summary["scans_kept"] == 52 and summary["per_point_time"] == "t (Ouster)"
            assert summary["sweeps_deskewed"] == (0 if name == "still" else 52)
            # the largest correction: 0.05 rad turned in a sweep, times the range of the farthest
            # points (20 m --max-range cuts rays, not points: walls up to ~25 m away)
            corr = summary["deskew_max_correction_m"]
            assert corr == 0.0 if name == "still" else 0.95 < corr < 1.4, corr
    occ = {k: _occupied(p) for k, p in maps.items()}

    def iou(a, b):
        return len(a & b) / len(a | b)

    deskewed, uncorrected = iou(occ["auto"], occ["still"]), iou(occ["off"], occ["still"])
    assert deskewed >= 0.98 and uncorrected < 0.85, (deskewed, uncorrected)


def test_deskew_errors_name_the_option(drive, tmp_path, capsys):
    from mapqual.formats.recordings.bag_writer import BagWriter

    _, _, bags, _ = drive
    code, _, err = run_cli(
        ["build-map", bags["moving"], "-o", tmp_path / "m.ot", "--point-time", "when"], capsys
    )
    assert code == 1 and "--point-time when: the cloud has no field 'when'; its fields are" in error_line(err)
    code, _, err = run_cli(
        ["build-map", bags["moving"], "-o", tmp_path / "m.ot", "--point-time", "t:min"], capsys
    )
    assert code == 1 and "--point-time 't:min': unit 'min' must be one of s, ms, us, ns" in error_line(err)
    bag = tmp_path / "xyz.mcap"  # clouds without a per-point time
    with BagWriter(bag) as w:
        for k in range(2):
            w.write_cloud("/points", 10**9 + k * 10**8, np.array([[1, 2, 3], [4, 5, 6]], np.float32), "map")
    code, _, err = run_cli(["build-map", bag, "-o", tmp_path / "m.ot", "--deskew", "on"], capsys)
    line = error_line(err)
    assert (
        code == 1
        and "--deskew on, but the clouds on /points carry no per-point time (fields: x, y, z;" in line
    )
    assert "--point-time FIELD[:s|ms|us|ns], or use --deskew off" in line
    code, _, _ = run_cli(["build-map", bag, "-o", tmp_path / "m.ot"], capsys)  # auto: mapped as it is
    assert code == 0
