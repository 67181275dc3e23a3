"""A spinning 3D lidar simulated by ray casting against a world mesh (open3d RaycastingScene).

Sensor presets (thesis §3.2.1 and data sheets; elevations uniform over the vertical FoV):

=========  ========  ================  =======  ======  =========  =========
preset     channels  vertical FoV      columns  rate    min range  max range
=========  ========  ================  =======  ======  =========  =========
os1-16     16        -22.5 .. +22.5°   512      10 Hz   0.3 m      120 m
os1-64     64        -22.5 .. +22.5°   1024     10 Hz   0.3 m      120 m
vlp-16     16        -15 .. +15°       1800     10 Hz   0.4 m      100 m
bpearl     32        0 .. 90° (dome)   1800     10 Hz   0.1 m      30 m
=========  ========  ================  =======  ======  =========  =========

Organisation follows the Ouster driver: row 0 is the highest beam (the VLP-16 keeps the
Velodyne ring order, ring 0 lowest), column ``j`` looks at azimuth ``-2πj/W`` (the sensor
spins clockwise seen from above, column 0 along +x of the lidar frame). Column ``j`` fires
at ``j / (columns x rate)`` s after the sweep's start (`LidarModel.column_times_ns`, the
Ouster driver's per-point ``t``); a sweep is taken from one pose (no motion distortion)
unless `LidarSimulator.scan` is given one pose per column (``column_poses``: the sensor
moving during the sweep, every column measured in its own frame, as a real spinning lidar
does). A ray returns when it hits the mesh with
``min_range < r0 <= max_range``; range noise (`sim_noise`) then applies.

Custom sensors come from YAML: ``columns``, ``rate_hz``, ``min_range``, ``max_range`` and
either ``elevations_deg`` (row order) or ``channels`` + ``vertical_fov_deg: [low, high]``;
optional ``name``, ``frame_id``, ``preset`` (start from a preset and override fields).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import SimulationError
from mapqual.core.base.scan import Scan
from mapqual.core.base.textio import read_yaml_file
from mapqual.core.base.transforms import matrix_to_quat
from mapqual.core.sim.noise import RangeNoise, apply_range_noise


@dataclass(frozen=True)
class LidarModel:
    """A spinning lidar: beam elevations (rad, row order), columns per sweep, rate, ranges."""

    name: str
    elevations: tuple[float, ...]
    columns: int
    rate_hz: float
    min_range: float
    max_range: float
    frame_id: str = "lidar"
    _dirs: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def channels(self) -> int:
        return len(self.elevations)

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / self.rate_hz))

    def column_times_ns(self) -> np.ndarray:
        """(columns,) uint32 firing time of each column, ns after the sweep's first one."""
        return np.rint(np.arange(self.columns) * (self.period_ns / self.columns)).astype(np.uint32)

    def azimuths(self) -> np.ndarray:
        return -2.0 * np.pi * np.arange(self.columns) / self.columns

    def directions(self) -> np.ndarray:
        """(channels, columns, 3) unit ray directions in the lidar frame (cached)."""
        if "d" not in self._dirs:
            el = np.asarray(self.elevations)[:, None]
            az = self.azimuths()[None, :]
            d = np.stack(
                [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1
            )
            self._dirs["d"] = d
        return self._dirs["d"]

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "elevations_deg": [float(np.degrees(e)) for e in self.elevations],
            "columns": self.columns,
            "rate_hz": self.rate_hz,
            "min_range": self.min_range,
            "max_range": self.max_range,
            "frame_id": self.frame_id,
        }


def _uniform(name, channels, lo, hi, columns, rate, rmin, rmax, frame, descending=True) -> LidarModel:
    el = np.radians(np.linspace(hi, lo, channels) if descending else np.linspace(lo, hi, channels))
    return LidarModel(name, tuple(float(e) for e in el), columns, rate, rmin, rmax, frame)


PRESETS: dict[str, LidarModel] = {
    "os1-16": _uniform("os1-16", 16, -22.5, 22.5, 512, 10.0, 0.3, 120.0, "os_sensor"),
    "os1-64": _uniform("os1-64", 64, -22.5, 22.5, 1024, 10.0, 0.3, 120.0, "os_sensor"),
    "vlp-16": _uniform("vlp-16", 16, -15.0, 15.0, 1800, 10.0, 0.4, 100.0, "velodyne", descending=False),
    "bpearl": _uniform("bpearl", 32, 90.0 / 64, 90.0 - 90.0 / 64, 1800, 10.0, 0.1, 30.0, "rslidar"),
}


