"""Geo-referenced surveys from the command line: build-reference --classes/--returns on LAS/LAZ,
`info` on LAS, and the float32 quantisation warning (docs/real-data.md)."""

from __future__ import annotations

import json

import cli_helpers
import laspy
import numpy as np
from cli_helpers import run_cli

from mapqual.formats.clouds.reader import write_cloud
from mapqual.formats.products.grid_npz import load_grid_npz
from mapqual.formats.products.transform_file import write_transform

CLASSES = [2, 2, 2, 3, 3, 5, 5, 5, 5, 6]
RETURN_NUMBER = [1, 1, 2, 1, 2, 1, 2, 3, 1, 1]
NUMBER_OF_RETURNS = [1, 2, 2, 2, 2, 3, 3, 3, 1, 1]


def survey(path, point_format=6):
    header = laspy.LasHeader(point_format=point_format, version="1.4" if point_format >= 6 else "1.2")
    header.scales = np.array([0.01, 0.01, 0.01])
    header.offsets = np.array([10.0, 20.0, 0.0])
    las = laspy.LasData(header)
    las.x = 10.0 + np.arange(10.0)
    las.y = np.full(10, 20.5)
    las.z = np.full(10, 0.25)
    las.classification = np.array(CLASSES, dtype=np.uint8)
    las.return_number = np.array(RETURN_NUMBER, dtype=np.uint8)
    las.number_of_returns = np.array(NUMBER_OF_RETURNS, dtype=np.uint8)
    las.write(str(path))
    return path


def summary_rows(err: str) -> dict[str, str]:
    """The rows of the summary table (on stderr), wrapped cells joined."""
    rows: dict[str, str] = {}
    key = None
    for line in err.splitlines():
        cells = line.split("│")
        if len(cells) != 4:
            continue
        k, v = cells[1].strip(), cells[2].strip()
        if k:
            key = k
            rows[key] = v
        elif key is not None:
            rows[key] += " " + v
    return rows


def test_build_reference_filters_las_and_says_what_each_kept(tmp_path, capsys):
    src = survey(tmp_path / "s.laz", point_format=1)
    out = tmp_path / "ref.npz"
    code, _, err = run_cli(
        ["build-reference", src, "-o", out, "--res", "0.5", "--classes", "2,3", "--returns", "first"],
        capsys,
        quiet=False,
    )
    assert code == 0, err
    assert (
        summary_rows(err)["LAS filters (s.laz:s)"] == "10 read, --classes 2,3 kept 5, --returns first kept 3"
    )
    g = load_grid_npz(out)
    # classes 2, 3 are x = 0..4; of these, first returns are x = 0, 1, 3 (+10 m): voxels 20, 22, 26
    occ = np.argwhere(g.values > 0.5)[:, 0] + g.origin_key[0] - 32768
    assert sorted(occ.tolist()) == [20, 22, 26]
    assert g.metadata["reference"]["las_filters"]["files"] == [
        {"file": "s.laz:s", "points": 10, "kept_by_classes": 5, "kept_by_returns": 3}
    ]
    params = g.metadata["provenance"]["parameters"]
    assert params["classes"] == [2, 3] and params["returns"] == "first"


def test_build_reference_filter_errors_name_the_option(tmp_path, capsys):
    src = survey(tmp_path / "s.las")
    out = tmp_path / "ref.npz"
    code, _, err = run_cli(["build-reference", src, "-o", out, "--classes", "7"], capsys)
    assert code == 1
    assert cli_helpers.error_line(err) == (
        f"mapqual: error: {src}: --classes 7 keeps none of the 10 points; the classes present "
        "(points): 2 (3), 3 (2), 5 (4), 6 (1)"
    )
    assert not out.exists()
    code, _, err = run_cli(["build-reference", src, "-o", out, "--classes", "2,ground"], capsys)
    assert code == 1 and "--classes needs LAS class numbers separated by commas" in err
    pcd = write_cloud(tmp_path / "c.pcd", np.ones((3, 3)))
    code, _, err = run_cli(["build-reference", pcd, "-o", out, "--returns", "last"], capsys)
    assert code == 1
    assert "--returns filters LAS/LAZ points by their class and return fields; none of the sources" in err
    assert not out.exists()


