"""The configuration dataclasses of next-best-view planning and exploration (thesis ch. 6).

`SensorGeometry` (the planner's lidar), `PlannerConfig` (one decision, thesis §6.2) and
`ExploreConfig` (the closed loop, §6.3.1) hold every parameter and its default. They live
here, apart from the numba kernels of `mapqual.core.nbv.grids` / `visibility` / `planner`,
so that the CLI can read the defaults for its options (`mapqual_cli.options`) without
loading those; the modules that use them re-export them under their old names.

Their checks raise `ConfigError("{parameter} must be ...", parameter=FIELD)`: the Python API
shows the field's name, the command line the flag that set it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mapqual.core.base.errors import ConfigError
from mapqual.core.nbv.policies import POLICIES

DEFAULT_HEIGHT_BAND = (0.2, 1.0)  # m above the ground: what a ground robot can hit (sim_world.ROBOT_HEIGHT)
VISIBILITY_THRESHOLD = 0.8  # p of a voxel that blocks the line of sight (reference code)

# From `mapqual compare-policies --alpha-sweep 0,0.1,0.5,1` (two 60 m worlds, trees and rect, 50
# assets): the mean AUC of the four statistics policies was highest at alpha = 0 both with and
# without --skip-missed (0.353 / 0.331 / 0.319 / 0.290; with it 0.3813 / 0.3811 / 0.3785 /
# 0.3685); alpha >= 0.5 keeps the robot next to its position. The reference code's sum over
# cuboids made the cost term irrelevant too.
DEFAULT_ALPHA = 0.0


GAINS = ("point", "path")
MOTIONS = ("teleport", "drive")


def check_gain(gain: str, speed: float) -> None:
    """``gain`` one of `GAINS`, ``speed`` a positive finite speed (m/s)."""
    if gain not in GAINS:
        raise ConfigError(f"{{parameter}} {gain!r}; expected one of {', '.join(GAINS)}", parameter="gain")
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ConfigError(f"{{parameter}} must be a positive speed in m/s; got {speed!r}", parameter="speed")


@dataclass(frozen=True)
class SensorGeometry:
    """The lidar of the planner: range, vertical field of view (deg), mounting height (m)."""

    sensor_range: float = 10.0
    vfov: tuple[float, float] = (-22.5, 22.5)
    mount_height: float = 0.6
    ground_z: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sensor_range) and self.sensor_range > 0):
            raise ConfigError(
                f"{{parameter}} must be a positive distance in metres; got {self.sensor_range!r}",
                parameter="sensor_range",
            )
        lo, hi = (float(v) for v in self.vfov)
        if not (-90.0 <= lo < hi <= 90.0):
            raise ConfigError(
                "{parameter} must be LOW HIGH degrees with -90 <= LOW < HIGH <= 90; "
                f"got {tuple(self.vfov)!r}",
                parameter="vfov",
            )
        if not math.isfinite(self.mount_height):
            raise ConfigError(
                f"{{parameter}} must be finite; got {self.mount_height!r}", parameter="mount_height"
            )
        if not math.isfinite(float(self.ground_z)):
            raise ConfigError(
                f"{{parameter}} must be a finite height in metres; got {self.ground_z!r}",
                parameter="ground_z",
            )

    @property
    def sensor_z(self) -> float:
        return float(self.ground_z + self.mount_height)


@dataclass
class PlannerConfig:
    """The parameters of one `NBVPlanner` decision (thesis §6.2; the planner module docstring)."""

    policy: str = "nobs"
    alpha: float = DEFAULT_ALPHA
    search_range: float = 10.0
    step_cost: float = 1.0
    margin: float = 1.0
    robot_radius: float = 0.5
    height_band: tuple[float, float] = DEFAULT_HEIGHT_BAND
    sensor: SensorGeometry = field(default_factory=SensorGeometry)
    bbox: tuple[float, ...] | None = None  # xmin ymin zmin xmax ymax zmax (None: the map's box)
    visibility_threshold: float = VISIBILITY_THRESHOLD
    model_group: str | None = None
    min_unknown_area: float = 6.0  # m²: smaller unknown pockets make no frontier (inside solid assets)
    # the gain: "point" (the goal's view, thesis eq. 6.1-6.2) or "path" (every sweep along the
    # costmap path too, `mapqual.core.nbv.paths`), its sweeps every speed * sweep_period metres
    gain: str = "point"
    speed: float = 1.0  # m/s along the path
    sweep_period: float = 0.1  # s between the sweeps counted along a path (a 10 Hz lidar)

    def check(self) -> None:
        check_gain(self.gain, self.speed)
        if not (math.isfinite(self.sweep_period) and self.sweep_period > 0):
            raise ConfigError(
                f"{{parameter}} must be a positive time in seconds; got {self.sweep_period!r}",
                parameter="sweep_period",
            )
        if self.policy not in POLICIES:
            raise ConfigError(
                f"{{parameter}} {self.policy!r}; expected one of {', '.join(POLICIES)}", parameter="policy"
            )
        if not (math.isfinite(self.alpha) and self.alpha >= 0):
            raise ConfigError(
                f"{{parameter}} must be a finite number >= 0; got {self.alpha!r}", parameter="alpha"
            )
        if not (math.isfinite(self.search_range) and self.search_range > 0):
            raise ConfigError(
                f"{{parameter}} must be a positive distance in metres; got {self.search_range!r}",
                parameter="search_range",
            )
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ConfigError(f"bbox margin must be >= 0 m; got {self.margin!r}")

    def as_dict(self) -> dict:
        d = {k: v for k, v in self.__dict__.items() if k != "sensor"}
        d["sensor"] = dict(self.sensor.__dict__)
        return d


@dataclass
class ExploreConfig:
    """The parameters of `run_exploration` (thesis §6.3.1; the exploration module docstring)."""

    policy: str = "nobs"
    start: tuple[float, float, float] | None = None
    # sweeps at each stop (TELEPORT, thesis §3.2.1, §6.3.1: no number given): one hit gives p = 0.7 < p̂ = 0.8,
    # so with 1 no voxel is reconstructed after a stop and Q_occ stays 0 (docs/thesis-differences.md)
    scans_per_stop: int = 3
    discovered: float = 0.7
    max_goals: int = 100
    pose_noise_level: int = 0
    noise_all_axes: bool = False
    range_noise: bool = True
    seed: int = 0
    sensor: str = "os1-16"
    mount_height: float = 0.6
    res: float = 0.1
    cuboid: float = 1.0
    max_range: float = 20.0
    sectors: int = 32
    bbox: tuple[float, ...] | None = (
        None  # xmin ymin zmin xmax ymax zmax; default: the world square, z 0..wall height
    )
    q_stride: int = 1
    q_metric: str = "cov"
    q_norm: str = "thesis"  # eq. 6.5 bounds: "thesis" (min-max over the run / study) or "fixed"
    z_offset: float | None = None  # height where Q's cuboid z tiling starts (m); None: one voxel (res)
    p_hat: float = 0.8
    d_r: float = 0.05
    alpha: float | None = None
    model_group: str | None = None  # the quality policy's group of the model file (PlannerConfig)
    search_range: float = 10.0
    sensor_range: float = 10.0
    vfov: tuple[float, float] | None = None  # default: the sensor's beams
    step_cost: float = 1.0
    robot_radius: float = 0.5
    height_band: tuple[float, float] = DEFAULT_HEIGHT_BAND
    threads: int | None = 1
    keep_frames: bool = False  # keep every sweep (to write the run as a bag)
    # leave out cuboids a scan from a viewpoint predicted to see them did not observe (sky: no
    # echo, so no ray ever crosses them); False = the thesis' literal gain, which can livelock
    # (docs/nbv.md "Unobservable cuboids")
    skip_missed: bool = True
    # navigation runs (thesis NAVIGATION): "teleport" (TELEPORT, §6.3.1) or "drive" (the costmap
    # path to each goal at `speed`, a sweep every `sweep_every` sensor periods on the way)
    motion: str = "teleport"
    gain: str = "point"  # PlannerConfig.gain
    speed: float = 1.0  # m/s (drive, and the path gain's sweep spacing)
    sweep_every: int = 1  # along a driven path, one sweep every N sensor periods (1: every sweep)

    def check(self) -> None:
        if self.motion not in MOTIONS:
            raise ConfigError(
                f"{{parameter}} {self.motion!r}; expected one of {', '.join(MOTIONS)}", parameter="motion"
            )
        check_gain(self.gain, self.speed)
        if int(self.sweep_every) != self.sweep_every or self.sweep_every < 1:
            raise ConfigError(
                f"{{parameter}} must be a positive integer; got {self.sweep_every!r}", parameter="sweep_every"
            )
        if not 0.0 < self.discovered <= 1.0:
            raise ConfigError(
                f"{{parameter}} must be a ratio in (0, 1]; got {self.discovered!r}", parameter="discovered"
            )
        if int(self.max_goals) != self.max_goals or self.max_goals < 1:  # 0 goals: no exploration at all
            raise ConfigError(
                f"{{parameter}} must be a positive integer; got {self.max_goals!r}", parameter="max_goals"
            )
        if int(self.scans_per_stop) != self.scans_per_stop or self.scans_per_stop < 1:
            raise ConfigError(
                f"{{parameter}} must be a positive integer; got {self.scans_per_stop!r}",
                parameter="scans_per_stop",
            )
        if int(self.q_stride) != self.q_stride or self.q_stride < 1:
            raise ConfigError(
                f"{{parameter}} must be a positive integer; got {self.q_stride!r}", parameter="q_stride"
            )
        if self.q_norm not in ("thesis", "fixed"):
            raise ConfigError(f"{{parameter}} {self.q_norm!r}; expected thesis or fixed", parameter="q_norm")
        if self.z_offset is not None and not math.isfinite(self.z_offset):
            raise ConfigError(
                f"{{parameter}} must be a finite height in metres; got {self.z_offset!r}",
                parameter="z_offset",
            )

    @property
    def q_z_offset(self) -> float:
        """Where Q's cuboid z tiling starts: ``z_offset``, or one map voxel above the ground."""
        return float(self.res if self.z_offset is None else self.z_offset)

    def as_dict(self) -> dict:
        return dict(self.__dict__)
