"""One place for defaults (`mapqual_cli.options`): options built with `config_option` /
`api_option` take their default from the library and show it in --help; a `ConfigError`
naming a parameter reads as the command's flag on the command line and as the parameter's
own name from the Python API."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys

import click
import pytest
from cli_helpers import error_line, run_quiet

from mapqual.core.base.errors import ConfigError
from mapqual.core.nbv.config import ExploreConfig, PlannerConfig, SensorGeometry
from mapqual.core.quality.registry import DEFAULT_METRICS
from mapqual_cli import main as cli_main
from mapqual_cli.options import ConfigOption, config_option, field_default, signature_default

# (command, parameter name) -> the CLI's own default where it deliberately differs from the
# library's (documented at the option)
OVERRIDES = {
    ("plan-nbv", "alpha"): None,  # unset: the planner's DEFAULT_ALPHA, recorded as null
    ("explore", "alpha"): None,
    ("compare-policies", "alpha"): None,
    # mapqual.evaluate's metrics=None means DEFAULT_METRICS; the CLI names them in --help
    ("eval-metrics", "metric_names"): ",".join(DEFAULT_METRICS),
}
# degrade-study's --occ-threshold / --reg-dist take a comma list; the API's default is a tuple
COMMA_LISTS = {("degrade-study", "occ_threshold"), ("degrade-study", "reg_dist")}


def _config_options():
    group = cli_main.cli
    ctx = click.Context(group, **group.context_settings)
    for name in sorted(cli_main.COMMANDS):
        cmd = group.get_command(ctx, name)
        for param in cmd.params:
            if isinstance(param, ConfigOption):
                yield name, cmd, param


CONFIG_OPTIONS = list(_config_options())


def _library_default(param: ConfigOption):
    if isinstance(param.config, type):
        return field_default(param.config, param.field)
    return signature_default(param.config, param.field)


def _shown(param: click.Option, value) -> str:
    """What click writes after ``default:`` for ``value``."""
    if param.is_bool_flag and param.secondary_opts:
        return (param.opts[0] if value else param.secondary_opts[0]).lstrip("-")  # click strips the dashes
    if isinstance(value, (tuple, list)):
        return ", ".join(str(v) for v in value)
    return str(value)


def test_commands_use_config_options():
    used = {name for name, _, _ in CONFIG_OPTIONS}
    for name in (
        "plan-nbv",
        "explore",
        "compare-policies",
        "simulate",
        "ingest",
        "build-map",
        "stats",
        "eval-metrics",
        "extract-cuboids",
        "degrade-study",
    ):
        assert name in used, name
    assert len(CONFIG_OPTIONS) > 90


# keywords of an API function that no flag sets (callbacks, or a flag that is not the keyword:
# degrade-study's --dashboard is a switch, the API's ``dashboard`` a function told the address)
NOT_FLAGS = {"progress", "on_warning", "check_cuboids_file", "dashboard"}


@pytest.mark.parametrize(
    "name, func",
    [("eval-metrics", "mapqual.quality:evaluate"), ("degrade-study", "mapqual.degradation:degrade_study")],
)
def test_every_api_keyword_is_bound_to_its_option(name, func):
    """Each keyword of the API function with a default has its option, built by `api_option`."""
    import importlib
    import inspect

    module, attr = func.split(":")
    api = getattr(importlib.import_module(module), attr)
    keywords = {
        k for k, v in inspect.signature(api).parameters.items() if v.default is not inspect.Parameter.empty
    }
    bound = {p.field for n, _, p in CONFIG_OPTIONS if n == name}
    assert all(p.config is api for n, _, p in CONFIG_OPTIONS if n == name)
    assert bound == keywords - NOT_FLAGS


@pytest.mark.parametrize(
    "name, cmd, param", CONFIG_OPTIONS, ids=[f"{n}:{p.name}" for n, _, p in CONFIG_OPTIONS]
)
def test_option_default_is_the_library_default_and_help_shows_it(name, cmd, param):
    library = _library_default(param)
    if (name, param.name) in OVERRIDES:
        assert param.default == OVERRIDES[name, param.name]
        return
    if (name, param.name) in COMMA_LISTS:
        assert isinstance(library, tuple) and len(library) >= 1
        library = ",".join(f"{v:g}" for v in library)  # (0.8,) -> "0.8", as the flag is written
    if param.name == "noise_axes":  # IngestOptions.noise_all_axes as a choice
        assert param.default == ("rpy" if library else "yaw")
        library = param.default
    else:
        assert param.default == library, (name, param.name)
    _, text = param.get_help_record(click.Context(cmd, **cmd.context_settings))
    if isinstance(param.show_default, str):  # a default the library computes, described in words
        assert f"[default: ({param.show_default})]" in text, text
    elif library is None or (param.is_bool_flag and not param.secondary_opts and not library):
        # nothing to show (None, or an unset flag) but what the help text writes itself
        assert "[default:" not in text.replace(param.help or "", ""), text
    else:
        shown = f"[default: {_shown(param, library)}"  # then "]", or "; 0<=x<=2]" for a range
        assert f"{shown}]" in text or f"{shown};" in text, text
    full = cmd.get_help(click.Context(cmd, info_name=name, **cmd.context_settings))
    assert param.opts[0] in full


def test_evaluate_metrics_none_is_the_default_list():
    """eval-metrics' --metrics default (OVERRIDES) is what `mapqual.evaluate(metrics=None)` runs."""
    from mapqual.core.quality import metrics as M
    from mapqual.quality import evaluate

    assert signature_default(evaluate, "metrics") is None
    assert M.check_metrics(",".join(M.DEFAULT_METRICS)) == M.check_metrics(",".join(DEFAULT_METRICS))


