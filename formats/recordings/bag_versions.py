"""The rosbag2 format versions mapqual writes (a module of its own: the CLI reads the default
for ``--rosbag2-version`` without loading the bag writer).

8 is the default: ROS 2 Humble's rosbag2 reads it (it ignores the fields added after its own
version); version 9 (Jazzy and later) stores the topics' offered QoS profiles in a new YAML
layout that Humble's parser rejects ("yaml-cpp: ... bad conversion"). Jazzy and later read both.
See docs/recordings.md.
"""

from typing import Literal

Rosbag2Version = Literal[8, 9]
ROSBAG2_VERSIONS: tuple[Rosbag2Version, ...] = (8, 9)  # what rosbags' rosbag2 Writer writes
DEFAULT_ROSBAG2_VERSION: Rosbag2Version = 8


def checked_rosbag2_version(version: int) -> Rosbag2Version:
    """``version`` as one of `ROSBAG2_VERSIONS`; `ConfigError` (``rosbag2_version``) otherwise."""
    for known in ROSBAG2_VERSIONS:
        if version == known:
            return known
    from mapqual.core.base.errors import ConfigError

    raise ConfigError(
        f"rosbag2_version must be one of {', '.join(map(str, ROSBAG2_VERSIONS))}, got {version!r}",
        parameter="rosbag2_version",
    )
