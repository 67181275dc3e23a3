"""CLI: mapqual stats / test-indicators / train-predictor / predict-quality on data built here."""

import json
import math

import numpy as np
import pytest
from cli_helpers import run_quiet
from click.testing import CliRunner
from scipy.stats import mannwhitneyu

from mapqual.core.base.scan import Scan
from mapqual.core.quality.cuboids import cuboid_flat_id
from mapqual.core.stats.grid import StatsGrid
from mapqual.formats.products.stats_file import load_stats_npz, read_table, save_stats_npz
from mapqual.formats.products.study_table import read_table_csv, write_table_csv
from mapqual.formats.recordings.scanlog import write_scanlog
from mapqual_cli.main import cli, main

Q = [0.0, 0.0, 0.0, 1.0]


def run(args):
    r = CliRunner().invoke(cli, ["-q", *args], catch_exceptions=False)
    return r


def run_main(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(["-q", *args])
    return e.value.code, capsys.readouterr().err


def test_stats_command_two_viewpoints(tmp_path):
    target = np.array([[0.5, 0.5, 0.5]], np.float32)
    scans = [Scan(10**9, [10.5, 0.5, 0.5], Q, target), Scan(2 * 10**9, [0.5, 10.5, 0.5], Q, target)]
    log = write_scanlog(tmp_path / "log.mcap", scans)
    out = tmp_path / "res" / "stats.npz"
    r = run(["stats", str(log), "-o", str(out), "--sectors", "32"])
    assert r.exit_code == 0, r.output
    g = load_stats_npz(out)
    assert g.scans == 2 and g.metadata["provenance"]["parameters"]["sectors"] == 32
    cols, meta = read_table(out.with_suffix(".csv"))
    assert meta["provenance"]["producer"] == "mapqual" and meta["cuboid"] == 1.0
    row = int(np.flatnonzero((cols["ix"] == 0) & (cols["iy"] == 0) & (cols["iz"] == 0))[0])
    assert cols["n_obs"][row] == 2 and cols["n_omega"][row] == 2 and cols["n_hits"][row] == 2
    assert cols["sigma_theta"][row] == pytest.approx(1 - math.sqrt(2) / 2)
    assert cols["r_min"][row] == pytest.approx(10.0)
    # cells on the ray from (10.5, 0.5, 0.5) only: one observation, one sector
    row = int(np.flatnonzero((cols["ix"] == 5) & (cols["iy"] == 0))[0])
    assert cols["n_obs"][row] == 1 and cols["r_min"][row] == pytest.approx(5.0)
    for name in ("n_obs", "r_min", "n_omega", "sigma_theta"):
        assert (out.parent / f"stats.{name}.png").stat().st_size > 1000
    if out.with_suffix(".parquet").exists():
        pq, _ = read_table(out.with_suffix(".parquet"))
        np.testing.assert_array_equal(pq["n_obs"], cols["n_obs"])


def test_stats_command_errors(tmp_path, capsys):
    log = write_scanlog(tmp_path / "log.mcap", [Scan(10**9, [0, 0, 0], Q, np.ones((3, 3), np.float32))])
    code, err = run_main(["stats", str(log), "-o", str(tmp_path / "s.csv")], capsys)
    assert code == 1 and "*.npz" in err
    code, err = run_main(["stats", str(log), "-o", str(tmp_path / "s.npz"), "--sectors", "100"], capsys)
    assert code == 1 and "--sectors" in err and not (tmp_path / "s.npz").exists()
    (tmp_path / "k.npz").write_bytes(b"KEEP")
    (tmp_path / "k.csv").mkdir()  # where the side table goes: refused before anything is replaced
    code, err = run_main(["stats", str(log), "-o", str(tmp_path / "k.npz")], capsys)
    assert code == 1 and "k.csv is a folder" in err and (tmp_path / "k.npz").read_bytes() == b"KEEP"
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 10)
    code, err = run_main(["stats", str(bad), "-o", str(tmp_path / "s.npz")], capsys)
    assert code == 1 and "bad.mcap" in err and not (tmp_path / "s.npz").exists()
    code, err = run_main(
        [
            "stats",
            str(log),
            "-o",
            str(tmp_path / "s.npz"),
            "--extent",
            "100",
            "100",
            "100",
            "101",
            "101",
            "101",
        ],
        capsys,
    )
    assert code == 1 and "no cell inside --extent" in err and not (tmp_path / "s.npz").exists()