MAPPER_KEYWORDS = ("res", "max_range", "prob_hit", "prob_miss", "clamp_min", "clamp_max")


def test_build_map_defaults_are_the_mappers():
    """`mapqual.build_map`, both engines' mappers and build-map's options share one set of
    defaults (`mapqual.core.mapping.config`); OctoMap's own sensor model and clamping."""
    from mapqual.core.mapping import config
    from mapqual.core.mapping.mapper import OccupancyMapper
    from mapqual.formats.octomap.library_mapper import OctoMapLibraryMapper
    from mapqual.maps import build_map

    octomap = {"prob_hit": 0.7, "prob_miss": 0.4, "clamp_min": 0.1192, "clamp_max": 0.971}
    cmd = cli_main.cli.get_command(click.Context(cli_main.cli, **cli_main.cli.context_settings), "build-map")
    options = {p.field: p for p in cmd.params if isinstance(p, ConfigOption)}
    for key in MAPPER_KEYWORDS:
        value = getattr(config, key.upper())
        assert signature_default(build_map, key) == value, key
        assert signature_default(OccupancyMapper.__init__, key) == value, key
        assert signature_default(OctoMapLibraryMapper.__init__, key) == value, key
        assert options[key].default == value, key
        if key in octomap:
            assert value == octomap[key], key
    mapper = OccupancyMapper()
    assert (mapper.res, mapper.max_range, mapper.prob_hit, mapper.clamp_max) == (0.1, 20.0, 0.7, 0.971)


def test_alpha_help_names_the_planner_default():
    cmd = cli_main.cli.get_command(click.Context(cli_main.cli, **cli_main.cli.context_settings), "plan-nbv")
    alpha = next(p for p in cmd.params if p.name == "alpha")
    _, text = alpha.get_help_record(click.Context(cmd, **cmd.context_settings))
    assert f"[default: {PlannerConfig.alpha:g}, from the alpha sweep]" in text


def test_explore_and_planner_defaults_agree():
    """explore's planner options are declared once, with PlannerConfig's / SensorGeometry's defaults."""
    for field in ("policy", "search_range", "step_cost", "robot_radius", "height_band", "gain", "speed"):
        assert field_default(ExploreConfig, field) == field_default(PlannerConfig, field), field
    for field in ("sensor_range", "mount_height"):
        assert field_default(ExploreConfig, field) == field_default(SensorGeometry, field), field


def test_config_option_derives_type_and_nargs():
    @click.command()
    @config_option(PlannerConfig, "height_band", "--height-band")
    @config_option(ExploreConfig, "max_goals", "--max-goals")
    @config_option(ExploreConfig, "discovered", "--discovered")
    def cmd(height_band, max_goals, discovered):
        pass

    by_name = {p.name: p for p in cmd.params}
    assert by_name["height_band"].nargs == 2 and by_name["height_band"].type is click.FLOAT
    assert by_name["max_goals"].type is click.INT and by_name["discovered"].type is click.FLOAT
    assert all(p.show_default for p in cmd.params)


