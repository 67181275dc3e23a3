"""The `mapqual` entry point: a click group whose subcommands load lazily.

Heavy imports live inside the subcommand modules, so ``mapqual --help`` stays fast. This is
the one place that turns known errors (`MapqualError`) into one red line and exit code 1;
anything else keeps its traceback (always with ``--verbose``).
"""

from __future__ import annotations

import errno
import importlib
import logging
import sys
import warnings

import click

from mapqual_cli import CONTEXT_SETTINGS

# name -> "module:attribute". Explicit registry (no discovery by scanning the tree).
COMMANDS: dict[str, str] = {
    "info": "mapqual_cli.commands.info:info",
    "ingest": "mapqual_cli.commands.ingest:ingest",
    "build-map": "mapqual_cli.commands.maps:build_map",
    "convert": "mapqual_cli.commands.maps:convert",
    "build-reference": "mapqual_cli.commands.reference:build_reference",
    "eval-metrics": "mapqual_cli.commands.metrics:eval_metrics",
    "extract-cuboids": "mapqual_cli.commands.metrics:extract_cuboids",
    "show-cuboid": "mapqual_cli.commands.metrics:show_cuboid",
    "align": "mapqual_cli.commands.reference:align",
    "gen-world": "mapqual_cli.commands.sim:gen_world",
    "simulate": "mapqual_cli.commands.sim:simulate",
    "stats": "mapqual_cli.commands.stats:stats",
    "test-indicators": "mapqual_cli.commands.stats:test_indicators",
    "train-predictor": "mapqual_cli.commands.predictor:train_predictor",
    "predict-quality": "mapqual_cli.commands.predictor:predict_quality",
    "report": "mapqual_cli.commands.report:report",
    "demo": "mapqual_cli.commands.demo:demo",
    "plan-nbv": "mapqual_cli.commands.nbv:plan_nbv",
    "explore": "mapqual_cli.commands.nbv:explore",
    "compare-policies": "mapqual_cli.commands.nbv:compare_policies",
    "degrade-study": "mapqual_cli.commands.study:degrade_study",
    "warmup": "mapqual_cli.commands.warmup:warmup",
}


class LazyGroup(click.Group):
    """A click group whose subcommands (``lazy_commands``: name -> "module:attribute") load on use."""

    lazy_commands: dict[str, str] = COMMANDS

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy_commands))

    def get_command(self, ctx: click.Context, name: str):
        if name in self.lazy_commands:
            module, attr = self.lazy_commands[name].split(":")
            return with_json_option(getattr(importlib.import_module(module), attr))
        return super().get_command(ctx, name)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except Exception as err:
            if getattr(err, "parameter", None) is not None and ctx.invoked_subcommand:
                # the subcommand's context is gone when the error reaches `main`: keep its options
                command = self.get_command(ctx, ctx.invoked_subcommand)
                setattr(err, "cli_params", list(getattr(command, "params", [])))  # noqa: B010 (a new attribute)
            raise


JSON_HELP = (
    "Print the command's summary as one JSON object on stdout instead of the table (command, "
    "mapqual_version, outputs and the table's rows; nothing else goes to stdout)."
)
_JSON_META = "mapqual.json"


