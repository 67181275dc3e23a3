"""The rosbag2 format versions mapqual writes (a module of its own: the CLI reads the default
for ``--rosbag2-version`` without loading the bag writer).

8 is the default: ROS 2 Humble's rosbag2 reads it (it ignores the fields added after its own
version); version 9 (Jazzy and later) stores the topics' offered QoS profiles in a new YAML
layout that Humble's parser rejects ("yaml-cpp: ... bad conversion"). Jazzy and later read both.
See docs/recordings.md.
"""

ROSBAG2_VERSIONS = (8, 9)  # what rosbags' rosbag2 Writer writes
DEFAULT_ROSBAG2_VERSION = 8
