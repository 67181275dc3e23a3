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
from dataclasses import dataclass, field
from pathlib import Path

from mapqual.core.base.errors import ReportError
from mapqual_cli.report import files as rf

KIND_ORDER = (
    "demo",
    "world",
    "recording",
    "explore",
    "map",
    "reference",
    "metrics",
    "stats",
    "indicators",
    "predictor",
    "prediction",
    "nbv",
    "policies",
    "degrade",
    "study",
    "other",
)
KIND_TITLES = {
    "demo": "Demo run",
    "world": "Simulated world",
    "recording": "Recording",
    "explore": "Exploration run",
    "map": "Occupancy map",
    "reference": "Reference grid",
    "metrics": "Map quality per cuboid",
    "stats": "Viewpoint statistics",
    "indicators": "Indicator tests",
    "predictor": "Quality predictor",
    "prediction": "Predicted quality",
    "nbv": "Next-best-view decision",
    "degrade": "Degradation study",
    "policies": "Policy comparison",
    "study": "Study",
    "other": "Other outputs",
}
# the command recorded in a folder's provenance -> the section kind
COMMAND_KINDS = {
    "demo": "demo",
    "gen-world": "world",
    "simulate": "recording",
    "ingest": "recording",
    "explore": "explore",
    "build-map": "map",
    "convert": "map",
    "build-reference": "reference",
    "eval-metrics": "metrics",
    "extract-cuboids": "metrics",
    "stats": "stats",
    "test-indicators": "indicators",
    "train-predictor": "predictor",
    "predict-quality": "prediction",
    "plan-nbv": "nbv",
    "degrade-study": "degrade",
    "compare-policies": "policies",
}
# commands whose output is a folder (the others write files, with sidecars that must not claim their folder)
FOLDER_COMMANDS = {
    "explore",
    "eval-metrics",
    "test-indicators",
    "train-predictor",
    "predict-quality",
    "plan-nbv",
    "degrade-study",
    "compare-policies",
}
SIGNATURES = (
    ("demo.json", "demo"),
    ("world.json", "world"),
    ("metadata.yaml", "recording"),
    ("study.json", "study"),
    ("cuboids.csv", "metrics"),
    ("model.skops", "predictor"),
    ("predicted.csv", "prediction"),
    ("ratios.csv", "indicators"),
)
SKIP_DIRS = {"tasks", "__pycache__", ".git"}
BAG_SUFFIXES = (".mcap", ".bag", ".db3")
MAX_FILES = 20000


@dataclass
class Figure:
    caption: str
    path: Path | None = None
    data: bytes | None = None  # a figure drawn by the report itself
    mime: str = "image/png"


@dataclass
class Table:
    title: str
    headers: list[str]
    rows: list[list[str]]
    note: str = ""
    source: str = ""  # the file the table was read from (so it is not shown twice)


@dataclass
class Record:
    """One provenance record: what produced a file."""

    command: str
    created: str
    file: Path
    parameters: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)
    mtime_ns: int = 0  # orders records created within the same second

    @property
    def subcommand(self) -> str:
        parts = self.command.split()
        words = [p for p in parts[1:] if not p.startswith("-")]
        return words[0] if words else ""


@dataclass
class Section:
    kind: str
    path: Path
    root: Path
    files: list[Path] = field(default_factory=list)
    facts: list[tuple[str, str]] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    records: list[Record] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    title: str = ""
    run_index: int = 0

    @property
    def where(self) -> str:
        """The section's path relative to its run folder (or its name)."""
        try:
            rel = self.path.relative_to(self.root)
            return str(rel) if str(rel) != "." else self.root.name or str(self.root)
        except ValueError:
            return str(self.path)


@dataclass
class Step:
    """One step of a demo run, as demo.json records it."""

    name: str
    title: str
    command: str
    status: str
    seconds: float | None = None
    outputs: list[str] = field(default_factory=list)
    note: str = ""


@dataclass
class RunReport:
    title: str
    runs: list[Path]
    sections: list[Section]
    steps: list[Step] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    workdir: str | None = None  # where the demo's command lines run (demo.json "folder")

    def commands(self) -> list[Record]:
        """Distinct command lines of all sections, oldest first (the order they ran)."""
        seen, out = set(), []
        for rec in sorted(
            (r for s in self.sections for r in s.records), key=lambda r: (r.created, r.mtime_ns, r.command)
        ):
            if rec.command not in seen:
                seen.add(rec.command)
                out.append(rec)
        return out

    def versions(self) -> dict:
        for rec in sorted(
            (r for s in self.sections for r in s.records), key=lambda r: r.created, reverse=True
        ):
            if rec.versions:
                return rec.versions
        return {}


# ----------------------------------------------------------------------------- records
def record_of(data, file: Path) -> Record | None:
    prov = rf.find_provenance(data)
    if prov is None:
        return None
    params = prov.get("parameters") if isinstance(prov.get("parameters"), dict) else {}
    versions = prov.get("versions") if isinstance(prov.get("versions"), dict) else {}
    try:
        mtime = Path(file).stat().st_mtime_ns
    except OSError:
        mtime = 0
    return Record(str(prov["command"]), str(prov.get("created", "")), file, params, versions, mtime)


def file_record(path: Path) -> Record | None:
    """The provenance carried by a JSON file, a CSV's first line or an npz ``meta`` member."""
    suffix = path.suffix.lower()
    if suffix == ".json":
        data = rf.read_json(path)
    elif suffix == ".csv":
        data = rf.csv_meta(path)
    elif suffix == ".npz":
        data = rf.npz_meta(path)
    elif suffix == ".png":  # mapqual's pictures: the command that drew them (show-cuboid, previews, plots)
        data = rf.png_description(path)
    else:
        return None
    return record_of(data, path) if data else None


# ----------------------------------------------------------------------------- discovery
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
    if suffix in (".ot", ".bt"):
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
    from mapqual_cli.report import sections as report_sections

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
    from mapqual_cli.report import sections as report_sections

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
