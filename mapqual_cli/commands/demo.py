"""``mapqual demo [-o DIR]``: the whole pipeline on a generated tree world, in a few minutes.

Every step runs through the CLI's own command (in this process, in DIR, paths relative to
it), so each intermediate file is an ordinary mapqual input (written atomically by its
command) and DIR/demo.json, the report and the final table give the exact command lines
to redo any step by hand (``cd DIR`` first). DIR may be new, empty or a previous demo
(set aside as ``.DIR.previous`` while the new one runs, deleted at the end, put back if the
run is interrupted — Ctrl-C or SIGTERM stop the demo at once — and put back by the next run
if this one is killed outright, `recover_previous`); anything else needs ``--force``. One
demo at a time per folder (``.DIR.lock`` beside it). A failed step is recorded (the steps
that need it are skipped), the report is still written, and the command exits with 1.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import time
from pathlib import Path

import click

from mapqual_cli import CONTEXT_SETTINGS, ui

STATUS_STYLE = {"done": "green", "failed": "bold red", "skipped": "yellow", "writing": "cyan"}


def available_commands(group: click.Group) -> set[str]:
    """Subcommands of GROUP (the `mapqual` group the demo runs in) whose module can be imported.

    Lazy commands (`LazyGroup.lazy_commands`, "module:attribute") are looked up without being
    imported; the group's eager commands are available as they are.
    """
    import importlib.util

    out = set(group.commands)
    for name, target in getattr(group, "lazy_commands", {}).items():
        try:
            if importlib.util.find_spec(target.split(":")[0]) is not None:
                out.add(name)
        except (ImportError, ValueError):
            continue
    return out


def check_output_folder(out: Path, force: bool) -> str:
    """'new', 'empty', 'previous demo' or 'forced'; raises on anything else."""
    from mapqual.core.base.errors import ConfigError
    from mapqual_cli.report.files import read_json

    if not out.exists():
        return "new"
    if not out.is_dir():
        raise ConfigError(f"-o {out}: exists and is a file; the demo writes a folder (choose another -o)")
    if not any(out.iterdir()):
        return "empty"
    manifest = read_json(out / "demo.json") or {}
    if manifest.get("format") == "mapqual-demo":
        listed = manifest.get("files")
        extra = (
            []
            if force or not isinstance(listed, list)
            else sorted(p.name for p in out.iterdir() if p.name not in listed and p.name != "demo.json")
        )
        if extra:
            shown = ", ".join(extra[:3]) + (", ..." if len(extra) > 3 else "")
            raise ConfigError(
                f"-o {out}: a previous demo, but it holds {len(extra)} "
                f"entr{'y' if len(extra) == 1 else 'ies'} the demo did not write ({shown}); move them, "
                "choose a new folder or add --force"
            )
        return "previous demo"
    if force:
        return "forced"
    raise ConfigError(
        f"-o {out}: exists and is not a previous mapqual demo (no demo.json); "
        "choose a new folder or add --force to replace it"
    )


def _backup_of(dest: Path) -> Path:
    return dest.with_name(f".{dest.name}.previous")


def _set_aside(dest: Path) -> Path:
    """Move a previous demo (or a --force'd folder) beside DEST; deleted once the new demo is done.
    A ``.DEST.previous`` still there (not a folder `recover_previous` could handle) is never
    overwritten."""
    from mapqual.core.base.errors import ConfigError

    backup = _backup_of(dest)
    if backup.exists() or backup.is_symlink():
        raise ConfigError(f"-o {dest}: {backup} is in the way of setting the previous demo aside; move it")
    os.replace(dest, backup)
    return backup


def is_complete_demo(folder: Path) -> bool:
    """FOLDER holds the demo.json of a finished demo (one written mid-run marks its report step
    'writing')."""
    from mapqual_cli.report.files import read_json

    manifest = read_json(folder / "demo.json") or {}
    steps = manifest.get("steps") or []
    return manifest.get("format") == "mapqual-demo" and not any(
        isinstance(r, dict) and r.get("status") == "writing" for r in steps
    )


@contextlib.contextmanager
def _uninterrupted():
    """Ctrl-C and SIGTERM wait while the previous demo is put back (main thread only)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _put_back(dest: Path, backup: Path | None, empty: bool) -> None:
    """Replace the half-written DEST by BACKUP (the previous demo), or by nothing / an empty
    folder: the half-written folder is first moved into a marked temporary (removed by the
    next run if this one is killed now), so DEST is never missing a previous demo."""
    from mapqual.formats.files.atomic import make_temp_dir

    with _uninterrupted():
        trash = None
        if dest.exists() or dest.is_symlink():
            trash = make_temp_dir(dest, ".part")
            os.replace(dest, trash / "half-written")
        if backup is not None:
            os.replace(backup, dest)
        elif empty:
            dest.mkdir(parents=True, exist_ok=True)
        if trash is not None:
            shutil.rmtree(trash / "half-written", ignore_errors=True)
            shutil.rmtree(trash, ignore_errors=True)


def recover_previous(dest: Path) -> str | None:
    """Deal with a ``.DEST.previous`` that a killed demo left (call with the demo's lock held,
    so no live run owns it): put it back when DEST is missing or half-written (no finished
    demo.json), remove it when DEST is a finished demo (the run was killed while deleting it).
    Returns what was done, for the log; None when there was nothing to recover."""
    backup = _backup_of(dest)
    if backup.is_symlink() or not backup.is_dir():
        return None
    if dest.is_dir() and not dest.is_symlink() and is_complete_demo(dest):
        shutil.rmtree(backup, ignore_errors=True)
        return f"removed {backup.name}, the previous demo a finished run had not yet deleted"
    _put_back(dest, backup, empty=False)
    return f"put back the previous demo from {backup.name} (an interrupted run had set it aside)"


def run_cli(group: click.Group, argv: list[str]) -> dict | None:
    """Run one subcommand of GROUP in this process, as ``mapqual ARGV...`` would. In a command
    run with ``--json``, the subcommand runs with ``--json`` too and its summary is returned
    (not printed)."""
    from mapqual.core.base import provenance as prov_mod

    cmd = group.get_command(click.Context(group), argv[0])
    assert cmd is not None, argv[0]  # the demo runs the group's own subcommands
    previous = prov_mod._CURRENT_COMMAND
    prov_mod.set_command(["mapqual", *argv])
    as_json = ui.json_mode()
    args = [*argv[1:], *(["--json"] if as_json else [])]
    try:
        with ui.capture_summaries() as got:
            rv = cmd.main(args=args, prog_name=f"mapqual {argv[0]}", standalone_mode=False)
    finally:
        prov_mod._CURRENT_COMMAND = previous
    # standalone_mode=False: click returns the code of a ctx.exit(CODE) (and the command's value)
    # instead of raising Exit; a nonzero code fails the step as it fails `mapqual ...` (main.py)
    if isinstance(rv, int) and rv:
        raise click.exceptions.Exit(rv)
    return got[-1] if as_json and got else None


def _run_step(group: click.Group, step, folder: Path, records: dict, available: set[str]) -> dict:
    import logging
    import traceback

    from mapqual.core.base.errors import MapqualError

    rec = {
        "name": step.name,
        "title": step.title,
        "command": "",
        "status": "skipped",
        "seconds": None,
        "outputs": step.outputs,
        "note": "",
    }
    if step.command not in available:
        rec["note"] = f"`mapqual {step.command}` is not available in this installation"
        return rec
    missing = [n for n in step.needs if records.get(n, {}).get("status") != "done"]
    if missing:
        rec["note"] = f"needs the step(s) {', '.join(missing)}"
        return rec
    t0 = time.perf_counter()
    try:
        argv = step.resolve(folder)
        rec["command"] = shlex.join(["mapqual", *argv])
        if not ui.quiet():
            ui.console().print(f"[dim]$ {rec['command']}[/]")
        rec["summary"] = run_cli(group, argv)  # with --json (only: not in demo.json, see _demo)
        absent = [o for o in step.outputs if not (folder / o).exists()]
        rec["status"] = "failed" if absent else "done"
        if absent:
            rec["note"] = f"did not write {', '.join(absent)}"
    except click.exceptions.Abort:  # Ctrl-C or SIGTERM in the step (click's form of it): the demo stops
        raise
    except MapqualError as err:
        rec.update(status="failed", note=f"{type(err).__name__}: {err}", error_type=type(err).__name__)
    except click.ClickException as err:
        rec.update(status="failed", note=f"usage: {err.format_message()}")
    except click.exceptions.Exit as err:  # a nonzero exit code (run_cli)
        rec.update(status="failed", note=f"exited with code {err.exit_code}")
    except Exception as err:  # a bug in a step must not lose the other steps' results
        logging.getLogger("mapqual").debug("demo step %s", step.name, exc_info=True)
        rec.update(
            status="failed",
            note=f"internal error {type(err).__name__}: {err}",
            traceback=traceback.format_exc(),
        )
    rec["seconds"] = round(time.perf_counter() - t0, 2)
    return rec


def _write_manifest(folder: Path, cfg, records: list[dict], t0: float, display: str) -> None:
    from mapqual.core.base.provenance import provenance
    from mapqual.formats.files.atomic import write_json
    from mapqual_cli.demo_plan import DEMO_FORMAT, DEMO_VERSION

    write_json(
        folder / "demo.json",
        {
            "format": DEMO_FORMAT,
            "format_version": DEMO_VERSION,
            "producer": "mapqual demo",
            "folder": display,
            "seconds": round(time.perf_counter() - t0, 1),
            "parameters": cfg.as_dict(),
            "steps": records,
            "provenance": provenance(parameters=cfg.as_dict()),
            "files": sorted({p.name for p in folder.iterdir()} | {"demo.json"}),  # what a rerun may replace
        },
    )


@click.command("demo", context_settings=CONTEXT_SETTINGS)
@click.option(
    "-o",
    "--output",
    default="mapqual_demo",
    show_default=True,
    type=click.Path(path_type=Path),
    help="Demo folder to write.",
)
@click.option(
    "--quick",
    is_flag=True,
    help="Same steps on a smaller world (16 m, 3 trees, 4 stops), no figures from the "
    "heavy steps: well under a minute.",
)
@click.option("--size", type=float, default=None, help="World side in m [default: 25; --quick: 16].")
@click.option("--trees", type=int, default=None, help="Number of trees [default: 12; --quick: 3].")
@click.option(
    "--stops", type=int, default=None, help="Recorded stops / exploration goals [default: 12; --quick: 4]."
)
@click.option(
    "--seed", type=int, default=None, help="Seed of the world, the run and the predictor [default: 7]."
)
@click.option("--force", is_flag=True, help="Replace OUTPUT even if it is not a previous demo.")
def demo(output, quick, size, trees, stops, seed, force):
    """A tour of mapqual on generated data: world → bag → map → reference → metrics →
    statistics → predictor → next best view → HTML report, all in OUTPUT.

    No download and no ROS needed. Each step is an ordinary mapqual command (listed at the
    end, in OUTPUT/demo.json and in OUTPUT/report.html); rerun any of them by hand in OUTPUT.
    """
    from mapqual.core.base.errors import MapqualError
    from mapqual_cli.demo_plan import quick_config

    group = click.get_current_context().find_root().command
    if not isinstance(group, click.Group):
        raise MapqualError("the demo runs its steps through the mapqual command group: run `mapqual demo`")
    cfg = quick_config(quick, size=size, trees=trees, stops=stops, seed=seed)
    from mapqual.formats.files.folder_lock import FolderLock

    dest = output.resolve()
    dest.parent.mkdir(parents=True, exist_ok=True)
    # one demo at a time into a folder; the lock file sits beside it (the folder itself is replaced)
    with FolderLock(dest, lock_file=dest.parent / f".{dest.name}.lock"):
        recovered = recover_previous(dest)  # before anything else: --force must not delete a hidden demo
        if recovered:
            import logging

            logging.getLogger("mapqual").warning("-o %s: %s", output, recovered)
        _demo(group, output, dest, cfg, force)


def _demo(group, output, dest, cfg, force):
    from mapqual.core.base.errors import MapqualError
    from mapqual_cli.demo_plan import plan_demo

    state = check_output_folder(output, force)
    available = available_commands(group)
    steps = plan_demo(cfg, available)
    records: dict[str, dict] = {}
    summaries: dict[str, dict | None] = {}  # each step's --json summary, with --json
    t0 = time.perf_counter()
    cwd = os.getcwd()
    backup = _set_aside(dest) if state in ("previous demo", "forced") else None
    dest.mkdir(parents=True, exist_ok=True)
    try:
        os.chdir(dest)
        for i, step in enumerate(steps, 1):
            if not ui.quiet():
                ui.rule(f"[bold]demo {i}/{len(steps)} · {step.title}")
            if step.name == "report":
                records[step.name] = {
                    "name": "report",
                    "title": step.title,
                    "status": "writing",
                    "outputs": step.outputs,
                    "command": shlex.join(["mapqual", *step.resolve(dest)]),
                    "note": "this page",
                }
                _write_manifest(dest, cfg, list(records.values()), t0, str(output))
            records[step.name] = _run_step(group, step, dest, records, available)
            summaries[step.name] = records[step.name].pop("summary", None)
        _write_manifest(dest, cfg, list(records.values()), t0, str(output))
    except BaseException:  # interrupted (or a bug in the demo itself): leave what was there before
        os.chdir(cwd)
        _put_back(dest, backup, empty=state == "empty")
        raise
    finally:
        os.chdir(cwd)
    if backup is not None:
        shutil.rmtree(backup, ignore_errors=True)
    elapsed = time.perf_counter() - t0
    rows = []
    for r in records.values():
        style = STATUS_STYLE.get(r["status"], "")
        where = ", ".join(r["outputs"][:2]) if r["status"] == "done" else r["note"]
        rows.append(
            (
                r["name"],
                ui.Value(r["status"], f"[{style}]{r['status']}[/]" if style else r["status"]),
                ui.Value(r["seconds"], "" if r["seconds"] is None else f"{r['seconds']:.1f} s"),
                ui.Value(r["outputs"] if r["status"] == "done" else r["note"], where),
            )
        )
    report = output / "report.html"
    commands = [r["command"] for r in records.values() if r["command"]]
    ui.result(seconds=elapsed, state_before=state, report=report, commands=commands, step_summaries=summaries)
    ui.summary_table(
        f"mapqual demo in {output} ({elapsed:.0f} s; state before: {state}) — open {report}",
        rows,
        ("step", "status", "time", "outputs (in the demo folder)"),
        key="steps",
        outputs=[report],
    )
    failed = [r for r in records.values() if r["status"] == "failed"]
    if failed:
        first = failed[0]
        raise MapqualError(
            f"demo: {len(failed)} step(s) failed; first {first['name']!r}: {first['note']} "
            f"(command: {first['command']}; everything else is in {output})"
        )