# ------------------------------------------------------------------------------- messages
def test_api_messages_name_the_parameter():
    with pytest.raises(ConfigError) as exc:
        ExploreConfig(discovered=2).check()
    assert str(exc.value) == "discovered must be a ratio in (0, 1]; got 2"
    assert exc.value.parameter == "discovered"
    with pytest.raises(ConfigError, match=r"^alpha must be a finite number >= 0; got -1$"):
        PlannerConfig(alpha=-1).check()
    with pytest.raises(ConfigError, match=r"^ground_z must be a finite height in metres; got nan$"):
        SensorGeometry(ground_z=math.nan)
    with pytest.raises(ConfigError, match=r"^max_goals must be a positive integer; got 0$"):
        ExploreConfig(max_goals=0).check()


def test_config_error_keeps_its_parameter_across_processes():
    err = pickle.loads(pickle.dumps(ConfigError("{parameter} must be > 0; got 0", parameter="q_stride")))
    assert (
        str(err) == "q_stride must be > 0; got 0"
        and err.naming("--q-stride") == "--q-stride must be > 0; got 0"
    )
    plain = pickle.loads(pickle.dumps(ConfigError("no {parameter} here")))
    assert str(plain) == "no {parameter} here" and plain.parameter is None


def test_cli_maps_the_parameter_to_the_flag(capsys):
    """By the option's name, by its config field when the flag is named otherwise, and as
    ``--name`` when the command has no such option."""

    @click.command("raise-config-error")
    @config_option(ExploreConfig, "discovered", "--discovered")
    @config_option(ExploreConfig, "q_stride", "--every-n", help="named otherwise than its field")
    @click.option("--which", default="discovered")
    def boom(discovered, every_n, which):
        if which == "discovered":
            ExploreConfig(discovered=discovered).check()
        if which == "q_stride":
            ExploreConfig(q_stride=every_n).check()
        PlannerConfig(search_range=-1.0).check()

    cli_main.cli.add_command(boom)
    try:
        code, err = run_quiet(["raise-config-error", "--discovered", "2"], capsys)
        assert code == 1
        assert error_line(err) == "mapqual: error: --discovered must be a ratio in (0, 1]; got 2.0"
        code, err = run_quiet(["raise-config-error", "--which", "q_stride", "--every-n", "0"], capsys)
        assert error_line(err) == "mapqual: error: --every-n must be a positive integer; got 0"
        code, err = run_quiet(["raise-config-error", "--which", "none"], capsys)
        assert error_line(err) == (
            "mapqual: error: --search-range must be a positive distance in metres; got -1.0"
        )
    finally:
        cli_main.cli.commands.pop("raise-config-error")


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.products.world_folder import save_world

    return save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("optw") / "w")


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--discovered", "2"], "--discovered must be a ratio in (0, 1]; got 2.0"),
        (["--max-goals", "0"], "--max-goals must be a positive integer; got 0"),
        (["--q-stride", "0"], "--q-stride must be a positive integer; got 0"),
        (["--search-range", "0"], "--search-range must be a positive distance in metres; got 0.0"),
        (["--policy", "bogus"], "--policy 'bogus'; expected one of"),
    ],
)
def test_explore_messages_name_the_flag(world_dir, tmp_path, capsys, extra, message):
    out = tmp_path / "run"
    code, err = run_quiet(["explore", "--world", world_dir, *extra, "-o", out], capsys)
    assert code == 1 and error_line(err).startswith(f"mapqual: error: {message}"), err
    assert not out.exists()


def test_the_defaults_load_without_numpy():
    """The config dataclasses and API functions the options read stay light (`mapqual --help`
    imports every command module): `core/nbv/config.py`, `core/sim/config.py`, ..."""
    code = (
        "import sys\n"
        "import mapqual_cli.commands.nbv, mapqual_cli.commands.sim, mapqual_cli.commands.ingest\n"
        "import mapqual_cli.commands.maps, mapqual_cli.commands.stats\n"
        "import mapqual_cli.commands.metrics, mapqual_cli.commands.study\n"
        "print(','.join(m for m in ('numpy', 'numba', 'scipy', 'open3d') if m in sys.modules))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"loaded by the command modules: {res.stdout.strip()}"
