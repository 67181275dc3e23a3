"""The example scripts stay in sync with the CLI.

* every shell script of examples/ parses (`bash -n`), every Python file compiles;
* every `mapqual CMD --option` written in a script, in examples/README.md, in README.md,
  CONTRIBUTING.md or docs/*.md (the generated docs/commands.md aside) names a registered
  command and an option that `mapqual CMD --help` lists;
* the waypoint helper writes a tour that really keeps clear of the assets (checked here
  with an independent distance computation), and the results helpers read mapqual's
  commented CSV tables.
"""

from __future__ import annotations

import importlib.util
import py_compile
import re
import shlex
import shutil
import subprocess
import sys
from functools import cache
from pathlib import Path

import pytest
from click.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SHELL_SCRIPTS = sorted(EXAMPLES.rglob("*.sh"))
PY_FILES = sorted(p for p in EXAMPLES.rglob("*.py") if "out" not in p.relative_to(EXAMPLES).parts)
SHELL_END = {";", "|", "||", "&&", "&", ")", ">", ">>", "2>&1", "<"}


def _logical_lines(text: str) -> list[str]:
    """Lines with backslash continuations joined and comment-only lines dropped."""
    out, cur = [], ""
    for raw in text.splitlines():
        line = raw.rstrip()
        if not cur and line.lstrip().startswith("#"):
            continue
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        out.append(cur + line)
        cur = ""
    if cur:
        out.append(cur)
    return out


def mapqual_invocations(text: str) -> list[tuple[str, list[str]]]:
    """[(subcommand, [options])] of every `mapqual SUBCOMMAND ...` in a script or markdown text."""
    found = []
    for line in _logical_lines(text):
        try:
            words = shlex.split(line, comments=True, posix=True)
        except ValueError:
            words = line.split()
        for i, w in enumerate(words):
            if w != "mapqual" or i + 1 >= len(words):
                continue
            j = i + 1
            while j < len(words) and words[j].startswith("-"):  # group options (-q, -v)
                j += 1
            if j >= len(words) or not re.fullmatch(r"[a-z][a-z0-9-]*", words[j]):
                continue
            opts = []
            for tok in words[j + 1 :]:
                if tok in SHELL_END or tok == "mapqual":
                    break
                if re.fullmatch(r"--?[A-Za-z][\w-]*(=.*)?", tok):
                    opts.append(tok.split("=", 1)[0])
            found.append((words[j], opts))
    return found


@cache
def help_text(command: str) -> str:
    from mapqual_cli.main import cli

    res = CliRunner().invoke(cli, [command, "--help"])
    assert res.exit_code == 0, f"mapqual {command} --help failed: {res.output}"
    return res.output


def option_listed(option: str, help_output: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])", help_output) is not None


def test_example_scripts_exist():
    names = {p.relative_to(EXAMPLES).as_posix() for p in SHELL_SCRIPTS}
    for exp in ("degradation", "indicators", "predictor", "policies"):
        assert f"reproduce/{exp}/run.sh" in names
        assert (EXAMPLES / "reproduce" / exp / "make_results.py").is_file()
    assert "reproduce/run_all.sh" in names


@pytest.mark.skipif(shutil.which("bash") is None, reason="bash not installed")
@pytest.mark.parametrize("script", SHELL_SCRIPTS, ids=lambda p: p.relative_to(EXAMPLES).as_posix())
def test_shell_syntax(script):
    res = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("path", PY_FILES, ids=lambda p: p.relative_to(EXAMPLES).as_posix())
def test_python_compiles(path, tmp_path):
    py_compile.compile(str(path), cfile=str(tmp_path / "x.pyc"), doraise=True)


def markdown_code(text: str) -> str:
    """The fenced code blocks and the inline code spans of a markdown text, one per line."""
    blocks = re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.S | re.M)
    spans = re.findall(r"`([^`\n]+)`", re.sub(r"^```.*?^```", "", text, flags=re.S | re.M))
    return "\n".join(blocks + spans)


def _all_invocations():
    out = []
    for p in SHELL_SCRIPTS + [EXAMPLES / "README.md"]:
        if p.is_file():
            text = markdown_code(p.read_text()) if p.suffix == ".md" else p.read_text()
            for cmd, opts in mapqual_invocations(text):
                out.append((p.relative_to(EXAMPLES).as_posix(), cmd, opts))
    return out


def test_scripts_use_mapqual():
    cmds = {cmd for _, cmd, _ in _all_invocations()}
    for expected in (
        "degrade-study",
        "test-indicators",
        "train-predictor",
        "compare-policies",
        "simulate",
        "build-map",
    ):
        assert expected in cmds


def test_every_command_and_option_exists():
    from mapqual_cli.main import COMMANDS

    problems = []
    for where, cmd, opts in _all_invocations():
        if cmd not in COMMANDS:
            problems.append(f"{where}: mapqual {cmd}: no such command")
            continue
        text = help_text(cmd)
        problems += [f"{where}: mapqual {cmd} {o}: not in --help" for o in opts if not option_listed(o, text)]
    assert not problems, "\n".join(problems)


DOC_PAGES = [ROOT / "README.md", ROOT / "CONTRIBUTING.md"] + sorted(
    p for p in (ROOT / "docs").glob("*.md") if p.name != "commands.md"
)


