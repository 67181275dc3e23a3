"""The error hierarchy: every known failure is a `MapqualError` subclass.

The CLI turns these (and only these) into one red line and exit code 1; anything else is
a bug and keeps its traceback. Messages name the file, the field and what was expected.
"""

from __future__ import annotations


class MapqualError(Exception):
    """Base of all errors mapqual knows how to explain to a user."""


class ConfigError(MapqualError):
    """Impossible or inconsistent parameters (res <= 0, RES/res not an integer, ...)."""


class FormatError(MapqualError):
    """A file cannot be read or written: corrupt, truncated, unsupported layout."""


class BagError(FormatError):
    """A ROS1/ROS2 bag or MCAP file is unreadable or lacks what was asked for."""


class PointCloudError(FormatError):
    """A point cloud (message or file) has an unsupported or inconsistent layout."""


class TransformError(MapqualError):
    """A transform is missing, outside the interpolation window, or not finite."""


class IngestError(MapqualError):
    """A recording cannot be turned into scans (no cloud topic, nothing kept, ...)."""


class GridError(MapqualError):
    """Grids are incompatible (resolution, overlap) or malformed."""


class MappingError(MapqualError):
    """Map building failed (empty source, bad sensor model, ...)."""


class ReferenceError_(MapqualError):
    """A reference grid cannot be built (bad mesh, no points, bad control points)."""


class MetricsError(MapqualError):
    """Metrics cannot be evaluated on the given grids or cuboids."""


class SimulationError(MapqualError):
    """World generation or lidar simulation parameters are impossible."""


class StatsError(MapqualError):
    """Viewpoint statistics cannot be computed or combined."""


class PredictorError(MapqualError):
    """A predictor cannot be trained, loaded or applied."""


class PlanningError(MapqualError):
    """Next-best-view planning failed (no candidate, robot outside the grid, ...)."""


class StudyError(MapqualError):
    """A study (degradation, policy comparison) cannot run or resume."""


class ReportError(MapqualError):
    """A report cannot be assembled from the given runs."""