# -- experiments: synthetic stats grids and metrics tables -----------------------------------


def _experiment(tmp_path, name, rng, strength=1.0, nx=14, ny=14, nz=3):
    """A stats grid and a cuboids.csv whose quality depends on n_obs (and r_min)."""
    shape = (nx, ny, nz)
    n_obs = rng.integers(1, 40, shape)
    r_min = rng.uniform(0.5, 15, shape)
    mask = rng.integers(0, 2**32, shape, dtype=np.uint64)
    sum_u = rng.normal(0, 1, shape + (3,))
    sum_u *= (n_obs * rng.uniform(0.3, 1.0, shape) / np.linalg.norm(sum_u, axis=-1))[..., None]
    g = StatsGrid.from_arrays(
        1.0, (-7, -7, 0), n_obs, r_min, r_min * n_obs * 1.5, r_min * 2, sum_u, mask, np.zeros(shape, np.int32)
    )
    stats_path = save_stats_npz(g, tmp_path / f"{name}.npz", {"producer": "test"})
    cells = np.argwhere(np.ones(shape, bool)) + g.origin_cell
    k = cells.shape[0]
    is_occ = rng.uniform(size=k) < 0.35
    no = n_obs.reshape(-1).astype(float)
    rm = r_min.reshape(-1)
    ahd = np.clip(0.6 - strength * 0.01 * no + 0.01 * rm + rng.normal(0, 0.05, k), 0, None)
    l1 = np.clip(300 - strength * 5 * no + 5 * rm + rng.normal(0, 10, k), 0, None)
    observed = rng.uniform(size=k) > 0.1
    table = {
        "cuboid_id": cuboid_flat_id(cells),
        "ix": cells[:, 0],
        "iy": cells[:, 1],
        "iz": cells[:, 2],
        "x": cells[:, 0] * 1.0,
        "y": cells[:, 1] * 1.0,
        "z": cells[:, 2] * 1.0,
        "set": np.where(is_occ, "occ", "empty"),
        "observed": observed,
        "n_gt": np.where(is_occ, 5, 0),
        "n_rec": np.where(is_occ, 4, 0),
        "ahd@0.8": np.where(is_occ, ahd, np.nan),
        "l1": l1,
    }
    res = tmp_path / f"{name}_metrics"
    res.mkdir()
    write_table_csv(table, res / "cuboids.csv", {"producer": "test", "parameters": {"cuboid": 1.0}})
    return stats_path, res, table, g


def test_test_indicators_matches_scipy(tmp_path, rng):
    exps = [_experiment(tmp_path, f"e{i}", rng, strength=1.0 if i < 2 else -1.0) for i in range(3)]
    args = ["test-indicators", "-o", str(tmp_path / "ind")]
    for s, m, _, _ in exps:
        args += ["--stats", str(s), "--metrics", str(m)]
    r = run(args)
    assert r.exit_code == 0, r.output
    tests, meta = read_table_csv(tmp_path / "ind" / "tests.csv")
    assert meta["producer"] == "mapqual" and meta["parameters"]["alpha"] == 0.05
    # independent: join by hand for experiment e0, U_occ, n_obs
    s, m, table, g = exps[0]
    sel = table["observed"] & (table["set"] == "occ")
    loc = np.column_stack([table["ix"], table["iy"], table["iz"]])[sel] - g.origin_cell
    n_obs = g.n_obs[tuple(loc.T)].astype(float)
    q = table["ahd@0.8"][sel]
    thr = np.median(n_obs)
    ref = mannwhitneyu(q[n_obs >= thr], q[n_obs < thr], alternative="less")
    i = [
        j
        for j, (e, st, se) in enumerate(zip(tests["experiment"], tests["statistic"], tests["set"]))
        if e == "e0" and st == "n_obs" and se == "occ"
    ][0]
    assert float(tests["p_value"][i]) == pytest.approx(ref.pvalue, rel=1e-9)
    assert float(tests["u_statistic"][i]) == pytest.approx(ref.statistic)
    md = (tmp_path / "ind" / "ratios.md").read_text()
    assert "| n_obs | 0.67 (2/3)" in md  # two of three experiments carry the expected trend
    last = md.strip().splitlines()[-1]
    assert (
        last.startswith("<!-- mapqual: ")
        and json.loads(last[len("<!-- mapqual: ") : -len(" -->")])["producer"] == "mapqual"
    )
    for f in (
        "quality_vs_statistic.png",
        "quality_by_height.png",
        "report.json",
        "dataset.csv",
        "ratios.csv",
    ):
        assert (tmp_path / "ind" / f).exists()
    # the same experiments from a --pairs file give the same tests
    (tmp_path / "pairs.txt").write_text(
        "# stats metrics world\n" + "".join(f"{s.name} {m.name} W\n" for s, m, _, _ in exps)
    )
    r = run(
        [
            "test-indicators",
            "--pairs",
            str(tmp_path / "pairs.txt"),
            "-o",
            str(tmp_path / "ind2"),
            "--no-plots",
        ]
    )
    assert r.exit_code == 0, r.output
    tests2, _ = read_table_csv(tmp_path / "ind2" / "tests.csv")
    assert tests2["p_value"] == tests["p_value"] and tests2["experiment"] == tests["experiment"]


