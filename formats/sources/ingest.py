"""Ingest: any scan source streamed into mapqual's scan log (what ``mapqual ingest`` does).

`write_source_to_scanlog` copies an opened source scan by scan (atomic: nothing is left
on an error); `ingest_to_scanlog` opens the source first. Neither prints: progress goes to
an optional ``progress(n)`` callback (scans read since the last call).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from mapqual.core.base.errors import ConfigError, IngestError
from mapqual.formats.sources.base import IngestOptions


def check_scanlog_output(source_path, output, check_place: Callable[[Path], None] | None = None) -> None:
    """ConfigError unless ``output`` may become a scan log of ``source_path``: not the source,
    named ``*.mcap``, and not someone else's file (only a previous scan log is replaced).
    ``check_place(output)`` (the CLI's output-folder check) runs before the ownership test."""
    from mapqual.formats.files.ownership import check_replaceable

    src_p, out_p = Path(source_path), Path(output)
    if out_p.exists() and src_p.exists() and out_p.resolve() == src_p.resolve():
        raise ConfigError(f"-o {output}: the output would overwrite the source")
    if out_p.suffix.lower() != ".mcap":
        raise ConfigError(f"-o {output}: a scan log is an MCAP file; name it *.mcap")
    if check_place is not None:
        check_place(out_p)  # before reading the recording, not after
    check_replaceable(out_p, "-o", "mapqual-scanlog")  # never someone's recording


def write_source_to_scanlog(
    src, output, options: IngestOptions, progress: Callable[[int], None] | None = None
):
    """Stream an opened scan source into a scan log (atomic; nothing written on error)."""
    from mapqual.core.base.provenance import provenance
    from mapqual.formats.recordings.scanlog import ScanLogWriter

    prov = provenance(parameters=asdict(options), source=str(src.path))
    writer = ScanLogWriter(Path(output), fixed_frame=src.frame_id, provenance=prov).open()
    try:
        last = 0
        for scan in src:
            writer.write(scan)
            if progress is not None:
                progress(src.summary.scans_read - last)
                last = src.summary.scans_read
        if src.summary.scans_kept == 0:
            raise IngestError(f"{src.path}: no scan kept{src.summary.why_none()}; nothing written")
        if progress is not None:  # the rest: scans outside --start/--end complete the bar
            progress(max(src.summary.scans_read, len(src)) - last)
        rc = getattr(src, "recentring", None)
        if rc is not None:  # the shift the logged scans carry (--recentre), read back by build-map
            writer.provenance["georef"] = rc.record()
        return writer.close(src.summary, source=str(src.path), notes=getattr(src, "notes", {}))
    except BaseException:
        writer.abort()
        raise


def ingest_to_scanlog(
    source_path, output, options: IngestOptions | None = None, progress: Callable[[int], None] | None = None
):
    """Library-level ingest (no terminal output): returns ``(scan log path, source)``."""
    from mapqual.formats.sources.registry import open_scan_source

    options = options if options is not None else IngestOptions()
    check_scanlog_output(source_path, output)
    src = open_scan_source(source_path, options)
    return write_source_to_scanlog(src, output, options, progress), src
