"""mapqual_cli.commands.demo.run_cli: a subcommand's exit code decides, as it does for `mapqual ...`.

click's ``main(standalone_mode=False)`` returns the code of ``ctx.exit(CODE)`` instead of raising
``Exit``: run_cli must turn a nonzero one into a failure (the demo step fails, the warm-up stops),
and a zero one (``--help``) into success.
"""

import click
import pytest

from mapqual_cli.commands.demo import _run_step, run_cli
from mapqual_cli.demo_plan import DemoStep


@click.group()
def group():
    pass


@group.command("leave")
@click.argument("code", type=int)
@click.pass_context
def leave(ctx, code):
    ctx.exit(code)


@group.command("plain")
def plain():
    pass


def test_nonzero_exit_code_raises():
    with pytest.raises(click.exceptions.Exit) as err:
        run_cli(group, ["leave", "3"])
    assert err.value.exit_code == 3


@pytest.mark.parametrize("argv", [["leave", "0"], ["plain"], ["plain", "--help"]])
def test_zero_exit_code_is_success(argv):
    assert run_cli(group, argv) is None


def test_demo_step_with_nonzero_exit_code_fails(tmp_path):
    def step(argv):
        return DemoStep("s", "a step", argv, [])

    failed = _run_step(group, step(["leave", "2"]), tmp_path, {}, {"leave", "plain"})
    assert failed["status"] == "failed" and failed["note"] == "exited with code 2"
    done = _run_step(group, step(["plain"]), tmp_path, {}, {"leave", "plain"})
    assert done["status"] == "done" and done["note"] == ""