def test_train_and_predict(tmp_path, rng, capsys):
    exps = [_experiment(tmp_path, f"w{i}", rng, nx=16, ny=16) for i in range(2)]
    model = tmp_path / "model"
    args = ["train-predictor", "-o", str(model), "--n-estimators", "20", "--repeats", "2", "--seed", "3"]
    for (s, m, _, _), w in zip(exps, ("RECT", "TREES")):
        args += ["--stats", str(s), "--metrics", str(m), "--world", w]
    r = run(args + ["--group-by", "world"])
    assert r.exit_code == 0, r.output
    rep = json.loads((model / "report.json").read_text())
    assert {(x["group"], x["set"]) for x in rep["reports"]} == {
        ("RECT", "occ"),
        ("RECT", "empty"),
        ("TREES", "occ"),
        ("TREES", "empty"),
    }
    for x in rep["reports"]:
        assert x["r2_train"] > 0.5 and sum(map(sum, x["confusion"])) == x["n_test"]
    for f in (
        "model.skops",
        "r2.csv",
        "importance.csv",
        "spearman.csv",
        "confusion.csv",
        "r2.png",
        "importance.png",
        "spearman.png",
        "confusion.png",
    ):
        assert (model / f).stat().st_size > 0, f
    # the grouped splits: hold out a whole experiment, or whole 1 m blocks
    from cli_helpers import run_cli

    code, _, err = run_cli(
        args + ["-o", str(tmp_path / "m_exp"), "--split", "experiment", "--no-plots"], capsys
    )
    assert code == 0, err
    assert (
        "--split experiment: occ (all) holds out" in err and "--test-size asks 10%" in err
    )  # 1 of 2 experiments
    rep_e = json.loads((tmp_path / "m_exp" / "report.json").read_text())
    assert rep_e["provenance"]["parameters"]["split"] == "experiment"
    kept = rep_e["provenance"]["experiments"]
    for x in rep_e["reports"]:  # one of the two experiments is the test part, the other the training part
        sizes = sorted(int(e[f"kept_{x['set']}"]) for e in kept)
        assert sorted([x["n_train"], x["n_test"]]) == sizes
    r = run(args + ["-o", str(tmp_path / "m_blk"), "--split", "block", "--block-size", "1", "--no-plots"])
    assert r.exit_code == 0, r.output
    # with --group-by world every group holds one experiment: nothing to hold out
    code, err = run_main(
        args + ["-o", str(tmp_path / "m_bad"), "--split", "experiment", "--group-by", "world"], capsys
    )
    assert code == 1 and "at least 2 groups" in err and not (tmp_path / "m_bad").exists()
    # a grouped grid search needs two groups in the training part (two experiments: one trains)
    code, err = run_main(
        args + ["-o", str(tmp_path / "m_bad"), "--split", "experiment", "--grid-search"], capsys
    )
    assert code == 1 and "grid search needs at least 2 groups in the training part" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "m_bad").exists()
    # predict on the first experiment's stats with the RECT models
    out = tmp_path / "pred"
    code, err = run_main(
        [
            "predict-quality",
            "--model",
            str(model),
            "--stats",
            str(exps[0][0]),
            "-o",
            str(out),
            "--group",
            "nope",
        ],
        capsys,
    )
    assert code == 1 and "no group 'nope'" in err and not out.exists()
    code, err = run_main(
        ["predict-quality", "--model", str(model), "--stats", str(exps[0][0]), "-o", str(out)], capsys
    )
    assert code == 1 and "choose one with --group" in err and not out.exists()
    r = run(
        [
            "predict-quality",
            "--model",
            str(model),
            "--stats",
            str(exps[0][0]),
            "-o",
            str(out),
            "--group",
            "RECT",
        ]
    )
    assert r.exit_code == 0, r.output
    pred, _ = read_table(out / "predicted.csv")
    from mapqual.formats.products.predictor_file import load_predictor

    b = load_predictor(model / "model.skops")
    g = exps[0][3]
    loc = np.column_stack([pred["ix"], pred["iy"], pred["iz"]]).astype(int) - g.origin_cell
    X = np.column_stack([g.statistic(f)[tuple(loc.T)] for f in b.features])
    np.testing.assert_allclose(pred["predicted_ahd"], b.predictor("RECT", "occ").predict(X), rtol=1e-12)
    np.testing.assert_allclose(pred["predicted_l1"], b.predictor("RECT", "empty").predict(X), rtol=1e-12)
    assert (out / "predicted_ahd.png").exists() and (out / "predicted_l1.png").exists()
    # with a map: a cell holding an occupied voxel takes the U_occ prediction
    from mapqual.core.base.grid import VoxelGrid, coord_to_key
    from mapqual.formats.products.grid_npz import save_grid_npz

    vals = np.zeros((20, 20, 10), np.float32)  # 2 m x 2 m x 1 m block from (0, 0, 0), all free
    vals[15, 5, 3] = 0.9  # one occupied voxel in cell (1, 0, 0)
    save_grid_npz(VoxelGrid(vals, 0.1, coord_to_key(np.zeros(3), 0.1), "probability"), tmp_path / "map.npz")
    out2 = tmp_path / "pred2"
    r = run(
        [
            "predict-quality",
            "--model",
            str(model),
            "--stats",
            str(exps[0][0]),
            "-o",
            str(out2),
            "--group",
            "RECT",
            "--map",
            str(tmp_path / "map.npz"),
            "--no-plots",
        ]
    )
    assert r.exit_code == 0, r.output
    p2, _ = read_table(out2 / "predicted.csv")
    is_occ = (p2["ix"] == 1) & (p2["iy"] == 0) & (p2["iz"] == 0)
    assert p2["map_set"][is_occ].tolist() == ["occ"] and set(p2["map_set"][~is_occ].tolist()) == {"empty"}
    np.testing.assert_array_equal(
        p2["predicted_quality"], np.where(is_occ, p2["predicted_ahd"], p2["predicted_l1"])
    )
    save_grid_npz(
        VoxelGrid(vals, 0.1, coord_to_key(np.array([500.0, 0, 0]), 0.1), "probability"), tmp_path / "far.npz"
    )
    code, err = run_main(
        [
            "predict-quality",
            "--model",
            str(model),
            "--stats",
            str(exps[0][0]),
            "-o",
            str(tmp_path / "p3"),
            "--group",
            "RECT",
            "--map",
            str(tmp_path / "far.npz"),
            "--no-plots",
        ],
        capsys,
    )
    assert (
        code == 1
        and "far.npz: the map" in err
        and "does not overlap" in err
        and not (tmp_path / "p3").exists()
    )


