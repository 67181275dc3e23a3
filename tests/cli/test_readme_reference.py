"""The README's command reference is exactly what the CLI prints (regenerate with
`python -m mapqual_cli.cli_reference --write README.md`)."""

from pathlib import Path

from mapqual_cli.cli_reference import END, START, render_reference

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_command_reference_in_sync():
    text = README.read_text()
    assert START in text and END in text
    block = START + text.split(START, 1)[1].split(END, 1)[0] + END
    assert block == render_reference(), (
        "README command reference is stale: run `python -m mapqual_cli.cli_reference --write README.md`"
    )


def test_readme_setup_commands_are_the_ci_commands():
    ci = (README.parent / ".ci" / "run").read_text()
    text = README.read_text()
    assert "make test" in text and "make demo" in text
    assert "\nmake test\n" in ci


def test_commands_invoked_directly_keep_the_short_help_option():
    """click caches a command's help option on first use: a command run on its own (tests,
    scripts) must not lose `-h` or change the README reference afterwards."""
    from click.testing import CliRunner

    from mapqual_cli.commands.metrics import eval_metrics

    result = CliRunner().invoke(eval_metrics, ["-h"])
    assert result.exit_code == 0 and "-h, --help" in result.output
    text = README.read_text()
    block = START + text.split(START, 1)[1].split(END, 1)[0] + END
    assert block == render_reference()
