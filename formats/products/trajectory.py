"""Trajectory text files: TUM (``t x y z qx qy qz qw``) and KITTI (12 numbers per line).

Writers print the shortest text that reads back to the same float64 (lossless round trip).

TUM: one pose per line, time in seconds (parsed exactly to integer nanoseconds, no float
rounding), position, quaternion x y z w; ``#`` comments and blank lines are skipped.
KITTI: one row-major 3x4 matrix ``[R | t]`` per line; times come from an optional times file
(one time in seconds per line, as KITTI odometry's ``times.txt``). Without times a KITTI
trajectory has ``stamps_ns = None`` and is matched to scans by index.

Errors name the file and the line number.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import FormatError, TransformError
from mapqual.core.base.transforms import make_pose, matrix_to_quat, quat_normalize, quat_slerp
from mapqual.formats.files.atomic import atomic_path

_SECONDS = re.compile(r"^([+-]?)(\d*)(?:\.(\d*))?$")


def parse_seconds_ns(text: str) -> int:
    """Integer nanoseconds of a decimal seconds string, exactly ("1700000000.123456789")."""
    m = _SECONDS.match(text.strip())
    if m is None or (not m.group(2) and not m.group(3)):
        value = float(text)  # exponent notation: float precision is all there is
        if not np.isfinite(value):
            raise ValueError(f"time {text!r} is not finite")
        return int(round(value * 1e9))
    sign, whole, frac = m.group(1), m.group(2) or "0", (m.group(3) or "")
    frac = (frac + "000000000")[:9]  # digits beyond nanoseconds are dropped
    ns = int(whole) * 1_000_000_000 + int(frac)
    return -ns if sign == "-" else ns


def format_seconds(ns: int) -> str:
    ns = int(ns)
    sign = "-" if ns < 0 else ""
    ns = abs(ns)
    return f"{sign}{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


@dataclass
class Trajectory:
    """Poses of a body in a fixed frame: ``stamps_ns`` (N,) int64 or None, positions, quaternions."""

    stamps_ns: np.ndarray | None
    positions: np.ndarray  # (N, 3) float64
    quats: np.ndarray  # (N, 4) float64, x y z w
    source: str = ""

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    def matrices(self) -> np.ndarray:
        return (
            np.stack([make_pose(p, q) for p, q in zip(self.positions, self.quats)])
            if len(self)
            else np.empty((0, 4, 4))
        )

    def pose(self, i: int) -> np.ndarray:
        return make_pose(self.positions[i], self.quats[i])

    def interpolate(self, t_ns: int, max_gap: float) -> np.ndarray:
        """4x4 pose at ``t_ns``: linear + slerp between neighbours at most ``max_gap`` s apart."""
        if self.stamps_ns is None:
            raise TransformError(
                f"{self.source}: trajectory has no times; it can only be matched to scans by index"
            )
        st = self.stamps_ns
        i = int(np.searchsorted(st, t_ns, side="left"))
        if i < st.size and st[i] == t_ns:
            return self.pose(i)
        if i == 0 or i == st.size:
            raise TransformError(
                f"{self.source}: scan time {t_ns * 1e-9:.3f} s is outside the trajectory "
                f"[{st[0] * 1e-9:.3f}, {st[-1] * 1e-9:.3f}] s; mapqual does not extrapolate"
            )
        t0, t1 = int(st[i - 1]), int(st[i])
        gap = (t1 - t0) * 1e-9
        if gap > max_gap:
            raise TransformError(
                f"{self.source}: nearest trajectory poses at {t0 * 1e-9:.3f} s and {t1 * 1e-9:.3f} s are "
                f"{gap:.3g} s apart > --max-pose-gap {max_gap:g}"
            )
        a = (t_ns - t0) / (t1 - t0)
        return make_pose(
            (1 - a) * self.positions[i - 1] + a * self.positions[i],
            quat_slerp(self.quats[i - 1], self.quats[i], a),
        )

    @classmethod
    def from_matrices(cls, mats: np.ndarray, stamps_ns=None, source: str = "") -> Trajectory:
        mats = np.asarray(mats, dtype=np.float64)
        pos = mats[:, :3, 3].copy()
        quats = np.array([matrix_to_quat(m[:3, :3]) for m in mats]).reshape(-1, 4)
        st = None if stamps_ns is None else np.asarray(stamps_ns, dtype=np.int64)
        return cls(st, pos, quats, source)


def _lines(path: Path):
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FormatError(f"{path}: trajectory file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise FormatError(f"{path}: cannot read trajectory file ({err})") from err
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            yield no, s.replace(",", " ").split()


def read_tum(path: str | Path) -> Trajectory:
    path = Path(path)
    stamps, pos, quats = [], [], []
    for no, parts in _lines(path):
        if len(parts) != 8:
            raise FormatError(
                f"{path}:{no}: TUM line has {len(parts)} values; expected 8 (t x y z qx qy qz qw)"
            )
        try:
            stamps.append(parse_seconds_ns(parts[0]))
            vals = [float(v) for v in parts[1:]]
        except ValueError as err:
            raise FormatError(f"{path}:{no}: not a number in TUM line ({err})") from err
        if not np.all(np.isfinite(vals)):
            raise FormatError(f"{path}:{no}: TUM pose is not finite: {parts[1:]}")
        try:
            q = quat_normalize(vals[3:])
        except TransformError:
            raise FormatError(f"{path}:{no}: TUM quaternion has zero norm") from None
        pos.append(vals[:3])
        quats.append(q)
    if not stamps:
        raise FormatError(f"{path}: TUM trajectory has no poses")
    st = np.asarray(stamps, dtype=np.int64)
    bad = np.nonzero(np.diff(st) <= 0)[0]
    if bad.size:
        raise FormatError(
            f"{path}: TUM times must increase; pose {bad[0] + 2} is not after pose {bad[0] + 1}"
        )
    return Trajectory(st, np.asarray(pos, float), np.asarray(quats, float), str(path))


def read_kitti_times(path: str | Path) -> np.ndarray:
    path = Path(path)
    out = []
    for no, parts in _lines(path):
        if len(parts) != 1:
            raise FormatError(f"{path}:{no}: times file line has {len(parts)} values; expected 1 (seconds)")
        try:
            out.append(parse_seconds_ns(parts[0]))
        except ValueError as err:
            raise FormatError(f"{path}:{no}: not a time ({err})") from err
    return np.asarray(out, dtype=np.int64)


def read_kitti(path: str | Path, times: str | Path | None = None) -> Trajectory:
    path = Path(path)
    mats = []
    for no, parts in _lines(path):
        if len(parts) != 12:
            raise FormatError(
                f"{path}:{no}: KITTI line has {len(parts)} values; expected 12 (3x4 matrix, row-major)"
            )
        try:
            m = np.array([float(v) for v in parts]).reshape(3, 4)
        except ValueError as err:
            raise FormatError(f"{path}:{no}: not a number in KITTI line ({err})") from err
        R = m[:, :3]
        if (
            not np.all(np.isfinite(m))
            or not np.allclose(R @ R.T, np.eye(3), atol=1e-4)
            or np.linalg.det(R) < 0
        ):
            raise FormatError(f"{path}:{no}: KITTI pose is not a finite rigid transform")
        T = np.eye(4)
        T[:3] = m
        mats.append(T)
    if not mats:
        raise FormatError(f"{path}: KITTI trajectory has no poses")
    st = None
    if times is not None:
        st = read_kitti_times(times)
        if st.size != len(mats):
            raise FormatError(f"{times}: {st.size} times for {len(mats)} KITTI poses in {path}")
    return Trajectory.from_matrices(np.stack(mats), st, str(path))


def write_tum(path: str | Path, traj: Trajectory, provenance: dict | None = None) -> Path:
    path = Path(path)
    if traj.stamps_ns is None:
        raise FormatError(f"{path}: a TUM file needs times; the trajectory has none")
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        if provenance:
            fh.write(f"# {json.dumps(provenance, default=str)}\n")
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, p, q in zip(traj.stamps_ns, traj.positions, traj.quats):
            fh.write(format_seconds(t) + " " + " ".join(repr(float(v)) for v in (*p, *q)) + "\n")  # lossless
    return path


def write_kitti(path: str | Path, traj: Trajectory, times_path: str | Path | None = None) -> Path:
    """KITTI poses (no comment lines: KITTI tools do not accept them) and optional times file."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        for T in traj.matrices():
            fh.write(" ".join(repr(float(v)) for v in T[:3].ravel()) + "\n")  # shortest lossless text
    if times_path is not None:
        if traj.stamps_ns is None:
            raise FormatError(f"{times_path}: the trajectory has no times to write")
        with atomic_path(times_path) as tmp, open(tmp, "w") as fh:
            for t in traj.stamps_ns:
                fh.write(format_seconds(t) + "\n")
    return path


def read_trajectory(spec: str) -> Trajectory:
    """``tum:FILE`` or ``kitti:FILE[,TIMES]`` (a ``times.txt`` beside FILE is used if present)."""
    kind, _, rest = spec.partition(":")
    if kind == "tum" and rest:
        return read_tum(rest)
    if kind == "kitti" and rest:
        poses, _, times = rest.partition(",")
        if not times and (Path(poses).parent / "times.txt").exists():
            times = str(Path(poses).parent / "times.txt")
        return read_kitti(poses, times or None)
    raise FormatError(f"trajectory {spec!r}; expected tum:FILE or kitti:FILE[,TIMES]")
