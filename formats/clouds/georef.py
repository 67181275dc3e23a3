"""Geo-referenced coordinates (UTM and the like) moved near the origin: ``--recentre``.

OctoMap's keys cover ±32768 voxels (±3276.8 m at 0.1 m) and float32 holds 24 significant bits
(6.25 cm steps at x ≈ 551 152 m), so a survey in UTM cannot be mapped where it lies. A
recentring subtracts one shift ``s`` from every point and sensor origin: the map frame is
``x_map = x_file - s``. ``--recentre`` (`parse_recentre`) chooses ``s``:

* ``auto`` (the default): only when needed — some coordinate beyond `recentre_limit` (10 km,
  or half of OctoMap's key range at the map's resolution if that is less: 1638.4 m at 0.1 m) —
  and only on the axes that need it, where the shift brings the box nearer the origin. The
  shift is the LAS/LAZ header's offset rounded to 1 m (the first LAS file of the sources),
  else the bounding-box minimum (of the first scan, or of build-reference's sources) rounded
  down to 1 m. A source that already carries a shift (a scan log ingested with one) keeps it;
* ``none``: coordinates as stored;
* ``X Y Z`` (or ``X,Y,Z``): that shift;
* a file mapqual wrote (grid ``.npz``/``.ot``/``.bt``, scan log ``.mcap``, a ``.json`` sidecar):
  the shift stored in it, so a second file of the same survey lands in the same frame.

Whole metres keep voxel boundaries where they were for every resolution that divides 1 m. The
shift, how it was chosen and the CRS the source declares (LAS WKT / GeoTIFF keys, E57
``coordinateMetadata``) are recorded as ``provenance["georef"]`` (`Recentring.record`) in every
grid, scan log and result; `stored_georef` finds it again (also through ``source_provenance``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError, FormatError
from mapqual.core.base.grid import KEY_OFFSET

RECENTRE_LIMIT_M = 10_000.0  # float32 steps reach 1 mm beyond 8192 m: recentre beyond 10 km at any res
RECENTRE_MODES = ("auto", "none")
STORED_SUFFIXES = (".npz", ".ot", ".bt", ".mcap", ".json")


def recentre_limit(res: float | None) -> float:
    """Largest |coordinate| ``auto`` leaves alone: 10 km, or half the key range at ``res``."""
    if res is None or not res > 0:
        return RECENTRE_LIMIT_M
    return min(RECENTRE_LIMIT_M, KEY_OFFSET * float(res) / 2)


@dataclass(frozen=True)
class RecentreSpec:
    """A parsed ``--recentre``: ``mode`` auto | none | shift | file."""

    mode: str
    shift: tuple[float, float, float] | None = None
    file: str | None = None
    stored: dict | None = None  # the file's georef record (mode "file")

    @property
    def text(self) -> str:
        if self.mode == "shift":
            assert self.shift is not None
            return " ".join(f"{v:g}" for v in self.shift)
        return str(self.file) if self.mode == "file" else self.mode


def parse_recentre(value) -> RecentreSpec:
    """``auto`` | ``none`` | ``"X Y Z"`` / ``"X,Y,Z"`` | a file holding a stored shift."""
    if isinstance(value, RecentreSpec):
        return value
    if value is None:
        return RecentreSpec("auto")
    if isinstance(value, (tuple, list, np.ndarray)) and len(value) == 3:
        value = " ".join(str(float(v)) for v in value)
    text = str(value).strip()
    if text.lower() in RECENTRE_MODES:
        return RecentreSpec(text.lower())
    parts = text.replace(",", " ").split()
    if len(parts) == 3:
        try:
            shift = tuple(float(v) for v in parts)
        except ValueError:
            shift = None
        if shift is not None:
            if not all(math.isfinite(v) for v in shift):
                raise ConfigError(
                    f"{{parameter}} needs three finite numbers X Y Z; got {text!r}", parameter="recentre"
                )
            return RecentreSpec("shift", (shift[0], shift[1], shift[2]))
    p = Path(text)
    if p.suffix.lower() in STORED_SUFFIXES and p.is_file():
        stored = read_stored_georef(p)
        return RecentreSpec("file", file=str(p), stored=stored)
    raise ConfigError(
        "{parameter} must be auto, none, a shift 'X Y Z' (metres) or a file mapqual wrote "
        f"({', '.join(STORED_SUFFIXES)}) whose stored shift is reused; got {text!r}",
        parameter="recentre",
    )


# ------------------------------------------------------------------------- stored records
def stored_georef(meta: dict | None) -> dict | None:
    """The ``georef`` record in a file's metadata: top level, in its provenance, or in the
    provenance of what it was made from (``source_provenance``, e.g. after ``convert``)."""
    seen = 0
    while isinstance(meta, dict) and seen < 8:
        seen += 1
        if isinstance(meta.get("georef"), dict):
            return meta["georef"]
        prov = meta.get("provenance")
        if isinstance(prov, str):  # a scan log keeps its provenance as JSON text
            try:
                prov = json.loads(prov)
            except ValueError:
                prov = None
        if isinstance(prov, dict) and isinstance(prov.get("georef"), dict):
            return prov["georef"]
        for key in ("meta", "metadata"):  # a table's NAME.csv.json, a cuboids file's record
            if isinstance(meta.get(key), dict) and stored_georef(meta[key]) is not None:
                return stored_georef(meta[key])
        meta = meta.get("source_provenance") or (
            prov.get("source_provenance") if isinstance(prov, dict) else None
        )
    return None


def read_stored_georef(path) -> dict | None:
    """The georef record of a file mapqual wrote (None when it stores none: not recentred)."""
    p = Path(path)
    suffix = p.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                if "meta" not in z.files:
                    raise FormatError(f"{p}: not a file mapqual wrote (no metadata record)")
                meta = json.loads(str(z["meta"]))
        elif suffix in (".ot", ".bt"):
            from mapqual.formats.octomap.tree_files import _parse_header

            with open(p, "rb") as fh:
                head = fh.read(1 << 20)
            meta = {"provenance": _parse_header(head, str(p))["provenance"]}
        elif suffix == ".mcap":
            from mapqual.formats.recordings.scanlog import read_scanlog_meta

            meta = read_scanlog_meta(p)
        else:
            meta = json.loads(p.read_text())
    except (OSError, ValueError) as err:
        raise FormatError(f"{p}: cannot read its stored recentring shift ({err})") from err
    return stored_georef(meta if isinstance(meta, dict) else None)


def georef_shift(record: dict | None) -> np.ndarray:
    """The shift of a georef record (zeros when there is none: coordinates as surveyed)."""
    if not record or record.get("shift") is None:
        return np.zeros(3)
    return np.asarray(record["shift"], dtype=np.float64).reshape(3)


def same_crs(a: dict | None, b: dict | None) -> bool:
    """Whether two CRS records name the same system (unknown on either side: not contradicted)."""
    if not a or not b:
        return True
    if a.get("epsg") is not None and b.get("epsg") is not None:
        return int(a["epsg"]) == int(b["epsg"])
    if a.get("wkt") and b.get("wkt"):
        return " ".join(str(a["wkt"]).split()) == " ".join(str(b["wkt"]).split())
    if a.get("geokeys") and b.get("geokeys"):
        return a["geokeys"] == b["geokeys"]
    return True


def crs_name(crs: dict | None) -> str:
    """How messages name a CRS record."""
    if not crs:
        return "no CRS"
    if crs.get("epsg") is not None:
        return f"EPSG:{crs['epsg']}" + (f" ({crs['name']})" if crs.get("name") else "")
    return crs.get("name") or (str(crs.get("wkt", ""))[:60] + "...") or "a CRS"


def shift_text(shift) -> str:
    """``(551000, 5800000, 0)``: a shift for messages (metres, no exponent)."""
    return "(" + ", ".join(f"{float(v):.10g}" for v in np.asarray(shift).reshape(3)) + ")"


def source_hint(paths) -> dict:
    """What the files say before their points are read: the first LAS/LAZ file's header
    offset, box and CRS, else the first E57 file's ``coordinateMetadata``."""
    hint: dict = {}
    e57_read = False
    for p in [Path(q) for q in paths]:
        suffix = p.suffix.lower()
        if suffix in (".las", ".laz") and "offset" not in hint:  # the first LAS file speaks
            from mapqual.formats.clouds.survey import las_georef

            g = las_georef(p)
            hint.update(offset=g["offset"], box=(g["min"], g["max"]), file=str(p))
            if g["crs"] and "crs" not in hint:
                hint["crs"] = g["crs"]
        elif suffix == ".e57" and "crs" not in hint and not e57_read:  # the first E57 file speaks
            from mapqual.formats.clouds.survey import e57_crs

            e57_read = True
            crs = e57_crs(p)
            if crs:
                hint["crs"] = crs
        if "offset" in hint and "crs" in hint:
            break
    return hint