def test_info_json_on_las(tmp_path, capsys):
    src = survey(tmp_path / "s.las")
    code, stdout, err = run_cli(["info", src, "--json"], capsys)
    assert code == 0, err
    d = json.loads(stdout)
    assert d["format"] == "las" and d["point_format"] == 6 and d["las_version"] == "1.4"
    assert d["scale"] == [0.01, 0.01, 0.01] and d["offset"] == [10.0, 20.0, 0.0]
    assert d["classes"] == {"2": 3, "3": 2, "5": 4, "6": 1}
    assert d["returns"] == {"first": 6, "last": 6}
    assert d["crs"] is None
    code, stdout, err = run_cli(["info", src], capsys, quiet=False)
    assert code == 0 and "2: 3, 3: 2, 5: 4, 6: 1" in stdout + err


def test_quantisation_warning_for_a_float32_pcd_in_utm(tmp_path, capsys):
    rng = np.random.default_rng(1)
    utm = (np.array([551152.0, 100.0, 0.0]) + rng.uniform(0.0, 3.0, (40, 3))).astype(np.float32)
    far = write_cloud(tmp_path / "utm.pcd", utm.astype(np.float64))  # float32 on disk (lossless)
    shift = np.eye(4)
    shift[0, 3] = -551150.0
    T = tmp_path / "T.txt"
    write_transform(T, shift)
    args = ["build-reference", far, "-o", tmp_path / "r.npz", "--res", "0.1", "--frame-transform", T]
    code, _, err = run_cli(args, capsys)
    assert code == 0, err
    line = cli_helpers.error_line(err, prefix=False)
    assert line.startswith(f"mapqual: warning: {far}: coordinates stored as float32 reach |")
    assert "6.25 cm apart, coarser than res/4 = 2.5 cm" in line
    near = write_cloud(tmp_path / "near.pcd", (utm - np.float32([551150.0, 0, 0])).astype(np.float64))
    code, _, err = run_cli(["build-reference", near, "-o", tmp_path / "n.npz", "--res", "0.1"], capsys)
    assert code == 0 and err.strip() == "", err


def test_build_map_from_a_las_file_filters_and_counts(tmp_path, capsys):
    src = survey(tmp_path / "s.las")
    out = tmp_path / "m.ot"
    args = ["build-map", src, "--origin", "12", "15", "1", "-o", out, "--classes", "2,3", "--returns", "last"]
    code, _, err = run_cli(args, capsys, quiet=False)
    assert code == 0, err
    rows = summary_rows(err)
    # classes 2, 3: x = 0..4 (5 of 10); last returns among them: x = 0, 2, 4
    assert rows["points read"] == "10" and rows["points kept"] == "3"
    assert rows["points dropped: not in --classes"] == "5"
    assert rows["points dropped: not in --returns"] == "2"
    assert rows["voxels occupied (p > 0.5)"] == "3"
    code, _, err = run_cli(["build-map", src, "--origin", "0", "0", "0", "-o", out, "--classes", "9"], capsys)
    assert code == 1 and "--classes 9 keeps none of the 10 points; the classes present" in err
    pcd = write_cloud(tmp_path / "c.pcd", np.ones((3, 3)))
    code, _, err = run_cli(
        ["build-map", pcd, "--origin", "0", "0", "0", "-o", out, "--returns", "first"], capsys
    )
    assert code == 1
    assert cli_helpers.error_line(err) == (
        f"mapqual: error: --returns filters LAS/LAZ points by their class and return fields; {pcd} holds no "
        "LAS/LAZ file"
    )


def test_build_map_warns_on_a_float32_pcd_in_utm(tmp_path, capsys):
    rng = np.random.default_rng(2)
    utm = (np.array([551152.0, 100.0, 0.0]) + rng.uniform(0.0, 3.0, (40, 3))).astype(np.float32)
    far = write_cloud(tmp_path / "utm.pcd", utm.astype(np.float64))
    shift = np.eye(4)
    shift[0, 3] = -551150.0
    T = tmp_path / "T.txt"
    write_transform(T, shift)
    origin = ["--origin", "551151", "101", "1"]
    code, _, err = run_cli(["build-map", far, *origin, "--transform", T, "-o", tmp_path / "m.ot"], capsys)
    assert code == 0, err
    line = cli_helpers.error_line(err, prefix=False)
    assert line.startswith(f"mapqual: warning: {far}: coordinates stored as float32 reach |")
    assert "6.25 cm apart, coarser than res/4 = 2.5 cm" in line
    # --res 0.4: res/4 = 10 cm exceeds the 6.25 cm step, no warning
    args = ["build-map", far, *origin, "--transform", T, "-o", tmp_path / "m2.ot", "--res", "0.4"]
    code, _, err = run_cli(args, capsys)
    assert code == 0 and err.strip() == "", err