def _json_flag(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    if value:
        ctx.meta[_JSON_META] = True


def with_json_option(command: click.Command) -> click.Command:
    """Give ``command`` the ``--json`` option every mapqual command has (once; the group adds
    it as it loads the command): its run collects the summary its tables show
    (`mapqual_cli.ui.command_summary`) and, with ``--json`` here or before the command name
    (``mapqual --json CMD``), prints it as JSON on stdout instead of drawing the tables."""
    if getattr(command, "_mapqual_json", False):
        return command
    command.params.append(
        click.Option(
            ["--json", "json_output"], is_flag=True, expose_value=False, callback=_json_flag, help=JSON_HELP
        )
    )
    invoke = command.invoke

    def invoke_with_summary(ctx: click.Context):
        from mapqual_cli import ui

        as_json = bool(ctx.meta.get(_JSON_META))
        with ui.command_summary(command.name or "", as_json, [ctx.params.get("output")]):
            return invoke(ctx)

    command.invoke = invoke_with_summary  # type: ignore[method-assign]
    command._mapqual_json = True  # type: ignore[attr-defined]
    return command


def flag_message(err) -> str:
    """The message of a `ConfigError` naming its ``parameter`` by the invoked command's flag.

    Library code names parameters ("discovered must be ..."); on the command line the same
    message names the option ("--discovered must be ..."): the option whose name, or whose
    config field (`mapqual_cli.options.ConfigOption`), is the error's parameter. Without a
    matching option (a planner parameter reached through another command's flag) the
    parameter is written as a flag all the same: ``--`` and its name with dashes.
    """
    parameter = getattr(err, "parameter", None)
    if parameter is None or not hasattr(err, "naming"):
        return str(err)
    for param in getattr(err, "cli_params", []):
        if isinstance(param, click.Option) and parameter in (param.name, getattr(param, "field", None)):
            flag = next((o for o in param.opts if o.startswith("--")), param.opts[0])
            return err.naming(flag)
    return err.naming("--" + parameter.replace("_", "-"))


def _error_line(text: str) -> None:
    """One red line on stderr, plain with NO_COLOR (`mapqual_cli.ui.secho`)."""
    from mapqual_cli import ui

    ui.secho(text, "red")


def _version() -> str:
    from mapqual.core._version import __version__

    return __version__


@click.group(cls=LazyGroup, context_settings=CONTEXT_SETTINGS)
@click.version_option(
    version=None, package_name="mapqual", prog_name="mapqual", message="%(prog)s %(version)s"
)
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug); full tracebacks.")
@click.option("-q", "--quiet", is_flag=True, help="Only warnings and errors; no progress bars.")
@click.option("--log-file", type=click.Path(dir_okay=False), help="Also write the log to this file.")
@click.option(
    "--json",
    "json_output",
    is_flag=True,
    expose_value=False,
    callback=_json_flag,
    help="Same as the command's --json.",
)
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool, log_file: str | None) -> None:
    """mapqual — 3D-lidar map quality and quality-driven exploration in natural environments.

    Every step reads files and writes files: recordings (ROS1/ROS2 bags, MCAP) become scan
    logs and occupancy maps; maps are compared with reference grids cuboid by cuboid;
    viewpoint statistics predict quality without a reference; the planner picks the next
    best view. Run `mapqual demo` for a tour on generated data.
    """
    from mapqual_cli import ui

    ui.configure(verbose=verbose, quiet=quiet, log_file=log_file)
    ctx.obj = {"verbose": verbose, "quiet": quiet}


class Terminated(KeyboardInterrupt):
    """SIGTERM (a cluster's job killer, ``kill``): unwinds like Ctrl-C, so every atomic
    write removes its temporary and staging files and nothing is left half-written."""


