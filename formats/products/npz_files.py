"""mapqual's three ``.npz`` products told apart, for ``mapqual info``.

An ``.npz`` mapqual wrote names its ``format`` in its ``meta`` record: a stats grid
(`mapqual.formats.products.stats_file`), a cuboids file (`mapqual.formats.products.cuboid_file`)
or, for anything else, a grid, dense or sparse (`mapqual.formats.products.grid_npz`, whose loader reports
a file that is none of them). `describe_npz` is the ``grid`` kind's describer in the kinds
table (`mapqual.formats.kinds`).
"""

from __future__ import annotations

from pathlib import Path

from mapqual.formats.files.text_file import npz_format
from mapqual.formats.products.cuboid_file import CUBOIDS_FORMAT, load_cuboids
from mapqual.formats.products.grid_npz import is_sparse_grid, load_grid_npz
from mapqual.formats.products.stats_file import FORMAT_NAME as STATS_FORMAT
from mapqual.formats.products.stats_file import load_stats_npz


def describe_npz(path: str | Path) -> dict:
    """A stats grid, a cuboids file or a grid ``.npz`` described for ``mapqual info``."""
    p = Path(path)
    fmt = npz_format(p)
    if fmt == STATS_FORMAT:
        g = load_stats_npz(p)
        return {"path": str(p), "kind": "stats grid", **g.describe(), "metadata": g.metadata}
    if fmt == CUBOIDS_FORMAT:
        cs = load_cuboids(p)
        return {
            "path": str(p),
            "kind": "cuboids",
            "cuboids": len(cs),
            "n": int(cs.gt.shape[1]),
            "res": cs.res,
            "cuboid": cs.cuboid,
            "with_reconstruction": cs.rec is not None,
            "u_occ": int(cs.occ.sum()),
            "observed": int(cs.observed.sum()),
            "metadata": cs.metadata,
        }
    grid = load_grid_npz(p)
    desc = grid.describe()
    desc["grid_kind"] = desc.pop("kind")  # logodds | probability | binary
    desc["layout"] = "sparse" if is_sparse_grid(p) else "dense"
    georef = grid.metadata.get("georef") or (grid.metadata.get("provenance") or {}).get("georef")
    if isinstance(georef, dict):  # --recentre: the shift its coordinates carry (formats/clouds/georef.py)
        desc["recentred_by"] = georef.get("shift")
    return {"path": str(p), "kind": "grid", **desc, "metadata": grid.metadata}
