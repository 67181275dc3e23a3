"""Terminal output shared by all commands: logging set-up, the rich console, progress bars, tables."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import threading
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

from mapqual.formats.files.pictures import (
    PICTURE_SUFFIXES,
)  # one list, shared with the writer and the ownership check

T = TypeVar("T")

_STATE: dict = {"quiet": False, "verbose": 0, "log_file": None}
_console = None


def configure(verbose: int = 0, quiet: bool = False, log_file: str | None = None) -> None:
    global _console
    _STATE.update(verbose=verbose, quiet=quiet, log_file=log_file)
    _console = None  # made again for this run: the terminal, COLUMNS and NO_COLOR may differ
    level = (
        logging.WARNING
        if quiet
        else (logging.DEBUG if verbose >= 2 else logging.INFO if verbose else logging.WARNING)
    )
    logger = logging.getLogger("mapqual")
    logger.setLevel(logging.DEBUG if log_file else level)
    logger.handlers.clear()
    from rich.logging import RichHandler

    h = RichHandler(console=_log_console(), show_path=False, markup=False)
    h.setLevel(level)
    h.addFilter(lambda record: record.name != PROGRESS_LOGGER)  # on the screen: the bar or `_Lines`
    logger.addHandler(h)
    if log_file:
        _check_log_file(log_file)
        fh = logging.FileHandler(log_file)
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logger.addHandler(fh)


_LOG_LINE = re.compile(rb"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} (DEBUG|INFO|WARNING|ERROR|CRITICAL) mapqual")


def _check_log_file(path) -> None:
    """--log-file appends: only to a new or empty file, or to a log mapqual wrote (its first
    line says so), never to someone's data."""
    from pathlib import Path

    from mapqual.core.base.errors import ConfigError

    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"--log-file {p}: is a folder; expected a file name")
    if not p.is_file() or p.stat().st_size == 0:
        return
    with open(p, "rb") as fh:
        head = fh.read(200)
    if not _LOG_LINE.match(head):
        raise ConfigError(
            f"--log-file {p}: exists and is not a mapqual log; refusing to append to it (choose another file)"
        )


WIDE = 1000  # columns of the console when stderr is not a terminal (a log file, a pipe, CI)


def console():
    """The shared rich console (stderr, so stdout stays clean for --json). Not on a terminal and
    without ``COLUMNS``, it is `WIDE` columns wide, so a table in a log file or CI output keeps
    its rows whole instead of being cut to rich's default of 80 columns (tables and progress
    bars take only the width they need). Colour follows rich's rules, which honour ``NO_COLOR``."""
    global _console
    if _console is None:
        from rich.console import Console

        _console = Console(stderr=True)
        if not _console.is_terminal and not os.environ.get("COLUMNS", "").isdigit():
            _console = Console(stderr=True, width=WIDE)
    return _console


def _log_console():
    """The console of log lines: the shared one on a terminal (the lines and a progress bar
    share the screen); otherwise one of the usual width, as rich pads each log line to the full
    width of its console."""
    shared = console()
    if shared.is_terminal or shared.width != WIDE:
        return shared
    from rich.console import Console

    return Console(stderr=True)


def rule(title: str) -> None:
    """A titled line across the console (at most 100 columns: not across a `WIDE` log)."""
    from rich.rule import Rule

    shared = console()
    shared.print(Rule(title), width=min(shared.width, 100))


def color() -> bool | None:
    """``color`` for click.secho: False when ``NO_COLOR`` is set to a non-empty value
    (https://no-color.org), else None (click's own choice: colour on a terminal only)."""
    return False if os.environ.get("NO_COLOR", "") else None


def secho(text: str, fg: str) -> None:
    """One coloured line on stderr (the error and warning lines), plain with ``NO_COLOR``."""
    import click

    click.secho(text, fg=fg, err=True, color=color())


def quiet() -> bool:
    return bool(_STATE["quiet"])


PROGRESS_LOGGER = "mapqual.progress"  # the plain progress lines' logger (a --log-file gets them)
PROGRESS_SECONDS = 30.0  # seconds between two plain progress lines (MAPQUAL_PROGRESS_SECONDS sets it)


