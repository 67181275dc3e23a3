"""Simulated experiments (thesis §3.2.1): where the robot goes and when the lidar fires.

* ``random`` — TELEPORT/RANDOM: ``stops`` uniform random free positions with random yaw,
  ``scans_per_stop`` sweeps at each (consecutive sensor periods; teleports take no time);
* ``waypoints FILE`` — drive straight between listed (x, y) points at ``speed``, turning in
  place at ``yaw_rate`` at each waypoint, one sweep per sensor period;
* ``front`` / ``lat`` — one straight line of ``line_length`` at ``speed`` toward one asset
  (ending ``clearance`` m from its footprint) or alongside it (passing at that same
  distance at mid-line): same duration and the same minimum distance to the asset centre;
  both use the same approach side for a seed, so a FRONT and a LAT run compare;
* ``stops FILE`` — given poses (``x y yaw`` rows, or TUM ``t x y z qx qy qz qw``), with
  ``scans_per_stop`` sweeps each (the NBV planner writes such files).

`Experiment` is iterable (len = number of sweeps) and yields `SimFrame`: the stamp, the true
base pose, the noisy mapping pose (thesis Table 3.2 levels, per sweep) and the organized sweep.
A sweep is taken from its stamp's pose, as if the robot stood still while the lidar turned,
unless ``motion_during_sweep`` (drives only: waypoints, front, lat): then every column is
cast from the pose at its own firing time on the driven path (`LidarModel.column_times_ns`),
so the sweep is skewed as a real spinning lidar's is, and `SimFrame.sweep_poses` holds the
true poses during the sweep (what the bag's ``/tf`` then records, `SWEEP_POSE_SAMPLES` of them).
Seeds: the trajectory, the range noise and the pose noise draw from separate streams, so
switching one noise off leaves the rest identical.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import SimulationError
from mapqual.core.base.textio import read_text_file
from mapqual.core.base.transforms import euler_to_quat, make_pose, quat_to_euler
from mapqual.core.sim.config import EXPERIMENTS, ExperimentConfig
from mapqual.core.sim.lidar import LidarScan, LidarSimulator
from mapqual.core.sim.noise import RangeNoise, perturb_pose, pose_noise_sigmas
from mapqual.core.sim.world import World

SWEEP_POSE_SAMPLES = 11  # true poses recorded per sweep moving during the sweep (every ~10 ms at 10 Hz)


@dataclass
class SimFrame:
    index: int
    stamp_ns: int
    stop: int  # stop / waypoint-segment index
    true_pose: np.ndarray  # 4x4 base pose in the world
    mapping_pose: np.ndarray  # 4x4, true pose + localisation noise
    sweep: LidarScan
    # [(ns after stamp_ns, 4x4 true base pose)] while the sweep is taken; None: at rest (true_pose)
    sweep_poses: list | None = None


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), 31337, stream]))


def _read_rows(path: Path) -> list[tuple[int, list[float]]]:
    if not Path(path).exists():
        raise SimulationError(f"{path}: no such file")
    rows = []
    for i, line in enumerate(
        read_text_file(path, "waypoint/stops file", SimulationError).splitlines(), start=1
    ):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        try:
            rows.append((i, [float(p) for p in parts]))
        except ValueError as err:
            if rows:  # only a first line may be a header
                raise SimulationError(f"{path}:{i}: not a row of numbers: {line!r}") from err
    if not rows:
        raise SimulationError(f"{path}: no rows of numbers")
    if not all(np.all(np.isfinite(v)) for _, v in rows):
        bad = next(i for i, v in rows if not np.all(np.isfinite(v)))
        raise SimulationError(f"{path}:{bad}: non-finite value")
    return rows


def _check_free(world: World, xy: np.ndarray, radius: float, what: str) -> None:
    lim = world.half - radius
    xy = np.atleast_2d(xy)
    out = np.any(np.abs(xy) > lim, axis=1)
    if out.any():
        p = xy[np.argmax(out)]
        raise SimulationError(
            f"{what}: ({p[0]:.3f}, {p[1]:.3f}) is outside the world (|x|, |y| <= {lim:g} m for a {radius} m "
            "robot)"
        )
    free = world.is_free(xy, radius)
    if not free.all():
        p = xy[np.argmin(free)]
        raise SimulationError(
            f"{what}: ({p[0]:.3f}, {p[1]:.3f}) collides with an asset (robot radius {radius} m)"
        )


def read_waypoints(path: str | Path, world: World, robot_radius: float = 0.5) -> np.ndarray:
    """(K, 2) waypoints from a CSV/TXT of ``x y`` rows (extra columns ignored), all inside and free."""
    rows = _read_rows(Path(path))
    pts = []
    for line, v in rows:
        if len(v) < 2:
            raise SimulationError(f"{path}:{line}: a waypoint needs x and y; got {v}")
        _check_free(world, np.array(v[:2]), robot_radius, f"{path}:{line}: waypoint")
        pts.append(v[:2])
    if len(pts) < 2:
        raise SimulationError(f"{path}: a waypoint experiment needs at least 2 waypoints; got {len(pts)}")
    return np.array(pts)


def read_stops(path: str | Path, world: World, robot_radius: float = 0.5) -> list[np.ndarray]:
    """4x4 base poses from ``x y yaw`` rows or a TUM trajectory (``t x y z qx qy qz qw``)."""
    poses = []
    for line, v in _read_rows(Path(path)):
        if len(v) == 3:
            T = make_pose([v[0], v[1], 0.0], euler_to_quat(0.0, 0.0, v[2]))
        elif len(v) == 8:
            T = make_pose(v[1:4], v[4:8])
        else:
            raise SimulationError(
                f"{path}:{line}: expected 'x y yaw' or TUM 't x y z qx qy qz qw'; got {len(v)} values"
            )
        _check_free(world, T[:2, 3], robot_radius, f"{path}:{line}: stop")
        poses.append(T)
    return poses


def _base_pose(x: float, y: float, yaw: float) -> np.ndarray:
    return make_pose([x, y, 0.0], euler_to_quat(0.0, 0.0, yaw))


class DrivenPath:
    """A drive through keyframes ``(t s, x, y, yaw)``, linear in x, y and yaw between them;
    ``pose(t)`` is the base pose at any time (the last keyframe's after the end)."""

    def __init__(self, keys: list[tuple[float, float, float, float]]) -> None:
        self.t = np.array([k[0] for k in keys])
        xyz = np.array([k[1:] for k in keys])
        self.xyyaw = np.c_[xyz[:, :2], np.unwrap(xyz[:, 2])]

    def segment(self, tk: float) -> tuple[int, float]:
        t = self.t
        seg = int(min(np.searchsorted(t, tk, side="right") - 1, len(t) - 2))
        a = 0.0 if t[seg + 1] == t[seg] else min((tk - t[seg]) / (t[seg + 1] - t[seg]), 1.0)
        return seg, a

    def pose(self, tk: float) -> np.ndarray:
        seg, a = self.segment(tk)
        x, y, th = (1 - a) * self.xyyaw[seg] + a * self.xyyaw[seg + 1]
        return _base_pose(x, y, th)

    def poses(self, ts: np.ndarray) -> np.ndarray:
        """(N, 4, 4) base poses at the times ``ts`` (s), vectorised `pose`."""
        t = self.t
        ts = np.asarray(ts, dtype=np.float64)
        seg = np.minimum(np.searchsorted(t, ts, side="right") - 1, len(t) - 2)
        span = t[seg + 1] - t[seg]
        a = np.where(span == 0, 0.0, np.minimum((ts - t[seg]) / np.where(span == 0, 1.0, span), 1.0))[:, None]
        x, y, th = ((1 - a) * self.xyyaw[seg] + a * self.xyyaw[seg + 1]).T
        out = np.zeros((len(ts), 4, 4))
        c, s = np.cos(th), np.sin(th)
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = c, -s, s, c
        out[:, 2, 2] = out[:, 3, 3] = 1.0
        out[:, 0, 3], out[:, 1, 3] = x, y
        return out


def _drive(path: DrivenPath, rate_hz: float) -> list[tuple[int, np.ndarray, int]]:
    """Sample a driven path at the sensor rate: [(k, pose, segment index)]."""
    out = []
    n = int(np.floor(path.t[-1] * rate_hz + 1e-9)) + 1
    for k in range(n):
        tk = k / rate_hz
        out.append((k, path.pose(tk), path.segment(tk)[0]))
    return out


def _waypoint_keys(wps: np.ndarray, speed: float, yaw_rate: float) -> list[tuple[float, float, float, float]]:
    heading = np.arctan2(*(wps[1] - wps[0])[::-1])
    keys = [(0.0, wps[0, 0], wps[0, 1], heading)]
    t = 0.0
    for i in range(len(wps) - 1):
        d = wps[i + 1] - wps[i]
        new = np.arctan2(d[1], d[0])
        turn = (new - heading + np.pi) % (2 * np.pi) - np.pi
        if abs(turn) > 1e-9:
            t += abs(turn) / yaw_rate
            heading = heading + turn
            keys.append((t, wps[i, 0], wps[i, 1], heading))
        t += float(np.linalg.norm(d)) / speed
        keys.append((t, wps[i + 1, 0], wps[i + 1, 1], heading))
    return keys


def _path_points(a: np.ndarray, b: np.ndarray, step: float = 0.1) -> np.ndarray:
    n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
    return a + np.linspace(0, 1, n + 1)[:, None] * (b - a)


def straight_line(world: World, cfg: ExperimentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (x, y) of the FRONT or LAT line around the target asset."""
    if not world.placements:
        raise SimulationError(
            f"{world.name}: front/lat experiments need a world with placed assets (a world folder)"
        )
    c = world.asset_centres()
    idx = int(np.argmin(np.linalg.norm(c, axis=1))) if cfg.target is None else int(cfg.target)
    if not 0 <= idx < len(c):
        raise SimulationError(f"--target {cfg.target} is not an asset index (0..{len(c) - 1})")
    d_min = world.placements[idx].footprint + cfg.clearance
    L = cfg.line_length
    rng = _rng(cfg.seed, 0)
    alpha0 = rng.uniform(0, 2 * np.pi)
    for alpha in alpha0 + np.arange(36) * (2 * np.pi / 36):
        u = np.array([np.cos(alpha), np.sin(alpha)])
        v = np.array([-u[1], u[0]])
        front = (c[idx] + (d_min + L) * u, c[idx] + d_min * u)
        lat = (c[idx] + d_min * u - 0.5 * L * v, c[idx] + d_min * u + 0.5 * L * v)
        pts = np.concatenate([_path_points(*front), _path_points(*lat)])
        if (
            np.all(np.abs(pts) <= world.half - cfg.robot_radius)
            and world.is_free(pts, cfg.robot_radius).all()
        ):
            return front if cfg.kind == "front" else lat
    raise SimulationError(
        f"{world.name}: no free straight line of {L} m toward/alongside asset {idx} at ({c[idx, 0]:.1f}, "
        f"{c[idx, 1]:.1f}); try another --target, a shorter line or a sparser world"
    )


def plan_trajectory(world: World, cfg: ExperimentConfig, rate_hz: float) -> list[tuple[int, np.ndarray, int]]:
    """[(sweep index, true base pose 4x4, stop/segment index)] of an experiment."""
    return plan_path(world, cfg, rate_hz)[0]


def plan_path(
    world: World, cfg: ExperimentConfig, rate_hz: float
) -> tuple[list[tuple[int, np.ndarray, int]], DrivenPath | None]:
    """`plan_trajectory` and the driven path (None for random / stops: the robot scans at rest)."""
    if cfg.kind not in EXPERIMENTS:
        raise SimulationError(f"unknown experiment {cfg.kind!r}; expected one of {', '.join(EXPERIMENTS)}")
    for name in ("speed", "yaw_rate", "line_length"):
        if not getattr(cfg, name) > 0:
            raise SimulationError(f"--{name.replace('_', '-')} must be > 0; got {getattr(cfg, name)!r}")
    if cfg.scans_per_stop < 1:
        raise SimulationError(f"--scans-per-stop must be >= 1; got {cfg.scans_per_stop!r}")
    if cfg.kind in ("random", "stops"):
        if cfg.kind == "random":
            if cfg.stops < 1:
                raise SimulationError(f"--stops must be >= 1; got {cfg.stops!r}")
            rng = _rng(cfg.seed, 0)
            xy = world.random_free_positions(cfg.stops, rng, cfg.robot_radius)
            yaws = rng.uniform(-np.pi, np.pi, size=cfg.stops)
            poses = [_base_pose(x, y, th) for (x, y), th in zip(xy, yaws)]
        else:
            if cfg.file is None:
                raise SimulationError("the stops experiment needs a poses FILE")
            poses = read_stops(cfg.file, world, cfg.robot_radius)
        return [
            (i * cfg.scans_per_stop + j, T, i) for i, T in enumerate(poses) for j in range(cfg.scans_per_stop)
        ], None
    if cfg.kind == "waypoints":
        if cfg.file is None:
            raise SimulationError("the waypoints experiment needs a waypoints FILE")
        wps = read_waypoints(cfg.file, world, cfg.robot_radius)
        for i in range(len(wps) - 1):
            pts = _path_points(wps[i], wps[i + 1])
            if not world.is_free(pts, cfg.robot_radius).all():
                p = pts[np.argmin(world.is_free(pts, cfg.robot_radius))]
                raise SimulationError(
                    f"{cfg.file}: the straight path from waypoint {i + 1} to {i + 2} hits an asset near "
                    f"({p[0]:.2f}, {p[1]:.2f})"
                )
        path = DrivenPath(_waypoint_keys(wps, cfg.speed, cfg.yaw_rate))
        return _drive(path, rate_hz), path
    a, b = straight_line(world, cfg)
    heading = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
    T = float(np.linalg.norm(b - a)) / cfg.speed
    path = DrivenPath([(0.0, a[0], a[1], heading), (T, b[0], b[1], heading)])
    return _drive(path, rate_hz), path


class Experiment:
    """An experiment ready to run: ``len()`` sweeps, iterating yields `SimFrame`s."""

    def __init__(
        self,
        world: World,
        simulator: LidarSimulator,
        config: ExperimentConfig,
        noise: RangeNoise | None = None,
    ) -> None:
        pose_noise_sigmas(config.pose_noise_level)  # validate early
        self.world, self.simulator, self.config = world, simulator, config
        self.noise = (noise or RangeNoise()) if config.range_noise else None
        self.plan, self.path = plan_path(world, config, simulator.sensor.rate_hz)

    def __len__(self) -> int:
        return len(self.plan)

    def __iter__(self) -> Iterator[SimFrame]:
        cfg = self.config
        range_rng, pose_rng = _rng(cfg.seed, 1), _rng(cfg.seed, 2)
        sensor = self.simulator.sensor
        period = sensor.period_ns
        moving = bool(cfg.motion_during_sweep) and self.path is not None
        col_t = sensor.column_times_ns().astype(np.int64)
        offsets = np.rint(np.linspace(0, col_t[-1], SWEEP_POSE_SAMPLES)).astype(np.int64)
        for k, T, stop in self.plan:
            cols = samples = None
            if moving:
                assert self.path is not None
                t0 = k / sensor.rate_hz  # the plan's time of sweep k (`_drive`)
                cols = self.path.poses(t0 + col_t * 1e-9)
                samples = list(zip(offsets.tolist(), self.path.poses(t0 + offsets * 1e-9)))
            sweep = self.simulator.scan(T, self.noise, range_rng, column_poses=cols)
            noisy = perturb_pose(T, cfg.pose_noise_level, pose_rng, cfg.noise_all_axes)
            yield SimFrame(k, int(cfg.start_ns + k * period), stop, T, noisy, sweep, samples)


def pose_xyyaw(T: np.ndarray) -> tuple[float, float, float]:
    """(x, y, yaw) of a 4x4 base pose."""
    from mapqual.core.base.transforms import matrix_to_quat

    return float(T[0, 3]), float(T[1, 3]), quat_to_euler(matrix_to_quat(T[:3, :3]))[2]
