"""``mapqual report RUN... -o report.html``: one self-contained page of what runs produced."""

from __future__ import annotations

from pathlib import Path

import click

from mapqual_cli import CONTEXT_SETTINGS


@click.command("report", context_settings=CONTEXT_SETTINGS)
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="HTML page to write (.html).",
)
@click.option("--title", default=None, help="Page title (default: the run folders' names).")
def report(runs, output, title):
    """Gather what one or several RUN folders produced into one HTML page.

    RUN is a run or study folder (or a single output file). Outputs are recognised by the
    files present: worlds, bags, maps and reference grids, eval-metrics folders, stats
    grids, indicator tests, predictors and predictions, plan-nbv / explore folders,
    degradation studies, the demo. The page embeds every picture (base64), inline CSS, no
    external resource: it opens offline. It lists the command lines that produced the
    outputs, taken from their provenance records.
    """
    from mapqual.core.base.errors import ReportError
    from mapqual.core.base.provenance import provenance
    from mapqual_cli import ui
    from mapqual_cli.report.gather import collect_report
    from mapqual_cli.report.html import write_report_html

    if output.suffix.lower() not in (".html", ".htm"):
        raise ReportError(f"-o {output}: the report is an HTML page; name it *.html")
    for r in runs:
        if not r.exists():
            raise ReportError(f"{r}: no such run folder or file")
    from mapqual.formats.files.ownership import check_replaceable

    check_replaceable(output, "-o", "mapqual-report")  # a previous report, never someone's page
    rep = collect_report(list(runs), title)
    prov = provenance(parameters={"runs": [str(r) for r in runs], "title": title})
    write_report_html(rep, output, prov)
    counts: dict[str, int] = {}
    for s in rep.sections:
        counts[s.kind] = counts.get(s.kind, 0) + 1
    figures = sum(len(s.figures) for s in rep.sections)
    rows = [
        ("runs", ui.Value([str(r) for r in runs], ", ".join(str(r) for r in runs))),
        ("sections", len(rep.sections)),
        ("kinds", ui.Value(counts, ", ".join(f"{k} ×{n}" if n > 1 else k for k, n in counts.items()))),
        ("figures", figures),
        ("commands", len(rep.steps) or len(rep.commands())),
        ("size", ui.num(output.stat().st_size / 1e6, ".1f", "MB")),
        ("written", str(output)),
    ]
    notes = [n for s in rep.sections for n in s.notes]
    if notes:
        rows.append(("notes", ui.Value(notes, "; ".join(notes[:5]) + (" ..." if len(notes) > 5 else ""))))
    ui.summary_table(f"report -> {output}", rows, ("", ""))
