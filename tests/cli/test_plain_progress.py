"""Progress without a terminal (a batch job, a pipe, CI) and with --log-file: plain lines at a
steady interval, also while nothing advances, and one when the loop ends; none after an error."""

from __future__ import annotations

import logging
import re
import time

import pytest

from mapqual_cli import ui

LINE = re.compile(r"^work: (\d+)/4 \((\d+)%\), (\d+):(\d\d):(\d\d) elapsed(, about \d+:\d\d:\d\d left)?$")


@pytest.fixture
def plain(monkeypatch, tmp_path):
    monkeypatch.setenv("MAPQUAL_PROGRESS_SECONDS", "0.1")
    ui.configure()  # a fresh console: stderr is captured here, not a terminal
    yield
    ui.configure()


def _lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip()]


def test_progress_bar_prints_plain_lines_at_a_steady_interval(plain, capsys):
    assert not ui.console().is_terminal
    with ui.progress_bar("work", 4) as advance:
        advance()
        time.sleep(0.55)  # nothing advances: the lines still come, about 5 of them
        advance(3)
    lines = _lines(capsys.readouterr().err)
    periodic, final = lines[:-1], lines[-1]
    assert re.match(r"^work: 4/4 done in 0:00:0\d$", final), lines
    assert 3 <= len(periodic) <= 7, lines
    for ln in periodic:
        m = LINE.match(ln)
        assert m, ln
        assert m.group(1) == "1" and m.group(2) == "25"  # 1 of 4 done while it slept
        assert m.group(6) is not None  # a time left once something is done
    assert not any("━" in ln for ln in lines)  # no rich bar


def test_track_prints_its_end_and_nothing_after_an_error(plain, capsys):
    assert list(ui.track(range(4), "work")) == [0, 1, 2, 3]
    assert _lines(capsys.readouterr().err) == ["work: 4/4 done in 0:00:00"]
    with pytest.raises(ValueError):
        for i in ui.track(range(4), "work"):
            if i == 2:
                raise ValueError("bad")
    assert _lines(capsys.readouterr().err) == []  # the error line that follows stands alone


def test_api_progress_stages(plain, capsys):
    with ui.api_progress() as progress:
        progress("reading", 0, 2)
        progress("reading", 2, 2)
        progress("reading", 2, 2)  # the stage's end: its line comes when the next stage starts
        time.sleep(0.25)  # no periodic lines meanwhile
        progress("work", 0, 4)
        time.sleep(0.25)
        progress("work", 4, 4)
    lines = _lines(capsys.readouterr().err)
    assert lines[0] == "reading: 2/2 done in 0:00:00"
    assert re.match(r"^work: 4/4 done in 0:00:0\d$", lines[-1]), lines
    with pytest.raises(ValueError), ui.api_progress() as progress:  # an error after a stage's end
        progress("reading", 0, 2)
        progress("reading", 2, 2)
        progress("reading", 2, 2)
        raise ValueError("points beyond the key range")
    assert _lines(capsys.readouterr().err) == []  # the error line will stand alone
    assert 1 <= len(lines[1:-1]) <= 4 and all(ln.startswith("work: 0/4 (0%), 0:00:0") for ln in lines[1:-1])


def test_log_file_gets_the_lines_beside_a_terminal_bar(monkeypatch, tmp_path, capsys):
    from rich.console import Console

    monkeypatch.setenv("MAPQUAL_PROGRESS_SECONDS", "0.1")
    log = tmp_path / "run.log"
    ui.configure(log_file=str(log))
    try:
        monkeypatch.setattr(ui, "_console", Console(stderr=True, force_terminal=True, width=80))
        with ui.progress_bar("work", 4) as advance:
            advance(2)
            time.sleep(0.35)
            advance(2)
    finally:
        for h in logging.getLogger("mapqual").handlers:
            h.flush()
        ui.configure()
    text = log.read_text().splitlines()
    ours = [ln.split("mapqual.progress: ", 1)[1] for ln in text if " INFO mapqual.progress: " in ln]
    assert re.match(r"^work: 4/4 done in 0:00:0\d$", ours[-1]), text
    assert len(ours) >= 3 and all(ln.startswith("work: 2/4 (50%)") for ln in ours[:-1]), text
    err = capsys.readouterr().err
    assert "work: 2/4" not in err and "done in" not in err  # the screen has the bar only
