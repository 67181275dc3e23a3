"""Click options whose defaults come from the library's configuration dataclasses.

One place for defaults: a command option that ends up in a field of a config dataclass
(`ExploreConfig`, `PlannerConfig`, `SensorGeometry`, `ExperimentConfig`, `IngestOptions`)
is declared with `config_option(Config, "field", "--flag", help=...)`, which reads the
default from the dataclass (its ``default`` or ``default_factory``), shows it in
``--help`` and, unless given, derives the click type (and ``nargs`` for tuples) from it.
Options that end up in a keyword of a Python API function instead (``mapqual.build_map``,
``viewpoint_stats``, ``plan_nbv``, ``evaluate``, ``degrade_study``) use
`api_option(func, "keyword", "--flag", ...)`, which reads the function's signature
(``build_map``'s own defaults are the mapper's, `mapqual.core.mapping.config`). Changing a
library default therefore changes the CLI's default and its help text too;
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

_UNSET: Any = object()  # "no default= given": take the dataclass field's
BBOX_METAVAR = "XMIN YMIN ZMIN XMAX YMAX ZMAX"


class ConfigOption(click.Option):
    """A click option bound to a field of a config dataclass, or to a keyword of an API
    function (``config``, ``field``): the error handler maps ``ConfigError(parameter=field)``
    to this option's flag by it, and tests/cli/test_options.py finds every such option by
    its class."""

    def __init__(self, *args, config: Any, field: str, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.config, self.field = config, field


def _field(config: type, name: str) -> dataclasses.Field:
    for f in dataclasses.fields(config):
        if f.name == name:
            return f
    raise TypeError(f"{config.__name__} has no field {name!r}")


def field_default(config: type, name: str) -> Any:
    """The default of field ``name`` of dataclass ``config`` (calling its ``default_factory``)."""
    f = _field(config, name)
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"{config.__name__}.{name} has no default")


def _number_type(annotation: Any, default: Any) -> type | None:
    """float or int from the field's annotation ("float", "int | None", ...), else from the default."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    parts = {p.strip() for p in text.split("|")} - {"None"}
    if parts in ({"float"}, {"int"}):
        return float if parts == {"float"} else int
    if isinstance(default, bool) or not isinstance(default, (int, float)):
        return None
    return type(default)


def _click_type(f: dataclasses.Field, default: Any) -> dict:
    """``type`` (and ``nargs`` for a tuple) of an option for field ``f``; {} when click's guess is right."""
    if isinstance(default, tuple) and default and all(isinstance(v, (int, float)) for v in default):
        kinds = {type(v) for v in default}
        return {"nargs": len(default), "type": float if float in kinds else int}
    if isinstance(default, (bool, str)):
        return {}
    kind = _number_type(f.type, default)
    return {"type": kind} if kind is not None else {}


def config_option(config: type, name: str, *param_decls: str, default: Any = _UNSET, **kwargs):
    """A `click.option` for field ``name`` of ``config``: default from the dataclass, shown in --help.

    ``param_decls`` are click's (``"--max-goals"``). ``default=`` overrides the dataclass
    default (a documented CLI difference); ``type`` and ``nargs`` are derived from the field
    unless given; ``show_default`` is on unless given.
    """
    f = _field(config, name)
    value = field_default(config, name) if default is _UNSET else default
    if not kwargs.get("is_flag"):
        derived = _click_type(f, field_default(config, name))
        if "type" not in kwargs and "type" in derived:
            kwargs["type"] = derived["type"]
        if "nargs" in derived:
            kwargs.setdefault("nargs", derived["nargs"])
    kwargs.setdefault("show_default", True)
    return click.option(*param_decls, default=value, cls=ConfigOption, config=config, field=name, **kwargs)


def signature_default(func, name: str) -> Any:
    """The default of keyword ``name`` of the API function ``func`` (``inspect.signature``)."""
    import inspect

    param = inspect.signature(func).parameters.get(name)
    if param is None or param.default is inspect.Parameter.empty:
        raise TypeError(f"{func.__qualname__} has no parameter {name!r} with a default")
    return param.default


def api_option(func, name: str, *param_decls: str, default: Any = _UNSET, **kwargs):
    """`config_option` for a keyword of a Python API function (``mapqual.plan_nbv(steps=1)``):
    the option's default is the function's (``default=`` overrides it: a documented CLI
    difference, listed in tests/cli/test_options.py), the error handler maps ``parameter=name``."""
    import inspect

    library = signature_default(func, name)
    default = library if default is _UNSET else default
    annotation = inspect.signature(func).parameters[name].annotation
    if not kwargs.get("is_flag") and "type" not in kwargs:
        kind = _number_type(annotation, library)
        if kind is not None:
            kwargs["type"] = kind
    kwargs.setdefault("show_default", True)
    return click.option(*param_decls, default=default, cls=ConfigOption, config=func, field=name, **kwargs)


def bbox_option(help: str, name: str = "bbox"):
    """The ``--bbox XMIN YMIN ZMIN XMAX YMAX ZMAX`` option (plan-nbv, explore, compare-policies, convert)."""
    return click.option("--bbox", name, nargs=6, type=float, default=None, metavar=BBOX_METAVAR, help=help)


def apply_options(fn, opts: list):
    """Apply click option decorators so that ``--help`` lists them in the order of ``opts``."""
    for opt in reversed(opts):
        fn = opt(fn)
    return fn