def test_experiment_errors(tmp_path, rng, capsys):
    s, m, _, _ = _experiment(tmp_path, "e", rng)
    code, err = run_main(
        [
            "test-indicators",
            "-o",
            str(tmp_path / "o"),
            "--stats",
            str(s),
            "--stats",
            str(s),
            "--metrics",
            str(m),
        ],
        capsys,
    )
    assert code == 1 and "--metrics" in err
    code, err = run_main(
        ["test-indicators", "-o", str(tmp_path / "o"), "--stats", str(s), "--metrics", str(tmp_path)], capsys
    )
    assert code == 1 and "not an eval-metrics result folder" in err
    code, err = run_main(
        [
            "train-predictor",
            "-o",
            str(tmp_path / "o"),
            "--stats",
            str(s),
            "--metrics",
            str(m),
            "--occ-metric",
            "cov@0.8@0.05",
        ],
        capsys,
    )
    assert code == 1 and "no metric column 'cov@0.8@0.05'" in err
    (tmp_path / "bad_pairs.txt").write_text(f"{s} {m}\n{s}\n")
    code, err = run_main(
        ["test-indicators", "-o", str(tmp_path / "o"), "--pairs", str(tmp_path / "bad_pairs.txt")], capsys
    )
    assert code == 1 and "bad_pairs.txt:2" in err
    (tmp_path / "pairs.bin").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    code, err = run_main(
        ["test-indicators", "-o", str(tmp_path / "o"), "--pairs", str(tmp_path / "pairs.bin")], capsys
    )
    assert code == 1 and "pairs.bin: not a UTF-8 text file" in err
    code, err = run_main(
        ["predict-quality", "--model", str(s), "--stats", str(s), "-o", str(tmp_path / "p")], capsys
    )
    assert code == 1 and "e.npz" in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "p").exists()
    for opt, val in (
        ("--n-estimators", "0"),
        ("--max-depth", "0"),
        ("--min-samples-split", "1"),
        ("--repeats", "0"),
    ):
        r = CliRunner().invoke(
            cli,
            ["train-predictor", "-o", str(tmp_path / "o"), "--stats", str(s), "--metrics", str(m), opt, val],
        )
        assert r.exit_code == 2 and opt in r.output, (opt, r.output)
    code, err = run_main(
        ["train-predictor", "-o", str(tmp_path / "o"), "--stats", str(s), "--metrics", str(m), "--jobs", "0"],
        capsys,
    )
    assert code == 1 and "--jobs 0" in err
    assert not (tmp_path / "o").exists()


