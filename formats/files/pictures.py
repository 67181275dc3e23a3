"""Pictures (PNG, PDF, SVG, JPEG) written atomically, each saying what produced it.

`save_figure` is the one way mapqual writes a matplotlib figure: the format comes from the
suffix, and the format's metadata fields carry the producer (``Software`` / ``Creator``) and
the provenance of the command that runs (``Description`` / ``Subject``: JSON with the
command line — every parameter the user gave —, library versions and time), unless the
caller passes its own description. JPEG has no such fields: a comment segment carries it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from mapqual.formats.files.atomic import atomic_path

PICTURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")  # what matplotlib writes and mapqual accepts
PICTURE_META = {
    ".png": ("Software", "Description"),
    ".pdf": ("Creator", "Subject"),
    ".svg": ("Creator", "Description"),
}


def save_figure(
    fig, path: str | os.PathLike, software: str = "mapqual", description: str | None = None, **savefig_kw
) -> Path:
    """Write ``fig`` to ``path`` (format by suffix) with its metadata; returns the path."""
    path = Path(path)
    sfx = path.suffix.lower()
    keys = PICTURE_META.get(sfx)
    if description is None:
        from mapqual.core.base.provenance import provenance

        description = json.dumps(provenance(), default=str)
    meta = {keys[0]: software, keys[1]: description} if keys else None
    if sfx in (".jpg", ".jpeg"):  # no metadata fields: a JPEG comment segment carries the same text
        savefig_kw = {**savefig_kw, "pil_kwargs": {"comment": f"{software} {description}".encode()}}
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=sfx.lstrip(".").replace("jpeg", "jpg") or "png", metadata=meta, **savefig_kw)
    return path
