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


def rosbag2_version_option(what: str):
    """``--rosbag2-version 8|9`` for a command writing a ROS 2 bag (``what``: which one); the
    default and the versions are the bag writer's (`mapqual.formats.recordings.bag_versions`)."""
    from mapqual.formats.recordings.bag_versions import DEFAULT_ROSBAG2_VERSION, ROSBAG2_VERSIONS

    return click.option(
        "--rosbag2-version",
        "rosbag2_version",
        type=click.Choice([str(v) for v in ROSBAG2_VERSIONS]),
        default=str(DEFAULT_ROSBAG2_VERSION),
        show_default=True,
        callback=lambda ctx, param, value: int(value),
        help=f"rosbag2 format version of {what}: 8 is what ROS 2 Humble reads (Jazzy and later read "
        "it too); 9 is Jazzy's own, which Humble cannot read.",
    )


# ----------------------------------------------------------------------------- --config FILE
CONFIG_FILE = "config.yaml"  # the resolved configuration, written in the result folder
_NOT_CONFIG = ("config_file", "json_output")  # options that are not part of a run's configuration


def _config_key(param: click.Parameter) -> str:
    """A parameter's key in a config file: its long flag with underscores (``--max-goals`` ->
    ``max_goals``, ``--world`` -> ``world``), an argument's name."""
    long = next((o for o in getattr(param, "opts", []) if o.startswith("--")), None)
    return long[2:].replace("-", "_") if long and isinstance(param, click.Option) else str(param.name)


def _config_params(command: click.Command) -> dict[str, click.Parameter]:
    """Key -> parameter, by flag (`_config_key`) and by the parameter's own name."""
    out: dict[str, click.Parameter] = {}
    for p in command.params:
        if p.name in _NOT_CONFIG or p.name is None or getattr(p, "is_eager", False):
            continue
        out.setdefault(_config_key(p), p)
        out.setdefault(p.name, p)
    return out


def _negated(command: click.Command) -> dict[str, click.Parameter]:
    """Key -> boolean flag, by the flag's off switch (``--no-plots`` -> ``no_plots``)."""
    return {
        o[2:].replace("-", "_"): p
        for p in command.params
        if isinstance(p, click.Option) and p.name not in _NOT_CONFIG
        for o in p.secondary_opts
        if o.startswith("--")
    }


def _load_config_file(ctx: click.Context, param: click.Parameter, value) -> None:
    """``--config FILE``: its keys become the command's defaults (``ctx.default_map``), so
    flags given on the command line still win."""
    if value is None:
        return
    from pathlib import Path

    from mapqual.core.base.errors import ConfigError
    from mapqual.core.base.textio import read_yaml_file

    data = read_yaml_file(value, "--config file", ConfigError)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"--config {value}: expected a mapping of option names to values, got {type(data).__name__}"
        )
    params, negated = _config_params(ctx.command), _negated(ctx.command)
    defaults: dict[str, Any] = {}
    for key, v in data.items():
        p = params.get(str(key).replace("-", "_"))
        if p is None and str(key).replace("-", "_") in negated and isinstance(v, bool):
            p, v = negated[str(key).replace("-", "_")], not v  # no_plots: true == plots: false
        if p is None:
            known = ", ".join(sorted({_config_key(q) for q in params.values()}))
            raise ConfigError(f"--config {value}: unknown key {key!r}; mapqual {ctx.info_name} takes {known}")
        if (getattr(p, "multiple", False) or p.nargs == -1) and isinstance(v, (str, int, float)):
            v = [v]  # one value for a repeatable option
        defaults[str(p.name)] = v
    ctx.meta["mapqual.config_file"] = str(Path(value))
    ctx.default_map = {**(ctx.default_map or {}), **defaults}


def resolved_config(ctx: click.Context | None = None) -> dict:
    """The run's configuration: every option of the command after its default, the --config
    file and the flags, keyed as a config file takes them (`_config_key`)."""
    import os

    ctx = ctx or click.get_current_context()

    def plain(v):
        if isinstance(v, os.PathLike):
            return os.fspath(v)
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v

    return {
        _config_key(p): plain(ctx.params.get(p.name))
        for p in ctx.command.params
        if p.name not in _NOT_CONFIG and p.name in ctx.params and not getattr(p, "is_eager", False)
    }


def config_text(ctx: click.Context | None = None) -> str:
    """`resolved_config` as the YAML text of ``config.yaml`` (a file ``--config`` reads back)."""
    import yaml

    ctx = ctx or click.get_current_context()
    out = ctx.params.get("output")
    head = (
        f"# mapqual {ctx.info_name}: the resolved configuration of this run (defaults, then "
        f"--config {ctx.meta.get('mapqual.config_file', '(none)')},\n# then the flags); paths as given, "
        f"from the folder it ran in. Again: mapqual {ctx.info_name} --config {out}/{CONFIG_FILE}\n"
    )
    return head + yaml.safe_dump(resolved_config(ctx), sort_keys=False, allow_unicode=True)


def write_config(folder, ctx: click.Context | None = None) -> None:
    """Write `config_text` as ``folder/config.yaml`` (atomically)."""
    from pathlib import Path

    from mapqual.formats.files.atomic import atomic_path

    with atomic_path(Path(folder) / CONFIG_FILE) as tmp:
        tmp.write_text(config_text(ctx))


def config_file_option(written_by_command: bool = False):
    """``--config FILE.yaml`` for a long study command: the file's keys are the command's
    option names (dashes or underscores), its values as on the command line; flags override
    the file; an unknown key is one error naming the file and the key. After the run the
    resolved configuration is written as OUTPUT/config.yaml (`write_config`), unless the
    command writes it into its result folder itself (``written_by_command``: explore, whose
    folder is published in one go). Put it below ``@click.command``."""
    import functools

    def decorate(fn):
        @functools.wraps(fn)
        def run(*args, **kwargs):
            rv = fn(*args, **kwargs)
            if not written_by_command:
                write_config(kwargs["output"])
            return rv

        return click.option(
            "--config",
            "config_file",
            type=click.Path(exists=True, dir_okay=False),
            is_eager=True,
            expose_value=False,
            callback=_load_config_file,
            help=f"YAML file of option values (keys: the option names); flags override it. The resolved "
            f"configuration is written as OUTPUT/{CONFIG_FILE}.",
        )(run)

    return decorate