def test_train_predictor_shows_user_warnings_as_lines_and_keeps_the_others(
    tmp_path, rng, capsys, monkeypatch
):
    import warnings

    from mapqual.core.stats import predictor

    s, m, _, _ = _experiment(tmp_path, "e", rng, nx=16, ny=16)
    real = predictor.train_quality_models

    def noisy(*a, **k):
        warnings.warn("a set with few cuboids", UserWarning, stacklevel=2)
        warnings.warn("overflow in a feature", RuntimeWarning, stacklevel=2)
        return real(*a, **k)

    monkeypatch.setattr(predictor, "train_quality_models", noisy)
    with pytest.warns(RuntimeWarning, match="overflow in a feature"):  # passed on, not swallowed
        code, err = run_quiet(
            [
                "train-predictor",
                "-o",
                str(tmp_path / "o"),
                "--stats",
                str(s),
                "--metrics",
                str(m),
                "--n-estimators",
                "10",
                "--repeats",
                "1",
                "--no-plots",
            ],
            capsys,
        )
    assert code == 0, err
    assert "mapqual: warning: a set with few cuboids" in err


def test_experiments_that_do_not_match_are_refused(tmp_path, rng, capsys):
    from mapqual.formats.products.experiments import load_experiments

    s, m, table, g = _experiment(tmp_path, "a", rng)
    # metrics tiled from another height than the statistics' cells
    shifted = tmp_path / "shifted_metrics"
    shifted.mkdir()
    write_table_csv(
        table, shifted / "cuboids.csv", {"producer": "test", "parameters": {"cuboid": 1.0, "z_offset": 0.5}}
    )
    code, err = run_main(
        ["test-indicators", "-o", str(tmp_path / "o"), "--stats", str(s), "--metrics", str(shifted)], capsys
    )
    assert code == 1 and "use the same --z-offset for stats and eval-metrics" in err
    # a score is not a quality error
    scored = tmp_path / "scored_metrics"
    scored.mkdir()
    write_table_csv(
        {**table, "kap@0.8": np.where(table["set"] == "occ", 0.5, np.nan)},
        scored / "cuboids.csv",
        {"producer": "test", "parameters": {"cuboid": 1.0}},
    )
    code, err = run_main(
        [
            "train-predictor",
            "-o",
            str(tmp_path / "o"),
            "--stats",
            str(s),
            "--metrics",
            str(scored),
            "--occ-metric",
            "kap@0.8",
        ],
        capsys,
    )
    assert code == 1 and "--occ-metric kap@0.8: a score (higher is better)" in err
    # experiments whose stats files share a name stay apart
    paths = []
    for d in ("x/r2", "y/r2", "z/r2"):
        (tmp_path / d).mkdir(parents=True)
        paths.append(save_stats_npz(g, tmp_path / d / "stats.npz", {"producer": "test"}))
    _, info = load_experiments([str(p) for p in paths], [str(m)] * 3, None, (), "ahd@0.8", "l1")
    assert [i["experiment"] for i in info] == ["stats", "r2/stats", "r2/stats#2"]
    # statistics made with other settings than the model's, or than each other
    model = tmp_path / "model"
    r = run(
        [
            "train-predictor",
            "-o",
            str(model),
            "--stats",
            str(s),
            "--metrics",
            str(m),
            "--n-estimators",
            "5",
            "--repeats",
            "1",
            "--no-plots",
        ]
    )
    assert r.exit_code == 0, r.output
    other = StatsGrid.from_arrays(
        1.0,
        tuple(g.origin_cell),
        g.statistic("n_obs"),
        g.statistic("r_min"),
        g.acc[..., 2],
        g.statistic("r_max"),
        g.acc[..., 4:7],
        g.sector_mask,
        g.acc[..., 3],
        sectors=16,
    )
    s16 = save_stats_npz(other, tmp_path / "s16.npz", {"producer": "test"})
    code, err = run_main(
        ["predict-quality", "--model", str(model), "--stats", str(s16), "-o", str(tmp_path / "p")], capsys
    )
    assert (
        code == 1
        and "different viewpoint-statistics settings (sectors 32 vs 16)" in err
        and not (tmp_path / "p").exists()
    )
    code, err = run_main(
        [
            "test-indicators",
            "-o",
            str(tmp_path / "o"),
            "--stats",
            str(s),
            "--metrics",
            str(m),
            "--stats",
            str(s16),
            "--metrics",
            str(m),
        ],
        capsys,
    )
    assert code == 1 and "sectors 32 vs 16" in err and not (tmp_path / "o").exists()