# ------------------------------------------------------------------------- the decision
class Recentring:
    """One output's recentring: ``shift = base + delta`` (recorded), where ``base`` is the
    shift the source's coordinates already carry (a scan log's) and ``delta`` what is
    subtracted now. ``auto`` stays `pending` until `decide` sees the coordinates."""

    def __init__(self, spec=None, res: float | None = None, hint: dict | None = None, name: str = ""):
        self.spec = parse_recentre(spec)
        self.res = res
        self.hint = dict(hint or {})
        self.name = name
        stored = self.hint.get("stored")
        self.base = georef_shift(stored)
        self.crs = self.hint.get("crs") or (stored or {}).get("crs")
        self.delta: np.ndarray | None = None
        self.how = ""
        mode = self.spec.mode
        if mode == "none":
            self._set(np.zeros(3), "--recentre none: coordinates as stored")
        elif mode == "shift":
            self._set(
                np.asarray(self.spec.shift, dtype=np.float64) - self.base, f"--recentre {self.spec.text}"
            )
        elif mode == "file":
            st = self.spec.stored
            if st and st.get("crs") and self.crs and not same_crs(st["crs"], self.crs):
                raise ConfigError(
                    f"{name}: its CRS {crs_name(self.crs)} differs from {crs_name(st['crs'])} of "
                    f"{self.spec.file}; {{parameter}} reuses a shift within one CRS only",
                    parameter="recentre",
                )
            self._set(georef_shift(st) - self.base, f"the shift stored in {self.spec.file}")
            if self.crs is None and st:
                self.crs = st.get("crs")
        elif stored is not None and np.any(self.base != 0):
            self._set(np.zeros(3), f"auto: kept the shift {name} carries")
        elif "offset" in self.hint and "box" in self.hint:  # LAS: decided from the header
            lo, hi = self.hint["box"]
            self.decide(lo, hi)

    def _set(self, delta: np.ndarray, how: str) -> None:
        self.delta = np.asarray(delta, dtype=np.float64).reshape(3)
        self.how = how

    @property
    def pending(self) -> bool:
        return self.delta is None

    @property
    def shifting(self) -> bool:
        """Whether points move (a non-zero delta once decided)."""
        return self.delta is not None and bool(np.any(self.delta != 0))

    @property
    def shift(self) -> np.ndarray:
        return self.base + (self.delta if self.delta is not None else 0.0)

    def decide(self, lo, hi) -> None:
        """``auto`` on a box (file coordinates): shift the axes beyond `recentre_limit`."""
        if not self.pending:
            return
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        limit = recentre_limit(self.res)
        need = np.maximum(np.abs(lo), np.abs(hi)) > limit
        if not need.any():
            self._set(np.zeros(3), f"auto: not needed (every |coordinate| <= {limit:g} m)")
            return

        def nearer(s: np.ndarray) -> np.ndarray:
            return np.maximum(np.abs(lo - s), np.abs(hi - s)) < np.maximum(np.abs(lo), np.abs(hi))

        base, what = np.floor(lo), "bounding-box minimum"
        if "offset" in self.hint:  # the header's offset where it helps (an offset of 0 does not)
            offset = np.round(np.asarray(self.hint["offset"], dtype=np.float64))
            use = nearer(offset) & need
            if use.any():
                base = np.where(use, offset, base)
                what = "LAS offset" + (f" of {Path(self.hint['file']).name}" if self.hint.get("file") else "")
                what += "" if (use == need).all() else " (box minimum where it is 0)"
        # only where the shift brings the box nearer (a few far returns of a scan near 0 stay put)
        need &= nearer(base)
        if not need.any():
            self._set(np.zeros(3), f"auto: no shift brings the coordinates nearer the origin ({what})")
            return
        self._set(
            np.where(need, base, 0.0), f"auto: {what} rounded to 1 m (|coordinates| beyond {limit:g} m)"
        )

    def decide_points(self, points: np.ndarray, M: np.ndarray | None = None, origin=None) -> None:
        """``auto`` on a scan: its points (times ``M``, in float64) and sensor origin."""
        if not self.pending:
            return
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if M is not None:
            p = p @ np.asarray(M[:3, :3], dtype=np.float64).T + np.asarray(M[:3, 3], dtype=np.float64)
        if origin is not None:
            p = np.vstack([p, np.asarray(origin, dtype=np.float64).reshape(1, 3)])
        p = p[np.isfinite(p).all(axis=1)]
        if len(p):
            self.decide(p.min(axis=0), p.max(axis=0))

    def matrix(self) -> np.ndarray:
        """The 4x4 translation by ``-delta`` (identity while pending or not shifting)."""
        T = np.eye(4)
        if self.delta is not None:
            T[:3, 3] = -self.delta
        return T

    def record(self) -> dict:
        """The ``georef`` record stored with an output."""
        return {
            "shift": [float(v) for v in self.shift],
            "crs": self.crs,
            "how": self.how or "auto: no coordinate seen",
            "recentre": self.spec.text,
        }


