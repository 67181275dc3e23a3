"""Terminal output shared by all commands: logging set-up, the rich console, progress bars, tables."""

from __future__ import annotations

import contextlib
import logging
import re
from collections.abc import Iterable, Iterator
from typing import TypeVar

from mapqual.formats.files.pictures import (
    PICTURE_SUFFIXES,
)  # one list, shared with the writer and the ownership check

T = TypeVar("T")

_STATE = {"quiet": False, "verbose": 0}
_console = None


def configure(verbose: int = 0, quiet: bool = False, log_file: str | None = None) -> None:
    _STATE.update(verbose=verbose, quiet=quiet)
    level = (
        logging.WARNING
        if quiet
        else (logging.DEBUG if verbose >= 2 else logging.INFO if verbose else logging.WARNING)
    )
    logger = logging.getLogger("mapqual")
    logger.setLevel(logging.DEBUG if log_file else level)
    logger.handlers.clear()
    from rich.logging import RichHandler

    h = RichHandler(console=console(), show_path=False, markup=False)
    h.setLevel(level)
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


def console():
    """The shared rich console (stderr, so stdout stays clean for --json)."""
    global _console
    if _console is None:
        from rich.console import Console

        _console = Console(stderr=True)
    return _console


def quiet() -> bool:
    return bool(_STATE["quiet"])


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate with a rich progress bar (hidden with --quiet or when not a terminal-less run)."""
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
        except BaseException:
            _drop(progress)
            raise


def _drop(progress) -> None:
    """On an error: remove the bar (one red line follows, not a half bar) and skip the empty
    line rich's Progress prints on leaving when the console is not interactive."""
    progress.live.transient = True
    progress.live.stop()
    progress.disable = True


@contextlib.contextmanager
def progress_bar(description: str, total: int | None):
    """Context manager yielding ``advance(n=1)`` for loops that are not simple iterables."""
    if quiet():
        yield lambda n=1: None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console(),
    ) as progress:
        task = progress.add_task(description, total=total)
        try:
            yield lambda n=1: progress.advance(task, n)
        except BaseException:
            _drop(progress)
            raise


@contextlib.contextmanager
def api_progress():
    """Context manager yielding a ``progress(stage, done, total)`` callback for the `mapqual`
    API: one bar per stage, as `track` draws it (a stage's repeated last report ends the bar,
    which is printed when a new stage starts or the block ends; an error in the block removes
    the last bar, ended or not, so no bar stands above the error line: a check after a loop,
    such as build-map's points beyond the key range, fails without a full bar before it)."""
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

    cur: dict = {}

    def close() -> None:
        if cur:
            cur.pop("bar").stop()
            cur.clear()

    def progress(stage: str, done: int, total: int | None) -> None:
        if cur.get("stage") == stage and done == cur["done"]:  # the stage's end: printed later
            if not cur.get("ended"):
                cur["bar"].stop_task(cur["task"])  # its elapsed time stops
            cur["ended"] = True
            return
        if cur.get("stage") != stage or cur.get("ended"):
            close()
            bar = Progress(
                TextColumn("[progress.description]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=console(),
            )
            bar.start()
            cur.update(stage=stage, bar=bar, task=bar.add_task(stage, total=total), done=0)
        cur["bar"].advance(cur["task"], done - cur["done"])
        cur["done"] = done

    try:
        yield progress
    except BaseException:
        if cur:
            _drop(cur["bar"])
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
        p.parent.mkdir(parents=True, exist_ok=True)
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
    import click

    logging.getLogger("mapqual").debug("warning: %s", text)
    click.secho(f"mapqual: warning: {text}", fg="yellow", err=True)


def note(text: str) -> None:
    """One line of information after a result (skipped with --quiet)."""
    if not quiet():
        console().print(text, markup=False, highlight=False)


def summary_table(title: str, rows: Iterable[tuple], headers: tuple[str, ...] = ("", "")) -> None:
    """Print a two-or-more column rich table to the console (skipped with --quiet)."""
    if quiet():
        return
    from rich.table import Table

    table = Table(title=title, show_header=any(headers))
    for h in headers:
        table.add_column(h)
    for row in rows:
        table.add_row(*[str(c) for c in row])
    console().print(table)