def test_damaged_stats_files_are_refused(tmp_path, rng, capsys):
    from mapqual.core.base.errors import FormatError
    from mapqual.formats.products.stats_file import check_stat_columns, load_stats_npz

    s, m, _, g = _experiment(tmp_path, "d", rng)
    with np.load(s) as z:
        arrays = {k: z[k] for k in z.files}
    bad = dict(arrays, n_obs=arrays["n_obs"].copy())
    bad["n_obs"].flat[0] = -3
    np.savez(tmp_path / "neg.npz", **bad)
    with pytest.raises(
        FormatError, match=r"neg\.npz: impossible statistics \(n_obs must hold whole numbers >= 0"
    ):
        load_stats_npz(tmp_path / "neg.npz")
    cols = g.to_table()
    cols["sigma_theta"] = cols["sigma_theta"].copy()
    cols["sigma_theta"][4] = np.nan
    with pytest.raises(
        FormatError, match=r"t\.csv: 1 value\(s\) of 'sigma_theta' missing .* \(first row 5: nan\)"
    ):
        check_stat_columns(tmp_path / "t.csv", cols)
    cols["sigma_theta"][4] = 7.5
    with pytest.raises(FormatError, match=r"not \[0, 1\] \(first row 5: 7.5\)"):
        check_stat_columns(tmp_path / "t.csv", cols)
    # through the command: a table with a missing value names the file
    table = tmp_path / "stats_table.csv"
    cols["sigma_theta"][4] = np.nan
    write_table_csv(
        cols, table, {"format": "mapqual-stats-table", "cuboid": 1.0, "sectors": 32, "z_offset": 0.0}
    )
    code, err = run_main(
        ["test-indicators", "-o", str(tmp_path / "o"), "--stats", str(table), "--metrics", str(m)], capsys
    )
    assert code == 1 and "stats_table.csv" in err and "'sigma_theta' missing" in err