def sensor_from_dict(spec: dict, where: str = "sensor") -> LidarModel:
    """A `LidarModel` from a mapping (the YAML schema above); errors name the missing field."""
    if not isinstance(spec, dict):
        raise SimulationError(
            f"{where}: a sensor description must be a mapping of fields; got {type(spec).__name__}"
        )
    spec = dict(spec)
    if "preset" in spec:
        base = PRESETS.get(str(spec.pop("preset")).lower())
        if base is None:
            raise SimulationError(f"{where}: field 'preset' must be one of {', '.join(PRESETS)}")
        merged = base.as_dict()
        if "channels" in spec or "vertical_fov_deg" in spec:
            merged.pop("elevations_deg")
        merged.update(spec)
        spec = merged
    for key in ("columns", "rate_hz", "min_range", "max_range"):
        if key not in spec:
            raise SimulationError(f"{where}: sensor description lacks the field {key!r}")
    try:
        if "elevations_deg" in spec:
            el = np.radians(np.asarray(spec["elevations_deg"], dtype=np.float64).reshape(-1))
        elif "channels" not in spec:
            raise SimulationError(
                f"{where}: sensor description lacks the field 'elevations_deg' (or 'channels' + "
                "'vertical_fov_deg')"
            )
        elif "vertical_fov_deg" not in spec:
            raise SimulationError(
                f"{where}: sensor description lacks the field 'vertical_fov_deg' (needed with 'channels')"
            )
        else:
            lo, hi = (float(v) for v in spec["vertical_fov_deg"])
            el = np.radians(np.linspace(hi, lo, int(spec["channels"])))
        model = LidarModel(
            str(spec.get("name", "custom")),
            tuple(float(e) for e in el),
            int(spec["columns"]),
            float(spec["rate_hz"]),
            float(spec["min_range"]),
            float(spec["max_range"]),
            str(spec.get("frame_id", "lidar")),
        )
    except (TypeError, ValueError) as err:
        raise SimulationError(f"{where}: bad sensor field value ({err})") from err
    _check(model, where)
    return model


def _check(m: LidarModel, where: str) -> None:
    problems = []
    if m.channels < 1 or not np.all(np.abs(m.elevations) <= np.pi / 2):
        problems.append(
            "elevations must be 1 or more angles within ±90°; got "
            f"{np.degrees(m.elevations).round(3).tolist()}"
        )
    if m.columns < 1:
        problems.append(f"columns must be >= 1; got {m.columns}")
    if not m.rate_hz > 0:
        problems.append(f"rate_hz must be > 0; got {m.rate_hz}")
    if not (0 <= m.min_range < m.max_range) or not np.isfinite(m.max_range):
        problems.append(f"need 0 <= min_range < max_range (finite); got {m.min_range}, {m.max_range}")
    if problems:
        raise SimulationError(f"{where}: " + "; ".join(problems))


def load_sensor(spec: str | Path) -> LidarModel:
    """A preset name (``os1-16``, ``os1-64``, ``vlp-16``, ``bpearl``) or a YAML file."""
    key = str(spec).lower()
    if key in PRESETS:
        return PRESETS[key]
    path = Path(spec)
    if path.suffix.lower() not in (".yaml", ".yml") or not path.exists():
        raise SimulationError(
            f"unknown sensor {str(spec)!r}; expected one of {', '.join(PRESETS)} or an existing .yaml file"
        )
    return sensor_from_dict(read_yaml_file(path, "sensor YAML", SimulationError), str(path))


