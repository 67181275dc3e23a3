"""`mapqual degrade-study` end to end on tiny reference grids (4×4×4-voxel cuboids)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
from mapqual.formats.products.grid_npz import save_grid_npz
from mapqual_cli import main as cli_main

pq = pytest.importorskip("pyarrow.parquet")

COMMON = ["--samples", "4", "--iterations", "12", "--cuboid", "0.4", "--seed", "3", "--no-plots"]
PLOTS = [a for a in COMMON if a != "--no-plots"]


def make_reference(path, seed, kind="binary"):
    rng = np.random.default_rng(seed)
    v = np.zeros((8, 8, 8), np.float32)
    v[:, :, 0] = 1  # ground layer: every bottom cuboid is in U_occ
    v[rng.random(v.shape) < 0.04] = 1
    save_grid_npz(VoxelGrid(v, 0.1, np.full(3, KEY_OFFSET), kind=kind, metadata={"source": str(path)}), path)
    return path


@pytest.fixture(scope="module")
def refs(tmp_path_factory):
    d = tmp_path_factory.mktemp("refs")
    return [str(make_reference(d / "rect_a.npz", 1)), str(make_reference(d / "trees_b.npz", 2))]


def run(args, capsys=None):
    """main() returns on success and raises SystemExit(code) on error."""
    try:
        cli_main.main(["-q", *args])
        code = 0
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err if capsys is not None else ""
    return code, err


def table(folder):
    return pq.read_table(folder / "metrics.parquet").to_pydict()


def test_serial_and_distributed_studies_identical(tmp_path, refs):
    a, b = tmp_path / "serial", tmp_path / "dist"
    assert run(["degrade-study", "--reference", *refs, "-o", str(a), "--serial", *COMMON])[0] == 0
    assert (
        run(["degrade-study", "-r", refs[0], "-r", refs[1], "-o", str(b), "--workers", "2", *COMMON])[0] == 0
    )
    ta, tb = table(a), table(b)
    assert ta.keys() == tb.keys()
    for k in ta:
        assert ta[k] == tb[k], k
    # 4 cuboids (2 per world type) × 6 models × states 0..12, the undegraded state included
    assert len(ta["n"]) == 4 * 6 * 13
    assert sorted(set(ta["world"])) == ["rect", "trees"] and ta["world"].count("rect") == 2 * 6 * 13
    n0 = [i for i, n in enumerate(ta["n"]) if n == 0]
    assert (
        len(n0) == 24
        and all(ta["cov@0.8@0.05"][i] == 1.0 for i in n0)
        and all(ta["ahd@0.8"][i] == 0 for i in n0)
    )
    for name in (
        "sensitivity.csv",
        "sensitivity.md",
        "curves.csv",
        "precision_recall.csv",
        "sensitivity_rule.csv",
    ):
        assert (a / name).stat().st_size > 0, name
    assert not list(a.glob("*.png"))  # --no-plots
    summary = json.loads((a / "summary.json").read_text())
    assert summary["provenance"]["producer"] == "mapqual"
    assert summary["analysis"]["n_hat"] == 2  # 0.2 × 12 iterations
    assert summary["cuboids"]["sampled"] == {"rect": 2, "trees": 2}
    assert set(summary["sensitivity"]["all"]) == {
        "DKL",
        "WD_occ",
        "COV p̂=0.8 d_r=0.05",
        "ACC p̂=0.8 d_r=0.05",
        "AHD p̂=0.8",
        "KAP p̂=0.8",
    }
    md = (a / "sensitivity.md").read_text()
    assert "| metric | N_occ | N_free | N_unknown | N_random | N_shift | N_flip |" in md
    meta = json.loads(pq.read_schema(a / "metrics.parquet").metadata[b"mapqual"])
    assert meta["parameters"]["iterations"] == 12


def test_precision_recall_output_matches_sklearn(tmp_path, refs):
    from sklearn.metrics import precision_score, recall_score

    out = tmp_path / "s"
    assert (
        run(
            [
                "degrade-study",
                *refs,
                "-r",
                refs[0],
                "-o",
                str(out),
                "--serial",
                "--models",
                "occ,flip",
                *PLOTS,
            ]
        )[0]
        == 0
    )

    # refs[0] given twice counts once: U_occ = 4×4×4 blocks of the 8³ grid with an occupied voxel
    def u_occ(path):
        v = np.load(path)["values"].reshape(2, 4, 2, 4, 2, 4)
        return int((v.max(axis=(1, 3, 5)) > 0.5).sum())

    available = json.loads((out / "summary.json").read_text())["cuboids"]["available_u_occ"]
    assert available == {"rect": u_occ(refs[0]), "trees": u_occ(refs[1])}
    for name in (
        "curves_rect.png",
        "curves_trees.png",
        "curves_all_worlds.png",
        "pr_rect.png",
        "pr_trees.png",
        "pr_all_worlds.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    t = table(out)
    rows = [ln.split(",") for ln in (out / "precision_recall.csv").read_text().splitlines()]  # header first
    head, rows = rows[0], rows[1:]
    col = {h: i for i, h in enumerate(head)}
    sel = [
        r
        for r in rows
        if r[col["metric"]] == "ahd@0.8" and r[col["model"]] == "flip" and r[col["world"]] == "trees"
    ]
    assert len(sel) == 10
    mask = [(m == "flip" and w == "trees") for m, w in zip(t["model"], t["world"])]
    v = np.array(t["ahd@0.8"])[mask]
    y_true = np.array(t["n"])[mask] <= 2
    for r in sel:
        theta = float(r[col["theta"]])
        y_pred = v <= theta  # AHD is a distance: good when θ ≤ θ̂
        p_ref = precision_score(y_true, y_pred, zero_division=np.nan)
        got = r[col["precision"]]
        assert (got == "" and np.isnan(p_ref)) or float(got) == pytest.approx(p_ref)
        assert float(r[col["recall"]]) == pytest.approx(recall_score(y_true, y_pred))


def test_interrupted_study_resumes_without_recomputing(tmp_path, refs, monkeypatch, capsys):
    import mapqual.core.degradation.degrade as deg

    real = deg.degradation_task
    calls = []

    def interrupted(spec):
        if len(calls) == 5:
            raise KeyboardInterrupt
        calls.append(spec.task_id)
        return real(spec)

    out = tmp_path / "study"
    args = ["degrade-study", *refs, "-o", str(out), "--serial", "--models", "occ,shift,flip", *COMMON]
    monkeypatch.setattr(deg, "degradation_task", interrupted)
    code, err = run(args, capsys)
    assert code == 130 and "aborted" in err  # click turns Ctrl-C into Abort
    assert sorted(p.stem for p in (out / "tasks").iterdir()) == sorted(calls)
    assert not (out / "metrics.parquet").exists()

    first = list(calls)
    calls.clear()
    monkeypatch.setattr(deg, "degradation_task", lambda spec: (calls.append(spec.task_id), real(spec))[1])
    assert run(args)[0] == 0
    assert len(calls) == 12 - 5 and not set(calls) & set(first)  # 4 cuboids × 3 models in all

    monkeypatch.setattr(deg, "degradation_task", real)
    fresh = tmp_path / "fresh"
    assert (
        run(["degrade-study", *refs, "-o", str(fresh), "--serial", "--models", "occ,shift,flip", *COMMON])[0]
        == 0
    )
    assert table(out) == table(fresh)


def test_resume_with_other_parameters_is_refused(tmp_path, refs, capsys):
    out = tmp_path / "study"
    assert (
        run(["degrade-study", refs[0], "-o", str(out), "--serial", "--models", "occ", *COMMON], capsys)[0]
        == 0
    )
    code, err = run(
        ["degrade-study", refs[0], "-o", str(out), "--serial", "--models", "free", *COMMON], capsys
    )
    assert code == 1 and "different parameters" in err and "models" in err
    # analysis-only options reuse every finished task
    code, _ = run(
        [
            "degrade-study",
            refs[0],
            "-o",
            str(out),
            "--serial",
            "--models",
            "occ",
            "--good-fraction",
            "0.5",
            *COMMON,
        ],
        capsys,
    )
    assert code == 0 and json.loads((out / "summary.json").read_text())["analysis"]["n_hat"] == 6


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--models", "occ,blur"], "unknown model"),
        (["--good-basis", "voxels"], "every state would be 'good'"),
        (["--metrics", "cov,l1"], "U_empty"),
        (["--cuboid", "0.25"], "not a whole number of voxels"),
        (["--good-fraction", "1.5"], "--good-fraction"),
    ],
)
def test_bad_options_one_line_errors(tmp_path, refs, capsys, extra, message):
    code, err = run(
        ["degrade-study", refs[0], "-o", str(tmp_path / "x"), "--serial", *COMMON, *extra], capsys
    )
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 1 and len(lines) == 1 and message in lines[0], err


def test_bad_references(tmp_path, capsys):
    map_grid = make_reference(tmp_path / "map.npz", 0, kind="logodds")
    code, err = run(["degrade-study", str(map_grid), "-o", str(tmp_path / "x"), "--serial", *COMMON], capsys)
    assert code == 1 and "expected a reference grid" in err
    code, err = run(["degrade-study", str(tmp_path / "nope.npz"), "-o", str(tmp_path / "x"), *COMMON], capsys)
    assert code == 1 and "no such reference file" in err
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 truncated")
    code, err = run(["degrade-study", str(tmp_path / "junk.npz"), "-o", str(tmp_path / "x"), *COMMON], capsys)
    assert code == 1 and "junk.npz" in err
    empty = tmp_path / "empty.npz"
    save_grid_npz(
        VoxelGrid(np.zeros((8, 8, 8), np.float32), 0.1, np.full(3, KEY_OFFSET), kind="binary"), empty
    )
    code, err = run(["degrade-study", str(empty), "-o", str(tmp_path / "x"), *COMMON], capsys)
    assert code == 1 and "no U_occ cuboid" in err
