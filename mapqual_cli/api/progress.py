"""Progress and warnings of one API call, without printing.

Every `mapqual` function takes two optional callbacks: ``progress(stage, done, total)``
(a stage's description, items done so far, items in all or None; a stage's last report is
repeated once when the stage ends) and ``on_warning(text)`` (one sentence). The CLI turns
them into rich progress bars and yellow warning lines; a notebook may pass ``print``-like
functions or nothing. Warnings are also kept in the result a function returns, so nothing
is lost when no callback is given.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

from mapqual.core.base import interrupt

T = TypeVar("T")

ProgressFn = Callable[[str, int, "int | None"], None]
WarnFn = Callable[[str], None]


class Reporter:
    """Collects an API call's warnings and forwards them, and its progress, to the caller."""

    def __init__(self, progress: ProgressFn | None = None, on_warning: WarnFn | None = None) -> None:
        self.progress = progress
        self.on_warning = on_warning
        self.warnings: list[str] = []

    def warn(self, text: str) -> None:
        self.warnings.append(text)
        if self.on_warning is not None:
            self.on_warning(text)

    def stage(self, description: str, total: int | None) -> Callable[..., None]:
        """Start a stage (reported at 0 done); returns ``advance(n=1)``."""
        done = [0]
        if self.progress is not None:
            self.progress(description, 0, total)

        def advance(n: int = 1) -> None:
            interrupt.check()  # a Ctrl-C that native code swallowed stops here
            if n and self.progress is not None:
                done[0] += int(n)
                self.progress(description, done[0], total)

        advance.done = done  # type: ignore[attr-defined]
        return advance

    def end(self, description: str, advance: Callable[..., None], total: int | None) -> None:
        """End a stage: its last report once more."""
        if self.progress is not None:
            self.progress(description, advance.done[0], total)  # type: ignore[attr-defined]

    def track(self, items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
        """Iterate ``items``, reporting one step per item."""
        if total is None:
            try:
                total = len(items)  # type: ignore[arg-type]
            except TypeError:
                total = None
        advance = self.stage(description, total)
        for item in items:
            yield item
            advance()
        self.end(description, advance, total)