def progress_seconds() -> float:
    """Seconds between two plain progress lines: ``MAPQUAL_PROGRESS_SECONDS`` if it is a
    positive number, else `PROGRESS_SECONDS`."""
    try:
        v = float(os.environ.get("MAPQUAL_PROGRESS_SECONDS", ""))
    except ValueError:
        return PROGRESS_SECONDS
    return v if math.isfinite(v) and v > 0 else PROGRESS_SECONDS


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class _Lines:
    """Progress as plain lines, for a console that is not a terminal (a batch job, a pipe, CI:
    rich's bar would print only once, at the end) and for ``--log-file``: one line every
    `progress_seconds` from a background thread — also while nothing advances, so a log
    shows the run is alive — and one when it ends (none after an error, whose line then
    stands alone, as after a dropped bar; none at the start, so a short run prints one
    line). ``echo``: print them on the console (else to the log only)."""

    def __init__(self, description: str, total: int | None, echo: bool) -> None:
        self.description, self.total, self.echo = description, total, echo
        self.done = 0
        self.t0 = time.monotonic()
        self.t_end: float | None = None  # when `stop` was called
        self._closed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mapqual-progress", daemon=True)
        self._thread.start()

    def advance(self, n: int = 1) -> None:
        self.done += n

    def line(self, final: bool = False) -> str:
        elapsed = (self.t_end if self.t_end is not None else time.monotonic()) - self.t0
        if final:
            count = f"{self.done}/{self.total}" if self.total is not None else f"{self.done}"
            return f"{self.description}: {count} done in {_clock(elapsed)}"
        if self.total is None:
            return f"{self.description}: {self.done}, {_clock(elapsed)} elapsed"
        pct = 100.0 * self.done / self.total if self.total else 100.0
        text = f"{self.description}: {self.done}/{self.total} ({pct:.0f}%), {_clock(elapsed)} elapsed"
        if 0 < self.done < self.total:
            text += f", about {_clock(elapsed * (self.total - self.done) / self.done)} left"
        return text

    def _emit(self, final: bool = False) -> None:
        text = self.line(final)
        if self.echo:
            console().print(text, markup=False, highlight=False, soft_wrap=True)
        logging.getLogger(PROGRESS_LOGGER).info(text)

    def _run(self) -> None:
        while not self._stop.wait(progress_seconds()):
            self._emit()

    def stop(self) -> None:
        """No more periodic lines (the loop ended; its last line is `close`'s)."""
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join()
            self.t_end = time.monotonic()

    def close(self, ok: bool) -> None:
        """Stop; with ``ok``, print the last line (once)."""
        if self._closed:
            return
        self._closed = True
        self.stop()
        if ok:
            self._emit(final=True)


def _lines(description: str, total: int | None) -> _Lines | None:
    """Plain progress lines (`_Lines`) when the console is not a terminal (printed) or a
    ``--log-file`` is written (to the log only); else None (rich's bar alone)."""
    if not console().is_terminal:
        return _Lines(description, total, echo=True)
    if _STATE.get("log_file"):
        return _Lines(description, total, echo=False)
    return None


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate with a rich progress bar (none with --quiet; plain lines when not a terminal, `_Lines`)."""
    if quiet():
        yield from items
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    if total is None:
        try:
            total = len(items)  # type: ignore[arg-type]
        except TypeError:
            total = None
    lines = _lines(description, total)
    if lines is not None and lines.echo:  # not a terminal: plain lines only
        ok = False
        try:
            for item in items:
                yield item
                lines.advance()
            ok = True
        finally:
            lines.close(ok)
        return
    with Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console(),
        transient=False,
    ) as progress:
        task = progress.add_task(description, total=total)
        try:
            for item in items:
                yield item
                progress.advance(task)
                if lines is not None:  # a terminal and a --log-file: the lines go to the log
                    lines.advance()
        except BaseException:
            _drop(progress)
            if lines is not None:
                lines.close(False)
            raise
    if lines is not None:
        lines.close(True)


def _drop(progress) -> None:
    """On an error: remove the bar (one red line follows, not a half bar) and skip the empty
    line rich's Progress prints on leaving when the console is not interactive."""
    progress.live.transient = True
    progress.live.stop()
    progress.disable = True


@contextlib.contextmanager
def progress_bar(description: str, total: int | None):
    """Context manager yielding ``advance(n=1)`` for loops that are not simple iterables."""
    from mapqual.core.base import interrupt

    if quiet():
        yield lambda n=1: interrupt.check()  # a Ctrl-C that native code swallowed stops here
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    lines = _lines(description, total)
    if lines is not None and lines.echo:  # not a terminal: plain lines only
        ok = False
        try:
            step = lines.advance

            def advance_lines(n=1) -> None:
                interrupt.check()
                step(n)

            yield advance_lines
            ok = True
        finally:
            lines.close(ok)
        return
    with Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console(),
    ) as progress:
        task = progress.add_task(description, total=total)

        def advance(n=1) -> None:
            interrupt.check()
            progress.advance(task, n)
            if lines is not None:  # a terminal and a --log-file: the lines go to the log
                lines.advance(n)

        try:
            yield advance
        except BaseException:
            _drop(progress)
            if lines is not None:
                lines.close(False)
            raise
        if lines is not None:
            lines.close(True)