def _terminate_as_interrupt() -> None:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return  # signal handlers can only be set from the main thread (e.g. an embedding program)

    def handler(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not interrupt the clean-up
        raise Terminated()

    try:
        signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # pragma: no cover - platforms without SIGTERM
        pass


def _record_ctrl_c():
    """While a command runs, Ctrl-C raises KeyboardInterrupt as always and is also recorded
    (`mapqual.core.base.interrupt`), and the report ctypes prints of one it swallowed
    ("Exception ignored on calling ctypes callback function" and a traceback) is left out.
    Returns the function that puts both back: nothing changes outside the main thread or when
    SIGINT is ignored or handled by an embedding program."""
    import signal
    import threading

    from mapqual.core.base import interrupt

    def on_sigint(signum, frame):
        interrupt.request()
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.default_int_handler:
        return lambda: None
    previous_hook = sys.unraisablehook

    def unraisable(info) -> None:
        if not (isinstance(info.exc_value, KeyboardInterrupt) and interrupt.requested()):
            previous_hook(info)  # (a swallowed Ctrl-C stops the command at its next step)

    signal.signal(signal.SIGINT, on_sigint)
    sys.unraisablehook = unraisable

    def restore() -> None:
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = previous_hook

    return restore


def _run_command(args: list[str]):
    """``cli.main`` without click's own error handling; a command that fails (error,
    interrupt) also removes the output folders it made that are still empty. An error after a
    Ctrl-C is the interrupt (`mapqual.core.base.interrupt`: exit 130)."""
    from mapqual.core.base import interrupt
    from mapqual.formats.files.folder_lock import forget_made_folders, remove_made_folders

    interrupt.clear()
    restore = _record_ctrl_c()
    try:
        rv = cli.main(args=args, prog_name="mapqual", standalone_mode=False)
    except BaseException as err:
        remove_made_folders()
        if interrupt.requested() and not isinstance(err, (KeyboardInterrupt, click.exceptions.Abort)):
            # a Ctrl-C that native code swallowed (numba's compiler) and the error it led to
            raise KeyboardInterrupt from err
        raise
    else:
        if interrupt.requested():  # swallowed after the last step: the outputs are complete, but stop
            raise KeyboardInterrupt
    finally:
        restore()
        interrupt.clear()
    forget_made_folders()
    return rv


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point."""
    from mapqual.core.base.errors import MapqualError
    from mapqual.core.base.provenance import set_command
    from mapqual_cli import fast_start

    args = list(sys.argv[1:] if argv is None else argv)
    set_command(["mapqual", *args])
    fast_start.install()  # numba's first kernel call without importing scipy.linalg (~0.2 s CPU)
    # numba probes TBB when open3d has loaded an older libtbb; it falls back to OpenMP by itself
    warnings.filterwarnings("ignore", message=r"The TBB threading layer requires TBB version")
    verbose = any(a in ("-v", "--verbose") or (a.startswith("-v") and set(a[1:]) == {"v"}) for a in args)
    _terminate_as_interrupt()
    try:
        rv = _run_command(args)
    except click.exceptions.Abort as err:  # click turns KeyboardInterrupt (and our Terminated) into Abort
        if isinstance(err.__cause__, Terminated) or isinstance(err.__context__, Terminated):
            _error_line("mapqual: terminated (SIGTERM); nothing half-written is left")
            sys.exit(143)
        _error_line("mapqual: aborted")
        sys.exit(130)
    except click.ClickException as err:
        err.show()
        sys.exit(err.exit_code)
    except click.exceptions.Exit as err:
        sys.exit(err.exit_code)
    except MapqualError as err:
        if verbose:
            logging.getLogger("mapqual").exception("error")
        _error_line(f"mapqual: error: {flag_message(err)}")
        sys.exit(1)
    except Terminated:
        _error_line("mapqual: terminated (SIGTERM); nothing half-written is left")
        sys.exit(143)
    except KeyboardInterrupt:
        _error_line("mapqual: interrupted")
        sys.exit(130)
    except OSError as err:  # the environment, not mapqual: an unwritable or missing path, a full disk
        if err.filename is None and err.errno != errno.ENOSPC:
            raise  # no file named: a bug, keep the traceback
        if verbose:
            logging.getLogger("mapqual").exception("error")
        where = f"{err.filename}: " if err.filename is not None else ""
        _error_line(f"mapqual: error: {where}{err.strerror or err}")
        sys.exit(1)
    except MemoryError as err:
        if verbose:
            logging.getLogger("mapqual").exception("error")
        detail = f" ({err})" if str(err) else ""
        _error_line(
            f"mapqual: error: not enough memory{detail}; is the resolution or cell size too fine for the "
            "extent?"
        )
        sys.exit(1)
    # standalone_mode=False returns the exit code of --help/--version, or the command's value
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":  # pragma: no cover
    main()
