"""Click options whose defaults come from the library's configuration dataclasses.

One place for defaults: a command option that ends up in a field of a config dataclass
(`ExploreConfig`, `PlannerConfig`, `SensorGeometry`, `ExperimentConfig`, `IngestOptions`)
is declared with `config_option(Config, "field", "--flag", help=...)`, which reads the
default from the dataclass (its ``default`` or ``default_factory``), shows it in
``--help`` and, unless given, derives the click type (and ``nargs`` for tuples) from it.
Changing a library default therefore changes the CLI's default and its help text too;
tests/cli/test_options.py checks every such option.

Where the CLI deliberately differs from the library (``--alpha`` stays unset so the run
records ``alpha: null`` and the planner keeps its own weight), pass ``default=`` explicitly;
that override is then visible at the call site.

Messages follow the same split: library code raises ``ConfigError("{parameter} must be ...",
parameter="field")``; the CLI's error handler (`mapqual_cli.main`) writes the command's flag
in place of ``{parameter}``, the Python API the parameter's name.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import click

_UNSET: Any = object()
BBOX_METAVAR = "XMIN YMIN ZMIN XMAX YMAX ZMAX"


def field_default(config: type, name: str) -> Any:
    """The default of field ``name`` of dataclass ``config`` (calling its ``default_factory``)."""
    for f in dataclasses.fields(config):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            raise TypeError(f"{config.__name__}.{name} has no default")
    raise TypeError(f"{config.__name__} has no field {name!r}")


def _click_type(default: Any) -> dict:
    """``type`` (and ``nargs``) of an option whose default is ``default``; {} when click's own guess is right."""
    if isinstance(default, bool) or default is None or isinstance(default, str):
        return {}
    if isinstance(default, (int, float)):
        return {"type": type(default)}
    if isinstance(default, tuple) and default and all(isinstance(v, (int, float)) for v in default):
        kinds = {type(v) for v in default}
        return {"nargs": len(default), "type": float if float in kinds else int}
    return {}


def config_option(config: type, name: str, *param_decls: str, default: Any = _UNSET, **kwargs):
    """A `click.option` for field ``name`` of ``config``: default from the dataclass, shown in --help.

    ``param_decls`` are click's (``"--max-goals"``; the parameter name is the field name
    unless a declaration says otherwise). ``default=`` overrides the dataclass default (a
    documented CLI difference); ``type``/``nargs`` are derived from the default unless given.
    """
    value = field_default(config, name) if default is _UNSET else default
    for key, val in _click_type(value).items():
        if key not in kwargs and not kwargs.get("is_flag") and "type" not in kwargs:
            kwargs[key] = val
    kwargs.setdefault("show_default", True)
    if not any(d.isidentifier() for d in param_decls):
        param_decls = (*param_decls, name)  # the keyword the command receives is the field's name
    opt = click.option(*param_decls, default=value, **kwargs)
    return opt


def bbox_option(help: str, name: str = "bbox"):
    """The ``--bbox XMIN YMIN ZMIN XMAX YMAX ZMAX`` option (plan-nbv, explore, compare-policies, convert)."""
    return click.option(
        "--bbox", name, nargs=6, type=float, default=None, metavar=BBOX_METAVAR, help=help
    )


def apply_options(fn, opts: list):
    """Apply click option decorators so that ``--help`` lists them in the order of ``opts``."""
    for opt in reversed(opts):
        fn = opt(fn)
    return fn
