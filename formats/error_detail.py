"""The text of a library's exception for a one-line error message, never empty.

Readers wrap their libraries' failures as ``f"{path}: cannot read ...: {detail}"``; some
libraries raise with no message (``AssertionError()``, ``EOFError()``), which left the
line ending in nothing. `error_detail` then names the exception's type and where it was
raised, so the line still says what failed.
"""

from __future__ import annotations


def error_detail(err: BaseException) -> str:
    """``str(err)``; when that is empty, ``"<Type> raised without a message in <module>.<function>()"``."""
    text = str(err).strip()
    if text and text not in ("''", '""'):  # KeyError('') prints as ''
        return text
    where = ""
    tb = err.__traceback__
    if tb is not None:
        while tb.tb_next is not None:
            tb = tb.tb_next
        frame = tb.tb_frame
        where = f" in {frame.f_globals.get('__name__', '?')}.{frame.f_code.co_name}()"
    return f"{type(err).__name__} raised without a message{where}"


__all__ = ["error_detail"]
