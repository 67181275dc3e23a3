"""The CLI's shared behaviour: version, help, the one place that turns errors into exit 1."""

from __future__ import annotations

import subprocess
import sys
from importlib import metadata

import click
import pytest

from mapqual.core.base.errors import FormatError
from mapqual_cli import main as cli_main


def _run(args, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main.main(args)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_version_matches_distribution_metadata(capsys):
    code, out, _ = _run(["--version"], capsys)
    assert code == 0
    assert out.strip() == f"mapqual {metadata.version('mapqual')}"


def test_known_error_is_one_red_line_and_exit_1(capsys, tmp_path):
    @click.command("raise-format-error")
    def boom():
        raise FormatError(f"{tmp_path / 'x.bag'}: truncated file")

    cli_main.cli.add_command(boom)
    try:
        code, out, err = _run(["raise-format-error"], capsys)
    finally:
        cli_main.cli.commands.pop("raise-format-error")
    assert code == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == [f"mapqual: error: {tmp_path / 'x.bag'}: truncated file"]
    assert "Traceback" not in err


def test_error_inside_a_progress_bar_is_still_one_line(capsys):
    @click.command("fail-in-bar")
    def fail():
        from mapqual_cli import ui

        with ui.progress_bar("working", 10) as advance:
            advance(3)
            raise FormatError("x.npz: broken")

    cli_main.cli.add_command(fail)
    try:
        code, _, err = _run(["fail-in-bar"], capsys)  # not -q: the bar is shown
    finally:
        cli_main.cli.commands.pop("fail-in-bar")
    assert code == 1
    assert err.splitlines() == ["mapqual: error: x.npz: broken"]


def test_environment_errors_are_one_line_naming_the_path(capsys, tmp_path):
    """An unwritable output path (OSError naming its file) and an allocation too large for
    the machine (MemoryError) are the user's to fix: one line, exit 1. An OSError naming
    no file stays a traceback (a bug)."""
    import numpy as np

    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
    from mapqual.formats.products.grid_npz import save_grid_npz

    src = tmp_path / "g.npz"
    save_grid_npz(
        VoxelGrid(np.zeros((4, 4, 4), np.float32), 0.1, np.array([KEY_OFFSET] * 3), kind="binary"), src
    )
    (tmp_path / "plain").write_text("a file, not a folder")
    code, _, err = _run(["-q", "convert", str(src), str(tmp_path / "plain" / "out.npz")], capsys)
    assert (
        code == 1 and len(err.splitlines()) == 1 and f"{tmp_path / 'plain'}" in err and "Traceback" not in err
    ), err

    @click.command("alloc-too-much")
    def alloc():
        np.empty((1 << 34, 1 << 10))  # 128 TiB

    @click.command("oserror-no-file")
    def oserr():
        raise OSError("no file named")

    cli_main.cli.add_command(alloc)
    cli_main.cli.add_command(oserr)
    try:
        code, _, err = _run(["alloc-too-much"], capsys)
        assert (
            code == 1 and len(err.splitlines()) == 1 and "not enough memory" in err and "Traceback" not in err
        )
        with pytest.raises(OSError, match="no file named"):
            cli_main.main(["oserror-no-file"])
    finally:
        cli_main.cli.commands.pop("alloc-too-much")
        cli_main.cli.commands.pop("oserror-no-file")


def test_unexpected_error_keeps_traceback():
    @click.command("raise-bug")
    def bug():
        raise ZeroDivisionError("a bug")

    cli_main.cli.add_command(bug)
    try:
        with pytest.raises(ZeroDivisionError):
            cli_main.main(["raise-bug"])
    finally:
        cli_main.cli.commands.pop("raise-bug")


def test_usage_error_exit_code_2(capsys):
    code, _, err = _run(["no-such-command"], capsys)
    assert code == 2
    assert "No such command" in err


def test_every_registered_command_loads_and_help_stays_light():
    """`mapqual --help` imports every command module; none may pull heavy libraries."""
    code = (
        "import sys\nfrom click.testing import CliRunner\nfrom mapqual_cli.main import cli, COMMANDS\nr = "
        "CliRunner().invoke(cli, ['--help'])\nassert r.exit_code == 0, r.output\nmissing = [c for c in "
        "COMMANDS if c not in r.output]\nassert not missing, missing\nheavy = [m for m in ('open3d', "
        "'numba', 'scipy', 'sklearn', 'matplotlib', 'dask', 'rosbags', 'pyoctomap', 'ot') if m in "
        "sys.modules]\nprint(','.join(heavy))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"heavy modules imported by --help: {res.stdout.strip()}"


@pytest.mark.parametrize("name", sorted(cli_main.COMMANDS))
def test_each_command_has_help(name):
    from click.testing import CliRunner

    r = CliRunner().invoke(cli_main.cli, [name, "--help"])
    assert r.exit_code == 0, r.output
    assert "Usage:" in r.output


def test_log_file_appends_only_to_a_mapqual_log(tmp_path, capsys):
    from cli_helpers import run_cli

    data = tmp_path / "recording.mcap"
    data.write_bytes(b"\x89MCAP0\r\nsomeone's data")
    code, _, err = run_cli(["--log-file", data, "info", data], capsys, quiet=False)
    assert code == 1 and "recording.mcap: exists and is not a mapqual log; refusing to append" in err
    assert data.read_bytes() == b"\x89MCAP0\r\nsomeone's data"
    log = tmp_path / "run.log"
    for _ in range(2):  # a new log, then appended to
        code, _, err = run_cli(["--log-file", log, "-vv", "info", tmp_path / "nope.npz"], capsys, quiet=False)
        assert code == 1
    lines = log.read_text().splitlines()
    assert lines and all(" mapqual" in ln for ln in lines if ln[:4].isdigit())
    assert sum("nope.npz" in ln for ln in lines) >= 2
