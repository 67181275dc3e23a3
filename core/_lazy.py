"""Lazy exports for package ``__init__`` files (PEP 562): names load from their modules on use.

Each subpackage lists its public names as ``{name: module}`` and calls `lazy_exports`, so
importing a package (or one of its light modules) never imports the heavy ones (numba,
open3d, scipy) behind its other names.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(
    package: str, exports: dict[str, str]
) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` whose names live in ``package.<module>``."""
    namespace = vars(importlib.import_module(package))

    def __getattr__(name: str) -> object:
        if name in exports:
            value = getattr(importlib.import_module(f"{package}.{exports[name]}"), name)
            namespace[name] = value  # later lookups skip this function
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
