"""`mapqual explore`, `plan-nbv`, `compare-policies` end to end on a tiny world: files, readers,
resuming, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import error_line as _error_line
from cli_helpers import run_quiet as _run

from mapqual_cli import main as cli_main


def _read_bag(path: Path):
    from rosbags.highlevel import AnyReader

    msgs: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for conn, _stamp, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append((conn.msgtype, reader.deserialize(raw, conn.msgtype)))
    return msgs


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    return save_world(
        generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("nbvw") / "rects"
    )


@pytest.fixture(scope="module")
def run_dir(world_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("nbvrun") / "run"
    try:
        cli_main.main(
            [
                "-q",
                "explore",
                "--world",
                str(world_dir),
                "--policy",
                "nomega",
                "--max-goals",
                "2",
                "--discovered",
                "0.99",
                "--seed",
                "1",
                "--scans-per-stop",
                "2",
                "--bag",
                "-o",
                str(out),
            ]
        )
    except SystemExit as exc:
        assert exc.code == 0
    return out


def test_explore_writes_a_complete_run(run_dir):
    from mapqual.formats.octomap.tree_files import read_octree
    from mapqual.formats.products.grid_npz import load_grid_npz
    from mapqual.formats.products.stats_file import load_stats_npz, read_table
    from mapqual.formats.products.trajectory import read_tum

    names = {p.name for p in run_dir.iterdir()}
    assert {
        "map.ot",
        "map.npz",
        "stats.npz",
        "trajectory.tum",
        "trajectory_mapping.tum",
        "stops.txt",
        "steps.csv",
        "summary.json",
        "q_vs_discovered.png",
        "last_decision.png",
        "run.mcap",
    } <= names
    table, meta = read_table(run_dir / "steps.csv")
    assert len(table["stop"]) == 3 and "explore" in meta["provenance"]["command"]
    # Q per step (eq. 6.5, thesis bounds by default), its parts and the raw terms behind them
    assert {"Q", "Q_occ", "Q_empty", "Q_observed", "observed_fraction", "occ_min", "l1_max"} <= set(table)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert (
        summary["stop_reason"] == "max goals 2 reached" and summary["goals"] == 2 and summary["sweeps"] == 6
    )
    assert summary["provenance"]["parameters"]["explore"]["policy"] == "nomega"
    traj = read_tum(run_dir / "trajectory.tum")
    assert len(traj) == 6
    np.testing.assert_allclose(traj.positions[::2, 0], table["x"], atol=1e-6)
    # the OctoMap file and the dense grid hold the same voxels where both are defined
    ot, npz = read_octree(run_dir / "map.ot"), load_grid_npz(run_dir / "map.npz")
    lo = np.maximum(ot.origin_key, npz.origin_key)
    hi = np.minimum(ot.origin_key + ot.shape, npz.origin_key + npz.shape)
    a = ot.values[tuple(slice(int(s - o), int(e - o)) for s, e, o in zip(lo, hi, ot.origin_key))]
    b = npz.values[tuple(slice(int(s - o), int(e - o)) for s, e, o in zip(lo, hi, npz.origin_key))]
    np.testing.assert_array_equal(a, b)
    assert load_stats_npz(run_dir / "stats.npz").scans == 6
    msgs = _read_bag(run_dir / "run.mcap")
    assert len(msgs["/ouster/points"]) == 6 and msgs["/ouster/points"][0][0] == "sensor_msgs/msg/PointCloud2"
    assert len(msgs["/ground_truth/pose"]) == 6


def test_plan_nbv_outputs_and_stops_file_for_simulate(run_dir, world_dir, tmp_path, capsys):
    from mapqual.core.sim.experiments import read_stops
    from mapqual.formats.products.stats_file import read_table
    from mapqual.formats.products.world_folder import load_world

    table, _ = read_table(run_dir / "steps.csv")
    x, y = table["x"][-1], table["y"][-1]
    out = tmp_path / "plan"
    code, err = _run(
        [
            "plan-nbv",
            "--map",
            str(run_dir / "map.ot"),
            "--stats",
            str(run_dir / "stats.npz"),
            "--pose",
            str(x),
            str(y),
            "0",
            "--steps",
            "3",
            "--bbox",
            "-8",
            "-8",
            "0",
            "8",
            "8",
            "6",
            "-o",
            str(out),
        ],
        capsys,
    )
    assert code == 0, err
    assert "warning" not in err  # the map and stats of one run
    goals = json.loads((out / "goals.json").read_text())["goals"]
    assert [g["step"] for g in goals] == [0, 1, 2]
    assert all(abs(g["x"]) <= 7.0 and abs(g["y"]) <= 7.0 for g in goals)  # 1 m inside the box
    msgs = _read_bag(out / "goals.mcap")["/nbv/goal"]
    assert [m[0] for m in msgs] == ["geometry_msgs/msg/PoseStamped"] * 3
    np.testing.assert_allclose([m[1].pose.position.x for m in msgs], [g["x"] for g in goals])
    poses = read_stops(out / "stops.txt", load_world(world_dir))  # what simulate --experiment stops reads
    np.testing.assert_allclose([T[0, 3] for T in poses], [g["x"] for g in goals])
    cand, meta = read_table(out / "candidates_step0.csv")
    assert {"x", "y", "gain", "cost", "utility", "chosen"} <= set(cand) and cand["chosen"].sum() == 1
    assert meta["provenance"]["parameters"]["planner"]["policy"] == "nobs"
    assert (out / "nbv_step0.png").read_bytes()[:4] == b"\x89PNG"
    sim = tmp_path / "replay.mcap"
    code, err = _run(
        [
            "simulate",
            "--world",
            str(world_dir),
            "--experiment",
            "stops",
            str(out / "stops.txt"),
            "--no-range-noise",
            "-o",
            str(sim),
        ],
        capsys,
    )
    assert code == 0, err
    assert len(_read_bag(sim)["/ouster/points"]) == 3


@pytest.mark.parametrize(
    "args, message",
    [
        (["--policy", "bogus"], "--policy 'bogus'"),
        (["--policy", "quality"], "needs --model"),
        (["--alpha", "-1"], "--alpha must be"),
        (["--steps", "0"], "--steps must be a positive integer"),
        (["--ground-z", "nan"], "--ground-z must be a finite height in metres; got nan"),
        (
            ["--bbox", "500", "500", "0", "510", "510", "5"],
            "--bbox (x 500..510 y 500..510 m) does not overlap --map",
        ),
        (["--bbox", "2", "2", "0", "4", "4", "5"], "--pose 0 0: outside --bbox"),
    ],
)
def test_plan_nbv_bad_parameters_are_one_line(run_dir, tmp_path, capsys, args, message):
    out = tmp_path / "p"
    code, err = _run(
        [
            "plan-nbv",
            "--map",
            str(run_dir / "map.npz"),
            "--stats",
            str(run_dir / "stats.npz"),
            "--pose",
            "0",
            "0",
            "0",
            *args,
            "-o",
            str(out),
        ],
        capsys,
    )
    assert code == 1 and message in _error_line(err)
    assert not out.exists()


def test_plan_nbv_bad_files_are_one_line(run_dir, tmp_path, capsys):
    bad = tmp_path / "map.npz"
    bad.write_bytes(b"not a zip file")
    code, err = _run(
        [
            "plan-nbv",
            "--map",
            str(bad),
            "--stats",
            str(run_dir / "stats.npz"),
            "--pose",
            "0",
            "0",
            "0",
            "-o",
            str(tmp_path / "p"),
        ],
        capsys,
    )
    assert code == 1 and "corrupt or truncated grid file" in _error_line(err)
    txt = tmp_path / "map.txt"
    txt.write_text("x")
    code, err = _run(
        [
            "plan-nbv",
            "--map",
            str(txt),
            "--stats",
            str(run_dir / "stats.npz"),
            "--pose",
            "0",
            "0",
            "0",
            "-o",
            str(tmp_path / "p"),
        ],
        capsys,
    )
    assert code == 1 and "unknown map format" in _error_line(err)
    code, err = _run(
        [
            "plan-nbv",
            "--map",
            str(run_dir / "map.npz"),
            "--stats",
            str(run_dir / "stats.npz"),
            "--pose",
            "50",
            "0",
            "0",
            "-o",
            str(tmp_path / "p"),
        ],
        capsys,
    )
    assert code == 1 and "outside the ground grid" in _error_line(err)
    # statistics of another frame (moved 500 m): refused, not planned on
    from mapqual.formats.products.stats_file import load_stats_npz, save_stats_npz

    st = load_stats_npz(run_dir / "stats.npz")
    st.origin_cell = st.origin_cell + np.array([500, 0, 0])
    save_stats_npz(st, tmp_path / "far_stats.npz")
    code, err = _run(
        [
            "plan-nbv",
            "--map",
            str(run_dir / "map.npz"),
            "--stats",
            str(tmp_path / "far_stats.npz"),
            "--pose",
            "0",
            "0",
            "0",
            "-o",
            str(tmp_path / "p"),
        ],
        capsys,
    )
    assert code == 1 and "does not overlap --map" in _error_line(err) and not (tmp_path / "p").exists()


def test_explore_bad_start_is_one_line(world_dir, tmp_path, capsys):
    code, err = _run(
        ["explore", "--world", str(world_dir), "--start", "4.6", "-0.6", "0", "-o", str(tmp_path / "r")],
        capsys,
    )
    assert code == 1 and "is not free" in _error_line(err)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--cuboid", "0"], "--cuboid must be a positive finite number; got 0.0"),
        (["--cuboid", "nan"], "--cuboid must be a positive finite number; got nan"),
        (["--step-cost", "-1"], "--step-cost must be a positive number; got -1.0"),
        (["--step-cost", "nan"], "--step-cost must be a positive number; got nan"),
    ],
)
def test_explore_checks_its_parameters_as_compare_policies_does(world_dir, tmp_path, capsys, args, message):
    code, err = _run(
        ["explore", "--world", str(world_dir), *args, "--max-goals", "1", "-o", str(tmp_path / "r")], capsys
    )
    assert code == 1 and message in _error_line(err)
    assert not (tmp_path / "r").exists()


def test_summaries_are_standard_json(tmp_path):
    from mapqual.formats.files.atomic import write_json

    write_json(
        tmp_path / "s.json",
        {"mean_decision_seconds": float("nan"), "a": np.array([1.0, np.inf]), "n": np.int64(3)},
    )
    text = (tmp_path / "s.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"mean_decision_seconds": None, "a": [1.0, None], "n": 3}


def test_compare_policies_small_study_resumes(world_dir, tmp_path, capsys):
    import shutil

    world = shutil.copytree(world_dir, tmp_path / "rects")  # spoiled below
    out = tmp_path / "study"
    args = [
        "compare-policies",
        "--world",
        str(world),
        "--policies",
        "nobs,closest-frontier",
        "--noise-levels",
        "0",
        "--runs",
        "1",
        "--alpha-sweep",
        "0,1",
        "--alpha",
        "1",
        "--max-goals",
        "2",
        "--discovered",
        "0.99",
        "--serial",
        "-o",
        str(out),
    ]
    code, err = _run(args, capsys)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 3 and summary["computed"] == 3  # nobs at alpha 0 and 1, closest-frontier once
    assert summary["best_alpha"] in (0.0, 1.0) and set(summary["mean_auc_per_alpha"]) <= {"0", "1"}
    for name in (
        "runs.csv",
        "curves.csv",
        "policy_table.csv",
        "alpha_sweep.csv",
        "q_vs_discovered.png",
        "alpha_sweep.png",
    ):
        assert (out / name).exists(), name
    mesh = world / "world.ply"
    mesh.write_bytes(mesh.read_bytes()[:200])  # truncated: only a run that still has to explore reads it
    code, err = _run(args, capsys)
    assert code == 0, err
    assert json.loads((out / "summary.json").read_text())["reused"] == 3
    saved = sorted((out / "tasks").glob("*.npz"))
    saved[0].unlink()
    code, err = _run(args, capsys)
    assert code == 1 and "world.ply" in _error_line(err), err
    assert sorted((out / "tasks").glob("*.npz")) == saved[1:]  # the saved runs are kept
    code, err = _run([*args[:-2], "--runs", "2", "-o", str(out)], capsys)
    assert code == 1 and "different parameters" in _error_line(err)


def test_plan_nbv_names_a_map_and_stats_of_different_runs(run_dir, tmp_path, capsys):
    from mapqual.formats.products.grid_npz import load_grid_npz, save_grid_npz

    g = load_grid_npz(run_dir / "map.npz")
    g.metadata["provenance"] = {
        **(g.metadata.get("provenance") or {}),
        "source": str(tmp_path / "other_run.mcap"),
    }
    save_grid_npz(g, tmp_path / "other_map.npz")
    from mapqual.formats.products.stats_file import load_stats_npz

    table = load_stats_npz(run_dir / "stats.npz")
    x, y = (float(v) for v in table.min_corner(table.origin_cell + np.array(table.shape) // 2)[:2])
    code, err = _run(
        [
            "plan-nbv",
            "--map",
            str(tmp_path / "other_map.npz"),
            "--stats",
            str(run_dir / "stats.npz"),
            "--pose",
            str(x),
            str(y),
            "0",
            "-o",
            str(tmp_path / "plan"),
        ],
        capsys,
    )
    assert "other_run.mcap" in err and "the same run?" in err


def _grouped_model(path: Path) -> Path:
    """A model file with groups RECT and TREES, trained by the project's trainer (tiny forests)."""
    from mapqual.core.stats.predictor import train_quality_models
    from mapqual.formats.products.predictor_file import save_predictor

    rng = np.random.default_rng(0)
    n = 120
    d = {
        "set": np.where(np.arange(n) % 2 == 0, "occ", "empty"),
        "quality": rng.uniform(0, 1, n),
        "n_obs": rng.integers(1, 60, n).astype(float),
        "r_min": rng.uniform(0.5, 20, n),
        "n_omega": rng.integers(1, 33, n).astype(float),
        "sigma_theta": rng.uniform(0, 0.6, n),
        "z": np.zeros(n),
        "world": np.array(["RECT", "TREES"])[np.arange(n) // 2 % 2],  # both sets in both groups
    }
    models, _ = train_quality_models(d, seed=0, group_by="world", n_estimators=5, n_repeats=1)
    assert set(models) == {"RECT", "TREES"}
    return save_predictor(models, path, {})


def test_compare_policies_and_explore_pass_the_model_group(world_dir, tmp_path, capsys):
    model = _grouped_model(tmp_path / "model.skops")
    out = tmp_path / "study"
    args = [
        "compare-policies",
        "--world",
        str(world_dir),
        "--policies",
        "quality",
        "--noise-levels",
        "0",
        "--runs",
        "1",
        "--max-goals",
        "1",
        "--discovered",
        "0.99",
        "--scans-per-stop",
        "1",
        "--model",
        str(model),
        "--serial",
        "-o",
        str(out),
    ]
    code, err = _run(args, capsys)
    line = _error_line(err)
    assert code == 1 and line.endswith(
        "the model has groups ['RECT', 'TREES']; choose one with --model-group"
    )
    assert not out.exists()  # checked up front: no study folder
    code, err = _run([*args[:-2], "--model-group", "WOODS", "-o", str(out)], capsys)
    assert code == 1 and "no group 'WOODS' in the model for --model-group" in _error_line(err)
    code, err = _run([*args[:-2], "--model-group", "TREES", "-o", str(out)], capsys)
    assert code == 0, err
    assert json.loads((out / "summary.json").read_text())["runs"] == 1
    study = json.loads((out / "study.json").read_text())
    assert study["parameters"]["explore"]["model_group"] == "TREES"
    run = tmp_path / "run"
    explore = ["explore", "--world", str(world_dir), "--policy", "quality", "--model", str(model)]
    code, err = _run([*explore, "-o", str(run)], capsys)
    assert code == 1 and _error_line(err).endswith("choose one with --model-group") and not run.exists()
