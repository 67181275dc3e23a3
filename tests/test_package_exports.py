"""Each subpackage's ``__init__`` says what it is and exports its public names, lazily.

Every exported name must resolve to the object its module defines (a renamed or moved
function fails here), and importing a package must not import its modules (so that
``mapqual --help`` and the light modules stay fast).
"""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest
from test_layers import MODULES

# the subpackages (the API package `mapqual` has its own tests: tests/test_api.py)
PACKAGES = sorted(
    name
    for name, path in MODULES.items()
    if path.name == "__init__.py" and "_EXPORTS" in path.read_text() and name != "mapqual"
)


def test_every_subpackage_has_a_docstring_and_exports():
    subpackages = [n for n, p in MODULES.items() if p.name == "__init__.py" and n.count(".") >= 1]
    assert len(PACKAGES) >= 15
    for name in subpackages:
        doc = importlib.import_module(name).__doc__
        assert doc and len(doc.strip().splitlines()) >= 2, f"{name}: no two-line docstring"


@pytest.mark.parametrize("package", PACKAGES)
def test_exports_resolve_to_their_modules(package):
    pkg = importlib.import_module(package)
    assert pkg.__all__, package
    for name in pkg.__all__:
        obj = getattr(pkg, name)
        module = importlib.import_module(f"{package}.{pkg._EXPORTS[name]}")
        assert getattr(module, name) is obj
    with pytest.raises(AttributeError):
        pkg.no_such_name  # noqa: B018


def test_importing_a_package_imports_none_of_its_modules():
    code = (
        "import sys\n"
        f"for p in {PACKAGES!r}:\n"
        "    __import__(p)\n"
        f"loaded = sorted(m for m in sys.modules if m.startswith(tuple(p + '.' for p in {PACKAGES!r})))\n"
        "assert not loaded, loaded\n"
        "assert 'numba' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
