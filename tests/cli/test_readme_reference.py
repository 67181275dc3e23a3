"""The command reference in docs/commands.md is exactly what the CLI prints (regenerate with
`python -m mapqual_cli.cli_reference --write docs/commands.md`); the README keeps the set-up
commands CI runs, stays short, and its links and the docs' links name files that exist."""

import re
from pathlib import Path

from mapqual_cli.cli_reference import END, START, render_reference

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
COMMANDS = ROOT / "docs" / "commands.md"


def _block(path: Path) -> str:
    text = path.read_text()
    assert START in text and END in text, f"{path} has no {START} ... {END} block"
    return START + text.split(START, 1)[1].split(END, 1)[0] + END


def test_command_reference_in_sync():
    assert _block(COMMANDS) == render_reference(), (
        "docs/commands.md is stale: run `python -m mapqual_cli.cli_reference --write docs/commands.md`"
    )


def test_readme_setup_commands_are_the_ci_commands():
    ci = (ROOT / ".ci" / "run").read_text()
    text = README.read_text()
    assert "make test" in text and "make demo" in text
    assert "\nmake test\n" in ci


def test_readme_is_short_and_points_to_the_reference():
    text = README.read_text()
    assert len(text.encode()) <= 20_000
    assert START not in text, "the command reference lives in docs/commands.md, not in the README"
    assert "docs/commands.md" in text


def test_readme_figures_come_from_docs_benchmarks():
    """The README's short benchmark table quotes docs/benchmarks.md: every number in it appears
    there, and every script it names exists under benchmarks/."""
    bench = (ROOT / "docs" / "benchmarks.md").read_text()
    rows = [
        line for line in README.read_text().splitlines() if re.match(r"\| .* \| `bench_\w+\.py` \|", line)
    ]
    assert len(rows) >= 5
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        script = cells[1].strip("`")
        assert (ROOT / "benchmarks" / script).is_file(), script
        assert script in bench, f"docs/benchmarks.md does not name {script}"
        for number in re.findall(r"\d[\d.,]*(?:–\d[\d.,]*)?", " ".join(cells[2:])):
            assert number in bench, f"README figure {number!r} ({cells[0]}) is not in docs/benchmarks.md"


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    heads = re.findall(r"^#+ (.+)$", page.read_text(), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_relative_links_name_existing_files_and_headings():
    pages = [README, ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").glob("*.md"))]
    missing = []
    for page in pages:
        for target, anchor in re.findall(r"\]\(([^)#\s]*)(?:#([^)\s]*))?\)", page.read_text()):
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            dest = page.parent / target if target else page
            if not dest.exists():
                missing.append(f"{page.relative_to(ROOT)} -> {target}")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                missing.append(f"{page.relative_to(ROOT)} -> {target}#{anchor}")
    assert not missing, missing


def test_module_paths_quoted_in_the_docs_exist():
    """Every `mapqual.core...` / `mapqual.formats...` name the docs quote is a module or an
    attribute of one, so the docs follow the code when it moves."""
    import importlib

    pages = [README, ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").glob("*.md"))]
    names = {
        n for page in pages for n in re.findall(r"`(mapqual\.(?:core|formats)(?:\.\w+)+)", page.read_text())
    }
    assert names
    missing = []
    for name in sorted(names):
        parts = name.split(".")
        for cut in range(len(parts), 1, -1):  # the longest importable prefix, then attributes
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ModuleNotFoundError:
                continue
            for attr in parts[cut:]:
                obj = getattr(obj, attr, None)
            break
        else:
            obj = None
        if obj is None:
            missing.append(name)
    assert not missing, missing


def test_commands_invoked_directly_keep_the_short_help_option():
    """click caches a command's help option on first use: a command run on its own (tests,
    scripts) must not lose `-h` or change the command reference afterwards."""
    from click.testing import CliRunner

    from mapqual_cli.commands.metrics import eval_metrics

    result = CliRunner().invoke(eval_metrics, ["-h"])
    assert result.exit_code == 0 and "-h, --help" in result.output
    assert _block(COMMANDS) == render_reference()