@contextlib.contextmanager
def api_progress():
    """Context manager yielding a ``progress(stage, done, total)`` callback for the `mapqual`
    API: one bar per stage, as `track` draws it (a stage's repeated last report ends the bar,
    which is printed when a new stage starts or the block ends; an error in the block removes
    the last bar, ended or not, so no bar stands above the error line: a check after a loop,
    such as build-map's points beyond the key range, fails without a full bar before it).
    Without a terminal, plain lines (`_Lines`) instead, their last one printed when the bar
    would be."""
    if quiet():
        yield lambda stage, done, total: None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    cur: dict = {}  # the stage: its rich bar (None when not a terminal) and plain lines (`_lines`)

    def close() -> None:
        if cur:
            if cur["bar"] is not None:
                cur["bar"].stop()
            if cur["lines"] is not None:
                cur["lines"].close(True)
            cur.clear()

    def progress(stage: str, done: int, total: int | None) -> None:
        if cur.get("stage") == stage and done == cur["done"]:  # the stage's end: printed later
            if not cur.get("ended"):
                if cur["bar"] is not None:
                    cur["bar"].stop_task(cur["task"])  # its elapsed time stops
                if cur["lines"] is not None:
                    cur["lines"].stop()  # its last line: printed later, as the bar
            cur["ended"] = True
            return
        if cur.get("stage") != stage or cur.get("ended"):
            close()
            lines = _lines(stage, total)
            bar, task = None, None
            if lines is None or not lines.echo:
                bar = Progress(
                    TextColumn("[progress.description]{task.description}"),
                    BarColumn(),
                    MofNCompleteColumn(),
                    TimeElapsedColumn(),
                    TimeRemainingColumn(),
                    console=console(),
                )
                bar.start()
                task = bar.add_task(stage, total=total)
            cur.update(stage=stage, bar=bar, task=task, lines=lines, done=0)
        if cur["bar"] is not None:
            cur["bar"].advance(cur["task"], done - cur["done"])
        if cur["lines"] is not None:
            cur["lines"].advance(done - cur["done"])
        cur["done"] = done

    try:
        yield progress
    except BaseException:
        if cur:
            if cur["bar"] is not None:
                _drop(cur["bar"])
            if cur["lines"] is not None:
                cur["lines"].close(False)
            cur.clear()
        raise
    close()


def check_picture_path(path, option: str) -> None:
    """ConfigError unless ``path`` names a picture format matplotlib writes and a folder that
    exists or can be made (made now). Commands call it before their work so a picture
    cannot fail after the main output is written."""
    from pathlib import Path

    from mapqual.core.base.errors import ConfigError

    p = Path(path)
    if p.suffix.lower() not in PICTURE_SUFFIXES:
        raise ConfigError(
            f"{option} {p}: unsupported picture suffix {p.suffix or '(none)'!r}; expected one of "
            f"{', '.join(PICTURE_SUFFIXES)}"
        )
    check_output_place(p, option)
    from mapqual.formats.files.ownership import check_replaceable

    check_replaceable(p, option, "mapqual-picture")


def save_picture(fig, path, software: str = "mapqual", description: str | None = None, **savefig_kw):
    """Write a matplotlib figure atomically in the format its suffix names (one of
    `PICTURE_SUFFIXES`), saying what produced it in that format's metadata fields
    (`mapqual.formats.files.pictures.save_figure`: by default the running command's provenance).
    Returns ``path``."""
    from mapqual.formats.files.pictures import save_figure

    return save_figure(fig, path, software, description, **savefig_kw)


def _read_by_folder_input(folder, target) -> bool:
    """Whether a file written at ``target`` inside the input folder ``folder`` would change
    what the folder holds as an input: anything in a ROS 2 bag folder or a world folder's own
    files, a cloud file in a folder of clouds."""
    from pathlib import Path

    from mapqual.formats.products.world_folder import WORLD_FILES
    from mapqual.formats.sources.folder_source import CLOUD_FILE_SUFFIXES

    folder, target = Path(folder), Path(target)
    if (folder / "metadata.yaml").is_file():
        return True
    if (folder / "world.json").is_file():
        return target.parent == folder and target.name in WORLD_FILES
    return target.suffix.lower() in (*CLOUD_FILE_SUFFIXES, ".tum", ".txt")  # clouds, and their poses


