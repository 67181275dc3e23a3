"""The command reference (docs/commands.md), generated from the CLI itself.

``python -m mapqual_cli.cli_reference --write docs/commands.md`` rewrites the block between
the ``<!-- cli-reference:start -->`` and ``<!-- cli-reference:end -->`` markers of that file;
tests/cli/test_readme_reference.py checks that docs/commands.md matches, so the reference
never drifts from the code. Without ``--write`` the block is printed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

START = "<!-- cli-reference:start -->"
END = "<!-- cli-reference:end -->"
WIDTH = 100


def _help(cmd: click.Command, name: str, parent: click.Context | None) -> str:
    ctx = cmd.make_context(name, [], parent=parent, resilient_parsing=True, terminal_width=WIDTH)
    return cmd.get_help(ctx)


def render_reference() -> str:
    """Markdown: `mapqual --help`, then each subcommand's help, in registry order."""
    from mapqual_cli.main import cli

    root = cli.make_context("mapqual", [], resilient_parsing=True, terminal_width=WIDTH)
    parts = [START, "", "### `mapqual --help`", "", "```text", cli.get_help(root).rstrip(), "```", ""]
    for name in cli.list_commands(root):
        cmd = cli.get_command(root, name)
        if cmd is None or getattr(cmd, "hidden", False):
            continue
        parts += [f"### `mapqual {name}`", "", "```text", _help(cmd, name, root).rstrip(), "```", ""]
    parts.append(END)
    return "\n".join(parts)


def replace_block(text: str, block: str, name: str = "docs/commands.md") -> str:
    """``text`` with its marked block replaced by ``block`` (``name`` only names the file in errors)."""
    if START not in text or END not in text:
        raise click.ClickException(f"{name} has no {START} ... {END} block")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    return head + block + tail


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 2 and args[0] == "--write":
        path = Path(args[1])
        path.write_text(replace_block(path.read_text(), render_reference(), str(path)))
        return 0
    print(render_reference())
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
