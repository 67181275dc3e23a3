"""`mapqual info` and `build-reference` on crafted LAS/LAZ files: one error line, exit 1, no
hang (each once looped for minutes with memory growing past 2 GB), nothing written.

Run in a subprocess with a time and memory cap, so a regression fails instead of hanging.
"""

import resource
import struct
import subprocess
import sys

import numpy as np
import pytest

laspy = pytest.importorskip("laspy")


def _capped():
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "mapqual_cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=60,
        preexec_fn=_capped,
    )


def crafted(tmp_path):
    header = laspy.LasHeader(point_format=3, version="1.2")
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.random.default_rng(0).uniform(0, 10, (40, 3)).T
    vlrs = tmp_path / "vlrs.las"
    las.write(str(vlrs))
    data = bytearray(vlrs.read_bytes())
    struct.pack_into("<I", data, 100, 0xFFFFFFFF)  # number of variable length records
    vlrs.write_bytes(bytes(data))
    out = [(vlrs, "number of variable length records 4294967295")]
    for suffix in (".las", ".laz"):
        f = tmp_path / f"random{suffix}"
        f.write_bytes(b"LASF" + np.random.default_rng(3).bytes(400))
        out.append((f, "(header byte 24) is not a LAS version"))
    return out


def one_error_line(res, path, problem):
    assert res.returncode == 1, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert f"{path.name}: cannot read LAS/LAZ file: " in lines[0] and problem in lines[0], lines[0]


def test_info_on_crafted_las(tmp_path):
    for path, problem in crafted(tmp_path):
        one_error_line(run("info", path), path, problem)


def test_build_reference_on_crafted_las(tmp_path):
    for path, problem in crafted(tmp_path):
        out = tmp_path / "out" / "ref.npz"
        one_error_line(run("build-reference", path, "-o", out), path, problem)
        assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
