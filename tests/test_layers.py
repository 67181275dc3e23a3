"""The layers go one way: ``mapqual_cli`` -> ``mapqual`` (the Python API) -> ``formats`` -> ``core``.

Every import of every shipped module counts: top-level ones, the ones inside functions (there
to keep start-up fast, but still a dependency), and the "module" / "module:attribute" strings
of the lazy registries (``importlib.import_module`` targets); only imports under
``if TYPE_CHECKING:`` (annotations, never run) do not. A reversed edge, a cycle between
modules, or matplotlib outside the presentation packages fails here, naming file and line.
See CONTRIBUTING.md for the layer rules.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - the suite runs on 3.11+
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
# rank of each layer; an import may only go to the same or a lower rank
LAYERS = (("mapqual.core", 0), ("mapqual.formats", 1), ("mapqual", 2), ("mapqual_cli", 3))
# matplotlib draws only here (and formats.files.pictures, which saves a finished figure)
PRESENTATION = ("mapqual_cli.plots", "mapqual_cli.report", "mapqual.formats.files.pictures")
_MODULE_STRING = re.compile(r"^(mapqual|mapqual_cli)(\.\w+)*(:\w+)?$")


def _package_dirs() -> dict[str, Path]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {name: ROOT / folder for name, folder in config["package-dir"].items()}


def shipped_modules() -> dict[str, Path]:
    """Dotted name -> file of every module the wheel installs (from pyproject's package-dir)."""
    dirs = _package_dirs()
    modules: dict[str, Path] = {}
    for name, folder in sorted(dirs.items(), key=lambda kv: len(kv[0])):
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("").parts
            # a sub-folder mapped to another package is that package's, not this one's
            if any(
                path.is_relative_to(d) and d != folder and d.is_relative_to(folder) for d in dirs.values()
            ):
                continue
            parts = rel[:-1] if rel[-1] == "__init__" else rel
            modules[".".join((name, *parts))] = path
    return modules


def _docstring_ids(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


def _type_checking_ids(tree: ast.AST) -> set[int]:
    """Nodes under ``if TYPE_CHECKING:``: annotations only, never executed, so no dependency."""
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and (
            (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING")
            or (isinstance(node.test, ast.Attribute) and node.test.attr == "TYPE_CHECKING")
        ):
            for child in node.body:
                ids.update(id(n) for n in ast.walk(child))
    return ids


def _resolve(target: str, modules: dict[str, Path]) -> str | None:
    """The shipped module an import target names (``a.b.c`` may be module ``a.b`` + name ``c``)."""
    while target:
        if target in modules:
            return target
        target = target.rpartition(".")[0]
    return None


def import_edges(modules: dict[str, Path]) -> list[tuple[str, str, int, str]]:
    """(importer, imported, line, how) for every internal import and registry string."""
    edges = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), str(path))
        docstrings = _docstring_ids(tree)
        annotations_only = _type_checking_ids(tree)
        is_package = path.name == "__init__.py"
        for node in ast.walk(tree):
            targets: list[str] = []
            how = "import"
            if id(node) in annotations_only:
                continue
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name if is_package else name.rpartition(".")[0]
                    for _ in range(node.level - 1):
                        base = base.rpartition(".")[0]
                    module = f"{base}.{node.module}" if node.module else base
                else:
                    module = node.module or ""
                targets = [f"{module}.{alias.name}" for alias in node.names] + [module]
            elif (
                isinstance(node, ast.Constant)
                and isinstance(node.value, str)
                and id(node) not in docstrings
                and _MODULE_STRING.match(node.value)
            ):
                targets, how = [node.value.split(":")[0]], "string"
            for target in targets:
                hit = _resolve(target, modules)
                # `import a.b.c` also runs a and a.b: their __init__s, which must stay cheap
                if hit and hit != name and not name.startswith(hit + "."):
                    edges.append((name, hit, node.lineno, how))
    return sorted(set(edges))


def _rank(module: str) -> int:
    for prefix, rank in LAYERS:  # most specific first
        if module == prefix or module.startswith(prefix + "."):
            return rank
    raise AssertionError(f"{module}: in no layer")


def _cycles(edges) -> list[list[str]]:
    graph: dict[str, set[str]] = {}
    for a, b, _, _ in edges:
        graph.setdefault(a, set()).add(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


MODULES = shipped_modules()
EDGES = import_edges(MODULES)


def test_the_walk_sees_every_layer_and_both_kinds_of_import():
    # guards the test itself: an empty walk would pass every check below
    assert len(MODULES) > 80
    ranks = {_rank(m) for m in MODULES}
    assert {0, 1, 3} <= ranks
    assert any(how == "string" for *_, how in EDGES)
    assert any(how == "import" for *_, how in EDGES)


def test_layers_go_one_way():
    reversed_edges = [
        f"{MODULES[a].relative_to(ROOT)}:{line}: {a} -> {b} ({how})"
        for a, b, line, how in EDGES
        if _rank(b) > _rank(a)
    ]
    assert not reversed_edges, "imports against the layers:\n" + "\n".join(reversed_edges)


def test_no_import_cycles():
    cycles = _cycles(EDGES)
    assert not cycles, "modules that import each other (also inside functions):\n" + "\n".join(
        " <-> ".join(c) for c in cycles
    )


def test_matplotlib_only_in_presentation():
    outside = []
    for name, path in MODULES.items():
        if name.startswith(PRESENTATION):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            if any(n == "matplotlib" or n.startswith("matplotlib.") for n in names):
                outside.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not outside, "matplotlib outside mapqual_cli.plots / mapqual_cli.report:\n" + "\n".join(outside)


def test_the_checks_catch_a_reversed_edge_and_a_cycle():
    fake = [
        ("mapqual.core.a", "mapqual.formats.b", 1, "import"),
        ("mapqual.formats.b", "mapqual.core.a", 2, "import"),
    ]
    assert _rank(fake[0][1]) > _rank(fake[0][0])
    assert _cycles(fake) == [["mapqual.core.a", "mapqual.formats.b"]]