def check_output_place(path, option: str, shown=None, inputs=()) -> None:
    """ConfigError unless the folder of output file ``path`` exists or can be made (made now)
    and is writable, and ``path`` is not a folder: checked before a command's work, so a long
    build does not end in "cannot write". Also refused: an output that is one of the run's
    ``inputs`` (or holds one, or lies inside an input folder where that input would read it:
    `_read_by_folder_input`), and an output inside another command's result folder (it would be
    lost when that folder is replaced, and would spoil it). ``shown``: the name the messages
    give (default ``path``), e.g. a bag whose folder is checked through a file written beside
    it."""
    import json
    import os
    from pathlib import Path

    from mapqual.core.base.errors import ConfigError
    from mapqual.formats.files.atomic import RESULT_MANIFEST
    from mapqual.formats.files.folder_lock import make_output_folder

    p = Path(path)
    name = p if shown is None else shown
    target = Path(name).resolve()
    for item in inputs:
        if item is None:
            continue
        q = Path(item).resolve()
        if target == q or target in q.parents or (q in target.parents and _read_by_folder_input(q, target)):
            raise ConfigError(
                f"{option} {name}: {'is' if target == q else 'overlaps'} an input of this run ({item}); "
                "choose another output"
            )
    for folder in [target.parent, *target.parent.parents]:
        manifest = folder / RESULT_MANIFEST
        if manifest.is_file():
            try:
                cmd = json.loads(manifest.read_text()).get("command")
            except (OSError, ValueError, AttributeError):
                cmd = None
            raise ConfigError(
                f"{option} {name}: lies inside {folder}, a result folder of "
                f"{f'`mapqual {cmd}`' if isinstance(cmd, str) else 'mapqual'}; write it elsewhere"
            )
    if p.is_dir():
        raise ConfigError(f"{option} {name}: is a folder; expected a file name")
    try:
        make_output_folder(p.parent)
    except OSError as err:
        raise ConfigError(f"{option} {name}: cannot make its folder ({err.strerror or err})") from None
    if not os.access(p.parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {name}: {p.parent} is not a writable folder")


def span(lo, hi) -> str:
    """``"x y z a..b c..d e..f m"``: a box's extent for messages (`mapqual.inputs.span`)."""
    from mapqual.inputs import span as box_span

    return box_span(lo, hi)


def warn(text: str) -> None:
    """One yellow ``mapqual: warning: ...`` line on stderr (also with --quiet), logged too."""
    logging.getLogger("mapqual").debug("warning: %s", text)
    secho(f"mapqual: warning: {text}", "yellow")


def note(text: str) -> None:
    """One line of information after a result (skipped with --quiet)."""
    if not quiet():
        console().print(text, markup=False, highlight=False)


class Value:
    """A table cell shown as ``text`` and given as ``value`` in ``--json`` (a number stays a
    number there, at full precision). ``key``: its JSON key, instead of the one made from the
    row's label and ``unit`` (`json_key`)."""

    def __init__(self, value, text: str | None = None, key: str | None = None, unit: str = "") -> None:
        self.value, self.text, self.key, self.unit = value, text, key, unit

    def __str__(self) -> str:
        return str(self.value) if self.text is None else self.text


def num(value, spec: str = "", unit: str = "", key: str | None = None) -> Value:
    """A number cell: shown formatted (``spec``, e.g. ``","`` or ``".2f"``, then `` unit``), in
    ``--json`` the number itself, under a key that ends in the unit (``"time"`` with unit ``s``
    -> ``time_s``)."""
    return Value(value, format(value, spec) + (f" {unit}" if unit else ""), key, unit)


def json_key(label: str, unit: str = "") -> str:
    """A label as a JSON key: lower case ASCII, words joined by ``_`` (``"R² test"`` -> ``r2_test``,
    ``"time (s)"`` -> ``time_s``), with the unit appended when the label does not end in it."""
    import unicodedata

    plain = unicodedata.normalize("NFKD", str(label)).lower()  # "R² test" -> "r2 test"
    key = re.sub(r"[^0-9a-z]+", "_", plain).strip("_") or "value"
    u = re.sub(r"[^0-9a-z]+", "_", unit.lower()).strip("_")
    return f"{key}_{u}" if u and not key.endswith(u) else key


def json_value(v):
    """``v`` as plain JSON data: numpy scalars and arrays as numbers and lists, paths as strings,
    NaN and infinities as null (JSON has no such numbers), `Value` as its value."""
    if isinstance(v, Value):
        return json_value(v.value)
    if isinstance(v, dict):
        return {str(k): json_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [json_value(x) for x in v]
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if hasattr(v, "tolist"):  # numpy scalar or array
        return json_value(v.tolist())
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    return str(v)


# One summary per running command (a stack: `mapqual demo` runs commands inside itself).
_SUMMARIES: list[dict] = []
_CAPTURED: list[list[dict]] = []  # see `capture_summaries`


def _drop_item(stack: list, item) -> None:
    """Remove ``item`` itself from ``stack`` (not an equal one: list.remove compares by ==)."""
    for i in range(len(stack) - 1, -1, -1):
        if stack[i] is item:
            del stack[i]
            return


@contextlib.contextmanager
def capture_summaries():
    """Yield a list that receives the JSON summaries of the commands run inside the block
    (instead of stdout): how ``mapqual demo --json`` keeps each step's summary."""
    got: list[dict] = []
    _CAPTURED.append(got)
    try:
        yield got
    finally:
        _drop_item(_CAPTURED, got)


@contextlib.contextmanager
def command_summary(command: str, as_json: bool, outputs=()):
    """The summary of one command run: `summary_table` and `result` fill it; with ``as_json``
    the tables are not drawn and, when the command ends without an error, the summary is
    printed as one JSON object on stdout (``command``, ``mapqual_version``, ``outputs`` and
    the tables' rows), the only thing mapqual prints on stdout."""
    rec: dict = {"json": as_json, "fields": {}, "outputs": []}
    _SUMMARIES.append(rec)
    try:
        yield rec
    finally:
        _drop_item(_SUMMARIES, rec)
    if as_json:
        import click

        from mapqual.core._version import __version__

        listed = [os.fspath(p) for p in [*outputs, *rec["outputs"]] if p is not None]
        out = {
            "command": command,
            "mapqual_version": __version__,
            "outputs": [p for i, p in enumerate(listed) if p not in listed[:i] and os.path.exists(p)],
        }
        for k, v in rec["fields"].items():
            out.setdefault(k, v)
        if _CAPTURED:
            _CAPTURED[-1].append(json_value(out))
        else:
            click.echo(json.dumps(json_value(out), ensure_ascii=False))


def json_mode() -> bool:
    """Whether the running command prints its summary as JSON (``--json``)."""
    return bool(_SUMMARIES and _SUMMARIES[-1]["json"])


def result(outputs=(), **fields) -> None:
    """Add ``fields`` (and written ``outputs``) to the running command's JSON summary only."""
    if _SUMMARIES:
        _SUMMARIES[-1]["fields"].update(fields)
        _SUMMARIES[-1]["outputs"].extend(outputs)


def summary_table(
    title: str,
    rows: Iterable[tuple],
    headers: tuple[str, ...] = ("", ""),
    key: str | None = None,
    outputs=(),
) -> None:
    """Print a two-or-more column rich table to the console (skipped with --quiet); cells may be
    `Value` (see `num`). With ``--json`` nothing is drawn: a table without headers (label,
    value) adds one field per row to the command's JSON summary (`json_key` of the label, or
    the cell's own key), a table with headers adds the list of its rows as objects (keys from
    the headers) under ``key``; ``outputs`` (files written) join its ``outputs``."""
    rows = [tuple(r) for r in rows]
    if _SUMMARIES:
        _SUMMARIES[-1]["outputs"].extend(outputs)
    if json_mode():
        fields = _SUMMARIES[-1]["fields"]
        if not any(headers):
            for label, cell, *_ in rows:
                k = cell.key if isinstance(cell, Value) and cell.key else None
                fields[k or json_key(label, getattr(cell, "unit", ""))] = json_value(cell)
        else:
            names = [json_key(h) for h in headers]
            fields[key or "rows"] = [{n: json_value(c) for n, c in zip(names, r, strict=False)} for r in rows]
        return
    if quiet():
        return
    from rich.table import Table

    # as wide as its title's longest line (a title is wrapped to the width of its table)
    wide = max((len(line) for line in title.splitlines()), default=0)
    table = Table(title=title, show_header=any(headers), min_width=min(wide, console().width))
    for h in headers:
        table.add_column(h)
    for row in rows:
        table.add_row(*[str(c) for c in row])
    console().print(table)