def indented_code(text: str) -> str:
    """The indented (4-space) code blocks of a markdown text (after a blank line or a heading);
    list continuations are not code."""
    out, in_block, prev_blank = [], False, True
    for line in text.splitlines():
        if line.startswith("    ") and (in_block or prev_blank):
            out.append(line[4:])
            in_block = True
        elif line.strip():
            in_block = False
        prev_blank = not line.strip() or line.startswith("#")
    return "\n".join(out)


def test_docs_commands_and_options_exist():
    from mapqual_cli.main import COMMANDS

    problems, seen = [], 0
    for page in DOC_PAGES:
        text = page.read_text()
        for cmd, opts in mapqual_invocations(markdown_code(text) + "\n" + indented_code(text)):
            seen += 1
            where = page.relative_to(ROOT).as_posix()
            if cmd not in COMMANDS:
                problems.append(f"{where}: mapqual {cmd}: no such command")
                continue
            listed = help_text(cmd)
            problems += [
                f"{where}: mapqual {cmd} {o}: not in --help" for o in opts if not option_listed(o, listed)
            ]
    assert seen >= 30, f"only {seen} mapqual command lines found in the docs"
    assert not problems, "\n".join(problems)


def test_indented_code_skips_list_continuations():
    md = "Text\n\n    mapqual stats a -o s.npz\n\n- item\n    mapqual not-code --x\n"
    assert mapqual_invocations(indented_code(md)) == [("stats", ["-o"])]


def test_parser_sees_multiline_options_and_catches_unknown_ones():
    script = (
        'step out/x \\\n    mapqual build-map a.mcap --res 0.1 "${T[@]}" \\\n        --no-such-flag -o '
        'out/x.npz  # --comment\necho mapqual stats is not a command line; mapqual -q stats b.mcap '
        '--cuboid=1 -o s.npz | tee log\n'
    )
    inv = mapqual_invocations(script)
    assert inv[0] == ("build-map", ["--res", "--no-such-flag", "-o"])
    assert ("stats", ["--cuboid", "-o"]) in inv
    text = help_text("build-map")
    assert option_listed("--res", text) and not option_listed("--no-such-flag", text)
    assert not option_listed("--max", text)  # a prefix of --max-range is not an option


def test_markdown_code_only_reads_code():
    md = (
        "Use mapqual installed here.\n\n```bash\nmapqual stats a --cuboid 1 -o s.npz\n```\n"
        "then `mapqual eval-metrics --bogus` once\n"
    )
    inv = mapqual_invocations(markdown_code(md))
    assert inv == [("stats", ["--cuboid", "-o"]), ("eval-metrics", ["--bogus"])]


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_waypoint_tour_is_clear_of_assets(tmp_path):
    import numpy as np

    rng = np.random.default_rng(3)
    xy = rng.uniform(-10, 10, size=(12, 2))
    radius = rng.uniform(0.2, 1.5, size=12)
    placements = tmp_path / "placements.csv"
    placements.write_text(
        "asset,model,x,y,z,yaw,sx,sy,sz,footprint\n"
        + "".join(f"rect,0,{x},{y},0,0,1,1,1,{r}\n" for (x, y), r in zip(xy, radius))
    )
    mod = _load(EXAMPLES / "reproduce" / "runs" / "waypoints.py", "example_waypoints")
    out = tmp_path / "tour.txt"
    assert mod.main(["--size", "24", "--length", "15", "--seed", "2", "-o", str(out), str(placements)]) == 0
    pts = np.loadtxt(out, comments="#")
    assert pts.ndim == 2 and pts.shape[1] == 2 and len(pts) >= 3
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert seg.sum() == pytest.approx(15.0, abs=1e-2)
    dense = np.concatenate([a + np.linspace(0, 1, 200)[:, None] * (b - a) for a, b in zip(pts[:-1], pts[1:])])
    d = np.linalg.norm(dense[:, None, :] - xy[None], axis=2) - radius[None]
    assert d.min() > 0.5 + 0.4 - 1e-6  # robot radius + clearance
    assert np.abs(dense).max() <= 12 - 2.0 + 1e-9  # margin to the walls


def test_results_helpers_read_commented_csv(tmp_path):
    mod = _load(EXAMPLES / "reproduce" / "results_util.py", "example_results_util")
    p = tmp_path / "t.csv"
    p.write_text('# mapqual: {"producer": "x"}\na,b\n1,nan\n2,\n')
    rows = mod.read_csv(p)
    assert [r["a"] for r in rows] == ["1", "2"]
    assert mod.fmt(rows[0]["b"]) == "—" and mod.fmt("0.125", 2) == "0.12"
    assert mod.md_table(["x", "y"], [[1, 2]]).splitlines() == ["| x | y |", "|---|---|", "| 1 | 2 |"]
    (tmp_path / "commands.tsv").write_text(
        "2026-01-01T00:00:00Z\t1.500\t3.25\tmapqual stats a -o b\n"
        "2026-01-01T00:00:01Z\t2.000\t/x/python waypoints.py -o t\n"
    )
    log = mod.command_log(tmp_path)
    assert log[0] == (1.5, 3.25, "mapqual stats a -o b")
    assert log[1][0] == 2.0 and log[1][2] == "/x/python waypoints.py -o t"
    assert [mod.command_name(c) for _, _, c in log] == ["stats", "waypoints.py"]
    assert "**0.1 min** (2 commands" in mod.timing_section(tmp_path)
