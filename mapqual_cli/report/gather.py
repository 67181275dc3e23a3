"""What one or several run / study folders produced, gathered for `mapqual report`.

Outputs are recognised by the files present, never by a fixed layout, so a report can be
written from any folder holding some mapqual outputs:

* result folders, by their signature file (``world.json`` world, ``metadata.yaml`` ROS 2
  bag, ``cuboids.csv`` eval-metrics, ``model.skops`` train-predictor, ``predicted.csv``
  predict-quality, ``ratios.csv`` test-indicators, ``study.json`` a study, ``demo.json``
  the demo) or else by the command recorded in the provenance of their JSON files
  (``plan-nbv``, ``explore``, ``degrade-study``, ...): every file of the folder belongs to
  that section;
* single files elsewhere, by their content: ``.npz`` grids (map or reference) and stats
  grids, ``.ot``/``.bt`` maps, bags and MCAP files, each with its companions (files whose
  name starts with the same stem: ``stats.n_obs.png``, ``run.mcap.json``, ``map.png``);
* anything else with pictures becomes an "other outputs" section of its folder.

Each section carries facts, figures, tables and the provenance records (command line,
parameters, versions) of its files; `RunReport.commands` lists the distinct command lines
in the order they ran.
"""

from __future__ import annotations

import os
from pathlib import Path

from mapqual.core.base.errors import ReportError
from mapqual_cli.report import files as rf
from mapqual_cli.report import sections as report_sections
from mapqual_cli.report.model import (  # noqa: F401  (re-exported: the report's data types)
    BAG_SUFFIXES,
    COMMAND_KINDS,
    FOLDER_COMMANDS,
    KIND_ORDER,
    KIND_TITLES,
    MAP_FILE_SUFFIXES,
    MAX_FILES,
    SIGNATURES,
    SKIP_DIRS,
    Figure,
    Record,
    RunReport,
    Section,
    Step,
    Table,
    file_record,
    record_of,
)


def _folder_kind(folder: Path, names: set[str]) -> str | None:
    for sig, kind in SIGNATURES:
        if sig in names:
            if kind == "study":  # which study: the command in study.json's or summary.json's provenance
                recs = [file_record(folder / n) for n in (sig, "summary.json") if n in names]
                cmds = [r.subcommand for r in recs if r is not None and r.subcommand in COMMAND_KINDS]
                kind = COMMAND_KINDS[cmds[0]] if cmds else "study"
            if kind == "demo" and (rf.read_json(folder / sig) or {}).get("format") != "mapqual-demo":
                continue
            return kind
    for name in sorted(names, key=lambda n: (n not in ("summary.json", "report.json"), n)):
        if name.endswith(".json"):
            rec = file_record(folder / name)
            if rec and rec.subcommand in FOLDER_COMMANDS:
                return COMMAND_KINDS[rec.subcommand]
    return None


def _file_kind(path: Path) -> str | None:
    suffix = path.suffix.lower()
    if suffix == ".npz":
        meta = rf.npz_meta(path) or {}
        fmt = str(meta.get("format", ""))
        if fmt == "mapqual-grid":
            rec = record_of(meta, path)
            is_ref = "reference" in meta or (rec is not None and rec.subcommand == "build-reference")
            return "reference" if is_ref else "map"
        if fmt == "mapqual-stats":
            return "stats"
        return "other" if meta else None
    if suffix in MAP_FILE_SUFFIXES:
        return "map"
    if suffix in BAG_SUFFIXES:
        return "recording"
    return None


def _companions(path: Path, names: list[str]) -> list[str]:
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    return [
        n
        for n in names
        if n != path.name
        and (n.startswith(stem + ".") or n.startswith(stem + "_"))
        and not (path.parent / n).is_dir()
    ]


def _walk(root: Path):
    count = 0
    for dirpath, dirnames, filenames in os.walk(root):
        d = Path(dirpath)
        dirnames[:] = sorted(
            n for n in dirnames if not n.startswith(".") and not n.endswith(".part") and n not in SKIP_DIRS
        )
        files = sorted(n for n in filenames if not n.startswith(".") and ".part" not in n)
        count += len(files)
        if count > MAX_FILES:
            raise ReportError(
                f"{root}: more than {MAX_FILES} files below it; point mapqual report at the run folders"
            )
        yield d, dirnames, files


def collect_run(root: Path) -> list[Section]:
    """The sections of one run folder (or one output file)."""
    root = Path(root)
    if not root.exists():
        raise ReportError(f"{root}: no such file or folder")
    sections: list[Section] = []
    if root.is_file():
        kind = _file_kind(root) or ("other" if root.suffix.lower() in rf.IMAGE_SUFFIXES else None)
        if kind is None:
            raise ReportError(
                f"{root}: not a mapqual output mapqual report knows (a run folder, grid, stats grid or bag)"
            )
        names = sorted(p.name for p in root.parent.iterdir())
        files = [root, *(root.parent / n for n in _companions(root, names))]
        sections.append(Section(kind, root, root.parent, files))
    else:
        for folder, subdirs, names in _walk(root):
            kind = _folder_kind(folder, set(names))
            if kind is not None and kind != "demo":
                sections.append(Section(kind, folder, root, [folder / n for n in names]))
                if kind == "recording" and "metadata.yaml" in names:
                    subdirs[:] = []
                continue
            claimed: set[str] = set()
            if kind == "demo":
                sections.append(Section("demo", folder, root, [folder / "demo.json"]))
                claimed.add("demo.json")
            for n in names:
                if n in claimed:
                    continue
                fk = _file_kind(folder / n)
                if fk is None:
                    continue
                comp = [c for c in _companions(folder / n, names) if c not in claimed]
                claimed.update([n, *comp])
                sections.append(Section(fk, folder / n, root, [folder / n, *(folder / c for c in comp)]))
            rest = [
                folder / n
                for n in names
                if n not in claimed and (folder / n).suffix.lower() in rf.IMAGE_SUFFIXES
            ]
            if rest:
                sections.append(Section("other", folder, root, rest))
    for s in sections:
        report_sections.describe(s)
    return sections


def collect_report(runs: list[Path], title: str | None = None) -> RunReport:
    """Every section of every RUN, ordered along the pipeline; raises when nothing is found."""
    if not runs:
        raise ReportError("no RUN given: name one or several run or study folders")
    sections: list[Section] = []
    steps: list[Step] = []
    workdir = None
    for i, run in enumerate(runs):
        found = collect_run(Path(run))
        if not found:
            raise ReportError(
                f"{run}: no mapqual output found in it (no grid, stats, bag, result folder or figure)"
            )
        sections += found
        for s in found:
            s.run_index = i
            if s.kind == "demo" and not steps:
                steps = report_sections.demo_steps(s.path / "demo.json")
                workdir = (rf.read_json(s.path / "demo.json") or {}).get("folder")
    order = {k: i for i, k in enumerate(KIND_ORDER)}
    sections.sort(key=lambda s: (s.run_index, order.get(s.kind, len(order)), str(s.path)))
    names = ", ".join(Path(r).resolve().name or str(r) for r in runs)
    return RunReport(
        title or f"mapqual report — {names}",
        [Path(r) for r in runs],
        sections,
        steps,
        workdir=str(workdir) if workdir else None,
    )