# ------------------------------------------------------------------------- comparing grids
class ComparisonFrame:
    """The frame eval-metrics compares in (``--recentre`` of eval-metrics).

    ``auto``: the grids must carry the same shift and CRS (a grid without a record: shift 0,
    CRS unknown), else a `ConfigError` names both files and ``--recentre``; a point cloud
    voxelised on the fly takes the grids' shift (`recentring`). ``X Y Z`` or a FILE: every grid
    is moved into that shift's frame by whole voxels (`take`), clouds are shifted by it.
    ``none``: grids compared as stored, clouds read as stored."""

    def __init__(self, recentre=None):
        self.spec = parse_recentre(recentre)
        self.record: dict | None = None  # the frame's georef (auto: the first grid's)
        self.first: str | None = None  # "--map FILE" that set it
        if self.spec.mode == "shift":
            self.record = {
                "shift": list(self.spec.shift or (0, 0, 0)),
                "crs": None,
                "how": f"--recentre {self.spec.text}",
            }
        elif self.spec.mode == "file":
            st = self.spec.stored or {}
            self.record = {
                "shift": list(georef_shift(st)),
                "crs": st.get("crs"),
                "how": f"the shift of {self.spec.file}",
            }

    def take(self, grid, what: str):
        """``grid`` (a `VoxelGrid`, or a `CuboidSet` which cannot move) in the frame;
        ``what`` names it (``--map FILE``)."""
        from mapqual.core.base.grid import VoxelGrid

        mode = self.spec.mode
        if mode == "none":
            return grid
        rec = stored_georef(getattr(grid, "metadata", None))
        shift, crs = georef_shift(rec), (rec or {}).get("crs")
        if self.record is None:  # auto: the first grid sets the frame
            self.record = {"shift": [float(v) for v in shift], "crs": crs, "how": f"as stored in {what}"}
            self.first = what
            return grid
        target, tcrs = georef_shift(self.record), self.record.get("crs")
        if not same_crs(crs, tcrs):
            other = self.first or f"--recentre {self.spec.text}"
            raise ConfigError(
                f"{what} is in {crs_name(crs)}, {other} in {crs_name(tcrs)}: not one coordinate system; "
                "reproject one of them (no --recentre shift can align two CRSs)"
            )
        if crs and not tcrs:
            self.record["crs"] = crs
        if np.array_equal(shift, target):
            return grid
        if mode == "auto":
            assert self.first is not None
            pairs = [(what, shift), (self.first, target)]
            refs = [w for w, _ in pairs if w.startswith("--reference ")]
            frame_of = (refs[0] if refs else self.first).split(" ", 1)[-1]  # move into the reference's
            res = getattr(grid, "res", None)
            # farther apart than the whole key range: no voxel of one can land on a voxel of the other
            if res and np.any(np.abs(shift - target) >= 2 * KEY_OFFSET * float(res)):
                local = [w.split(" ", 1)[-1] for w, s in pairs if not np.any(s)]
                survey = [w.split(" ", 1)[-1] for w, s in pairs if np.any(s)]
                fix = (
                    f"rebuild {local[0]} from poses in the survey's coordinates (--pose 'static:X Y Z ...', "
                    f"--transform) with --recentre {survey[0]}"
                    if local and survey
                    else f"rebuild one with the other's shift (--recentre {frame_of})"
                )
                raise ConfigError(
                    f"{pairs[1][0]} is recentred by {shift_text(target)} m, {what} by {shift_text(shift)} m: "
                    f"not one frame, and too far apart to move one onto the other (beyond OctoMap's key "
                    f"range at {float(res):g} m); {fix}",
                )
            raise ConfigError(
                f"{pairs[1][0]} is recentred by {shift_text(target)} m, {what} by {shift_text(shift)} m: "
                f"not one frame; {{parameter}} {frame_of} moves the other into its frame (whole voxels), "
                f"or rebuild the map with --recentre {frame_of}",
                parameter="recentre",
            )
        if not isinstance(grid, VoxelGrid):
            raise ConfigError(
                f"{what} is recentred by {shift_text(shift)} m, not {shift_text(target)}: a cuboids file "
                "cannot be moved; extract it again with the grids recentred alike",
                parameter="recentre",
            )
        steps = (shift - target) / float(grid.res)
        moved = np.asarray(grid.origin_key) + np.round(steps)
        if np.any(moved < 0) or np.any(moved + np.asarray(grid.values.shape) > 2 * KEY_OFFSET):
            raise ConfigError(
                f"{what}: moving it from shift {shift_text(shift)} to {shift_text(target)} m puts it beyond "
                f"OctoMap's key range at {grid.res:g} m: the files were not mapped in one frame; rebuild the "
                "map whose poses are not in the survey's coordinates from poses in them (--pose "
                "'static:X Y Z ...', --transform) with the other's shift (build-map --recentre FILE)",
                parameter="recentre",
            )
        keys = np.round(steps)
        if not np.allclose(steps, keys, rtol=0, atol=1e-6):
            raise ConfigError(
                f"{what}: moving it from shift {shift_text(shift)} to {shift_text(target)} m is not a whole "
                f"number of {grid.res:g} m voxels; {{parameter}} needs shifts that differ by whole voxels",
                parameter="recentre",
            )
        meta = dict(grid.metadata) | {"georef": {**(rec or {}), "shift": [float(v) for v in target]}}
        return VoxelGrid(
            grid.values,
            grid.res,
            np.asarray(grid.origin_key) + keys.astype(np.int64),
            grid.kind,
            grid.frame_id,
            meta,
        )

    def cloud_spec(self) -> RecentreSpec:
        """The ``recentre`` of a point cloud voxelised on the fly into this frame (its CRS is
        checked against the frame's by `Recentring`)."""
        if self.spec.mode == "none" or (self.spec.mode == "auto" and self.record is None):
            return self.spec  # none, or auto before any grid: the cloud decides for itself
        where = self.first if self.spec.mode == "auto" and self.first else f"--recentre {self.spec.text}"
        return RecentreSpec("file", file=where, stored=dict(self.record or {}))

    def result_record(self) -> dict | None:
        """The georef record of the comparison (None with ``none``)."""
        if self.spec.mode == "none":
            return None
        return dict(self.record or {"shift": [0.0, 0.0, 0.0], "crs": None, "how": "no grid seen"})


__all__ = [
    "ComparisonFrame",
    "RECENTRE_LIMIT_M",
    "Recentring",
    "RecentreSpec",
    "crs_name",
    "georef_shift",
    "parse_recentre",
    "read_stored_georef",
    "recentre_limit",
    "same_crs",
    "shift_text",
    "source_hint",
    "stored_georef",
]
