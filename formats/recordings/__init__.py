"""Robot recordings without ROS: ROS 1/2 bags and MCAP read and written, PointCloud2
decoding, a TF buffer, and mapqual's own scan log.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

from mapqual.core._lazy import lazy_exports

_EXPORTS = {
    "Bag": "bags",
    "BagWriter": "bag_writer",
    "CLOUD_TOPIC": "scanlog",
    "GROUND_TRUTH_TOPIC": "sim_bag",
    "McapStreamWriter": "mcap_stream",
    "OUSTER_DTYPE": "pointcloud2",
    "POINTCLOUD2": "ros_types",
    "POSE_TOPIC": "scanlog",
    "PROVENANCE_TOPIC": "sim_bag",
    "ScanLog": "scanlog",
    "ScanLogWriter": "scanlog",
    "TF_TOPICS": "bags",
    "TF_TYPES": "bags",
    "TfBuffer": "tf_buffer",
    "cloud_fields": "pointcloud2",
    "decode_pointcloud2": "pointcloud2",
    "decode_xyz_fast": "pointcloud2",
    "describe_bag": "bags",
    "encode_pointcloud2": "pointcloud2",
    "is_scanlog": "scanlog",
    "load_tf": "bags",
    "make_header": "ros_types",
    "make_structured": "pointcloud2",
    "make_tf_message": "ros_types",
    "make_transform_stamped": "ros_types",
    "open_bag": "bags",
    "pose_stamped_cdr": "scanlog",
    "read_scanlog_meta": "scanlog",
    "ros2_typestore": "ros_types",
    "write_scan_bag": "bag_writer",
    "write_scanlog": "scanlog",
    "write_simulation_bag": "sim_bag",
    "xyz_cloud_cdr_parts": "scanlog",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
