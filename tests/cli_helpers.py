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
