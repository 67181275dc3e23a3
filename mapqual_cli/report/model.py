"""The report's data: sections, figures, tables, provenance records, and the tables of kinds.

`gather` fills a `RunReport` from folders; `sections` and `results` describe each kind of
section; `html` renders it. Everything they share lives here, so none imports another back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapqual.formats.kinds import KINDS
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
BAG_SUFFIXES = KINDS["bag"].suffixes  # .bag, .mcap, .db3 (the kinds table)
MAP_FILE_SUFFIXES = KINDS["octomap"].suffixes  # .ot, .bt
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
    markdown: list[tuple[str, str]] = field(default_factory=list)  # (file name, rendered HTML)
    # what the headline ("What this shows") needs, as numbers: filled by the describe_* functions
    data: dict = field(default_factory=dict)

    @property
    def where(self) -> str:
        """The section's path relative to its run folder (or its name)."""
        try:
            rel = self.path.relative_to(self.root)
            return str(rel) if str(rel) != "." else self.root.resolve().name or str(self.root)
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
    params = prov["parameters"] if isinstance(prov.get("parameters"), dict) else {}
    versions = prov["versions"] if isinstance(prov.get("versions"), dict) else {}
    try:
        mtime = Path(file).stat().st_mtime_ns
    except OSError:
        mtime = 0
    return Record(str(prov["command"]), str(prov.get("created", "")), file, params, versions, mtime)


def file_record(path: Path) -> Record | None:
    """The provenance carried by a JSON file, a CSV's sidecar (or older first line) or an npz
    ``meta`` member. A table's sidecar ``NAME.csv.json`` beside its CSV gives none of its own:
    its record is the CSV's."""
    suffix = path.suffix.lower()
    if suffix == ".json" and path.name.lower().endswith(".csv.json") and path.with_suffix("").is_file():
        return None
    if suffix == ".json":
        data = rf.read_json(path)
    elif suffix == ".csv":
        data = rf.csv_meta(path)
    elif suffix == ".npz":
        data = rf.npz_meta(path)
    elif suffix == ".png":  # mapqual's pictures: the command that drew them (show-cuboid, previews, plots)
        data = rf.png_description(path)
    elif suffix == ".md":  # ratios.md and the like: a ``<!-- mapqual: {json} -->`` comment
        from mapqual_cli.report.markdown import split_comments

        try:
            found = split_comments(path.read_text(errors="replace"))[1]
        except OSError:
            return None
        data = found[-1] if found else None
    else:
        return None
    return record_of(data, path) if data else None


# ----------------------------------------------------------------------------- discovery


INDEX_COLUMNS = {
    "index",
    "cuboid",
    "ix",
    "iy",
    "iz",
    "x",
    "y",
    "z",
    "n_gt",
    "n_rec",
    "observed",
    "set",
    "i",
    "j",
    "k",
}


def as_dict(v) -> dict:
    """``v`` when it is a dict, else an empty one (JSON of unknown shape)."""
    return v if isinstance(v, dict) else {}


def fmt_value(v) -> str:
    if isinstance(v, (bool, np.bool_)):  # never Python's True/False on the page
        return "yes" if v else "no"
    if v is None:
        return "–"
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    if isinstance(v, (float, np.floating)):
        return "nan" if not np.isfinite(v) else f"{float(v):.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt_value(x) for x in v)
    return str(v)


def parse_number(text: str):
    if text in ("True", "False", "true", "false"):  # a CSV's boolean column: shown as yes / no
        return text in ("True", "true")
    try:
        v = float(text)
    except ValueError:
        return text
    return int(v) if v.is_integer() and "." not in text and "e" not in text.lower() else v
