"""The configuration of a simulated experiment (`ExperimentConfig`, thesis §3.2.1).

Apart from `mapqual.core.sim.experiments` (which builds and runs it, with numpy and the
lidar simulator) so that the CLI reads its defaults for ``mapqual simulate``'s options
(`mapqual_cli.options`) without loading those; `experiments` re-exports both names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

EXPERIMENTS = ("random", "waypoints", "front", "lat", "stops")


@dataclass
class ExperimentConfig:
    """Where the robot goes and when the lidar fires (the experiments module docstring)."""

    kind: str = "random"
    file: Path | None = None  # waypoints / stops file
    stops: int = 100
    scans_per_stop: int = 1
    speed: float = 0.5  # m/s
    yaw_rate: float = 1.0  # rad/s, turning in place at waypoints
    line_length: float = 10.0  # m, front / lat
    clearance: float = 1.5  # m from the asset footprint at the closest approach (front / lat)
    target: int | None = None  # placement index for front / lat (default: nearest the centre)
    robot_radius: float = 0.5
    pose_noise_level: int = 0
    noise_all_axes: bool = False
    range_noise: bool = True
    seed: int = 0
    start_ns: int = 1_000_000_000  # first stamp (ROS time 0 means "unset" to many tools)
    motion_during_sweep: bool = False  # drives: each column from the pose at its firing time (skewed)
