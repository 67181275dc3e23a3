"""A Ctrl-C that native code swallowed, raised again at the next checkpoint.

Python runs a signal handler at the next bytecode of the main thread. During numba's
compilation that bytecode can be one of llvmlite's ctypes callbacks (the object cache's
notify/getbuffer hooks, run from inside LLVM): the handler's KeyboardInterrupt is raised there,
ctypes prints "Exception ignored on calling ctypes callback function" and carries on, and the
interrupt is lost — the command then went on compiling and running, or failed later with
numba's "no compiled object yet" RuntimeError. The command line's SIGINT handler therefore
also records the request (`request`); `check` raises KeyboardInterrupt once more wherever a
long loop reports progress, and the entry point treats any error after a request as the
interrupt it follows.
"""

from __future__ import annotations

_requested = False


def request() -> None:
    """Record a Ctrl-C (the SIGINT handler calls this before it raises KeyboardInterrupt)."""
    global _requested
    _requested = True


def requested() -> bool:
    """Whether a Ctrl-C arrived since the last `clear`."""
    return _requested


def clear() -> None:
    """Forget a request (the start of a command)."""
    global _requested
    _requested = False


def check() -> None:
    """Raise KeyboardInterrupt if a Ctrl-C arrived (cheap: call it at every progress step)."""
    if _requested:
        raise KeyboardInterrupt