# ray casting ------------------------------------------------------------------------------
class RaycastScene:
    """open3d's RaycastingScene over one triangle mesh; float32 geometry as open3d uses."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(  # the ignores: open3d's stubs make Tensor's dtype and device required
            o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),  # type: ignore[call-overload]
            o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)),  # type: ignore[call-overload]
        )

    @classmethod
    def from_mesh(cls, mesh) -> RaycastScene:
        return cls(mesh.vertices, mesh.triangles)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance along each ray (inf for no hit; directions should be unit) and hit normals."""
        rays = np.empty((len(directions), 6), dtype=np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        out = self.scene.cast_rays(self._o3d.core.Tensor.from_numpy(rays))
        return out["t_hit"].numpy(), out["primitive_normals"].numpy()


@dataclass
class LidarScan:
    """One organized sweep in the lidar frame: NaN where there is no return."""

    ranges: np.ndarray  # (C, W) float32
    points: np.ndarray  # (C, W, 3) float32
    cos_incidence: np.ndarray  # (C, W) float32, |cos| of the angle between ray and surface normal

    def valid(self) -> np.ndarray:
        return np.isfinite(self.ranges)

    def valid_points(self) -> np.ndarray:
        return self.points[self.valid()]


class LidarSimulator:
    """A lidar of `LidarModel` mounted on a ground robot, casting rays into a world mesh.

    ``mount`` is the 4x4 pose of the lidar in the base frame; default: ``mount_height`` m
    straight above the base origin, axes aligned.
    """

    def __init__(
        self,
        mesh,
        sensor: LidarModel | str = "os1-16",
        mount_height: float = 0.6,
        mount: np.ndarray | None = None,
    ) -> None:
        self.sensor = load_sensor(sensor) if isinstance(sensor, (str, Path)) else sensor
        if mount is None:
            if not np.isfinite(mount_height):
                raise SimulationError(f"--mount-height must be finite; got {mount_height!r}")
            mount = np.eye(4)
            mount[2, 3] = float(mount_height)
        self.mount = np.asarray(mount, dtype=np.float64)
        self.scene = mesh if isinstance(mesh, RaycastScene) else RaycastScene.from_mesh(mesh)
        self._dirs = self.sensor.directions().reshape(-1, 3)
        self.rays_cast = 0
        self._last: tuple | None = None  # (pose bytes, directions, ranges, normals) of the last sweep

    def lidar_pose(self, base_pose: np.ndarray) -> np.ndarray:
        return np.asarray(base_pose, dtype=np.float64) @ self.mount

    def scan(
        self,
        base_pose: np.ndarray,
        noise: RangeNoise | None = None,
        rng: np.random.Generator | None = None,
        column_poses: np.ndarray | None = None,
    ) -> LidarScan:
        """Sweep at the true base pose (4x4 in the world frame); ``noise`` needs ``rng``.

        ``column_poses`` (columns, 4, 4): the true base pose at each column's firing time
        (a sensor moving during the sweep); each column is cast from, and measured in, its
        own lidar pose, so the sweep is skewed like a real one. ``base_pose`` is then unused.
        """
        T = self.lidar_pose(base_pose)
        s = self.sensor
        L = None
        if column_poses is not None:
            L = np.asarray(column_poses, dtype=np.float64).reshape(s.columns, 4, 4) @ self.mount
        key = T.tobytes() if L is None else L.tobytes()
        if self._last is not None and self._last[0] == key:  # repeated scans at one stop
            _, world_dirs, t, normals = self._last
        elif L is None:
            world_dirs = self._dirs @ T[:3, :3].T
            t, normals = self.scene.cast(np.broadcast_to(T[:3, 3], world_dirs.shape), world_dirs)
            self.rays_cast += len(t)
            self._last = (key, world_dirs, t, normals)
        else:  # ray (row i, column j) from the lidar pose of column j
            d = self._dirs.reshape(s.channels, s.columns, 3)
            world_dirs = np.einsum("jkl,ijl->ijk", L[:, :3, :3], d).reshape(-1, 3)
            origins = np.broadcast_to(L[None, :, :3, 3], (s.channels, s.columns, 3)).reshape(-1, 3)
            t, normals = self.scene.cast(origins, world_dirs)
            self.rays_cast += len(t)
            self._last = (key, world_dirs, t, normals)
        r0 = t.astype(np.float64)
        # ranges along float32 unit directions, exactly what open3d measured
        with np.errstate(invalid="ignore"):
            r0[~((r0 > s.min_range) & (r0 <= s.max_range))] = np.nan
        if noise is not None:
            if rng is None:
                raise SimulationError("range noise needs a random generator (rng)")
            r = apply_range_noise(r0, s.min_range, rng, noise)
        else:
            r = r0
        pts = (r[:, None] * self._dirs).astype(np.float32)
        cosi = np.abs(np.einsum("ij,ij->i", normals.astype(np.float64), world_dirs)).astype(np.float32)
        cosi[~np.isfinite(r)] = np.nan
        shape = (s.channels, s.columns)
        return LidarScan(r.astype(np.float32).reshape(shape), pts.reshape(shape + (3,)), cosi.reshape(shape))

    def simulate_scan(
        self,
        base_pose: np.ndarray,
        stamp_ns: int = 0,
        noise: RangeNoise | None = None,
        rng: np.random.Generator | None = None,
        mapping_pose: np.ndarray | None = None,
        frame_id: str = "map",
    ) -> Scan:
        """One `Scan` (points in the world frame) as the mapping pipeline consumes it.

        Rays are cast from the true ``base_pose``; the points are placed in the world with
        ``mapping_pose`` (default: the true pose) — pass a noisy pose for localisation noise.
        """
        sweep = self.scan(base_pose, noise, rng)
        T = self.lidar_pose(base_pose if mapping_pose is None else mapping_pose)
        pts = sweep.valid_points().astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        return Scan(int(stamp_ns), T[:3, 3], matrix_to_quat(T[:3, :3]), pts.astype(np.float32), frame_id)
