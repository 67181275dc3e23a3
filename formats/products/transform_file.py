"""Rigid-transform files (what ``mapqual align`` writes and ``--transform`` reads), and the
compact ``--extrinsics`` forms.

File forms, chosen by content:

* text: 4 rows of 4 numbers (``#`` comment lines allowed, e.g. provenance);
* JSON: ``{"matrix": [[...] x4], "residuals": [...], "parent": ..., "child": ..., ...}``.

`write_transform` writes JSON when the name ends in ``.json`` (with residuals and
provenance), else the text form with provenance in a comment line. The matrix must be a
proper rigid transform (orthonormal rotation, last row ``0 0 0 1``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError, TransformError
from mapqual.core.base.transforms import check_transform, euler_to_quat, make_pose, quat_normalize
from mapqual.formats.files.atomic import atomic_path


@dataclass
class RigidTransform:
    matrix: np.ndarray
    parent: str | None = None
    child: str | None = None
    residuals: list | None = None
    meta: dict = field(default_factory=dict)


def read_transform_file(path: str | Path) -> RigidTransform:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FormatError(f"{path}: transform file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"{path}: cannot read transform file ({err})") from err
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise FormatError(f"{path}: invalid JSON at line {err.lineno}: {err.msg}") from err
        if "matrix" not in data:
            raise FormatError(f"{path}: JSON transform has no 'matrix' field (keys: {sorted(data)})")
        try:
            M = np.asarray(data["matrix"], dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise FormatError(f"{path}: 'matrix' is not numeric ({err})") from err
        if M.shape != (4, 4):
            raise FormatError(f"{path}: 'matrix' has shape {M.shape}; expected 4x4")
        meta = {k: v for k, v in data.items() if k not in ("matrix", "parent", "child", "residuals")}
        rt = RigidTransform(M, data.get("parent"), data.get("child"), data.get("residuals"), meta)
    else:
        rows = []
        for no, line in enumerate(text.splitlines(), 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 4:
                raise FormatError(f"{path}:{no}: transform row has {len(parts)} numbers; expected 4")
            try:
                rows.append([float(v) for v in parts])
            except ValueError as err:
                raise FormatError(f"{path}:{no}: not a number ({err})") from err
        if len(rows) != 4:
            raise FormatError(f"{path}: transform has {len(rows)} rows; expected 4 rows of 4 numbers")
        rt = RigidTransform(np.asarray(rows))
    try:
        check_transform(rt.matrix, str(path))
    except TransformError as err:
        raise FormatError(str(err)) from err
    return rt


def read_transform(path: str | Path) -> np.ndarray:
    """The 4x4 matrix of a transform file."""
    return read_transform_file(path).matrix


def write_transform(
    path: str | Path,
    T: np.ndarray,
    residuals=None,
    parent: str | None = None,
    child: str | None = None,
    provenance: dict | None = None,
    **extra,
) -> Path:
    path = Path(path)
    T = check_transform(np.asarray(T, dtype=np.float64), "transform to write")
    if provenance is None:
        from mapqual.core.base.provenance import provenance as make_prov

        provenance = make_prov()
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".json":
            data = {"matrix": T.tolist()}
            if parent is not None:
                data["parent"] = parent
            if child is not None:
                data["child"] = child
            if residuals is not None:
                data["residuals"] = (
                    np.asarray(residuals).tolist() if hasattr(residuals, "tolist") else residuals
                )
            data.update(extra)
            data["provenance"] = provenance
            tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
        else:
            lines = [f"# {json.dumps(provenance, default=str)}"]
            if parent or child:
                lines.append(f"# parent: {parent}  child: {child}")
            if residuals is not None:
                lines.append(f"# residuals: {json.dumps(np.asarray(residuals).tolist())}")
            lines += [" ".join(f"{v:.17g}" for v in row) for row in T]
            tmp.write_text("\n".join(lines) + "\n")
    return path


def parse_rigid_transform(spec: str, what: str = "--extrinsics") -> RigidTransform:
    """A transform from a file path or an inline ``"x y z qx qy qz qw"`` / ``"x y z roll pitch yaw"``."""
    spec = str(spec).strip()
    parts = spec.replace(",", " ").split()
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        vals = None
    if vals is None or len(parts) == 1:
        if not Path(spec).exists():
            raise FormatError(
                f"{what} {spec!r}: not a file, nor 'x y z qx qy qz qw', nor 'x y z roll pitch yaw'"
            )
        return read_transform_file(spec)
    if not np.all(np.isfinite(vals)):
        raise TransformError(f"{what} {spec!r}: values must be finite")
    if len(vals) == 7:
        if not any(vals[3:]):
            raise TransformError(f"{what} {spec!r}: the quaternion qx qy qz qw is zero (identity is 0 0 0 1)")
        return RigidTransform(make_pose(vals[:3], quat_normalize(vals[3:])))
    if len(vals) == 6:
        return RigidTransform(make_pose(vals[:3], euler_to_quat(*vals[3:])))
    raise FormatError(
        f"{what} {spec!r}: {len(vals)} numbers; expected 7 (x y z qx qy qz qw) or 6 (x y z roll pitch yaw)"
    )
