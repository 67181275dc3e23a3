"""No shipped file cites "SPEC §": the distilled spec is a development aid that does not ship
with the repository, so code, `--help` and docs cite the thesis (§, eq., table, algorithm)
or a document inside the repository instead."""

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NEEDLE = "SPEC " + "§"  # split so that this file does not match itself


def _shipped_files() -> list[Path]:
    try:
        out = subprocess.run(
            # tracked files and new ones not ignored yet (they ship once committed)
            ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout.decode()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git work tree")
    me = Path(__file__).resolve()
    return [ROOT / p for p in out.split("\0") if p and (ROOT / p).resolve() != me]


def test_no_shipped_file_cites_spec_sections():
    offenders = []
    for path in _shipped_files():
        if not path.is_file():
            continue  # deleted in the work tree, not yet committed
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary file
        for lineno, line in enumerate(text.splitlines(), 1):
            if NEEDLE in line:
                offenders.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert not offenders, "cite the thesis or a doc in the repository instead:\n" + "\n".join(offenders)
