"""Helpers shared by the CLI tests (importable as ``cli_helpers``: pytest's ``pythonpath``
holds tests/): run mapqual's entry point in-process and read its one error line."""

from __future__ import annotations

from mapqual_cli import main as cli_main

ERROR_PREFIX = "mapqual: error: "


def run_cli(args, capsys, quiet: bool = True) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``mapqual [-q] ARGS`` run in-process: ``main()``
    returns on success and raises SystemExit(code) on error. Arguments may be paths."""
    argv = [str(a) for a in args]
    try:
        cli_main.main(["-q", *argv] if quiet else argv)
        code = 0
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def run_quiet(args, capsys) -> tuple[int, str]:
    """(exit code, stderr) of ``mapqual -q ARGS``."""
    code, _, err = run_cli(args, capsys)
    return code, err


def error_line(err: str, prefix: bool = True, ignore: tuple[str, ...] = ()) -> str:
    """The only non-blank line of ``err`` (lines containing any of ``ignore`` left out),
    asserted to start with mapqual's error prefix unless ``prefix`` is False."""
    lines = [ln for ln in err.splitlines() if ln.strip() and not any(s in ln for s in ignore)]
    assert len(lines) == 1, err
    if prefix:
        assert lines[0].startswith(ERROR_PREFIX), err
    return lines[0]


def write_small_reference(path) -> str:
    """A small binary reference grid (8³ voxels at 0.1 m: a ground layer and 4 % random
    voxels, seed 1) saved as ``path``; the studies' CLI tests degrade its cuboids."""
    import numpy as np

    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
    from mapqual.formats.products.grid_npz import save_grid_npz

    rng = np.random.default_rng(1)
    v = np.zeros((8, 8, 8), np.float32)
    v[:, :, 0] = 1
    v[rng.random(v.shape) < 0.04] = 1
    save_grid_npz(
        VoxelGrid(v, 0.1, np.full(3, KEY_OFFSET), kind="binary", metadata={"source": str(path)}), path
    )
    return str(path)
