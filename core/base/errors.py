"""The error hierarchy: every known failure is a `MapqualError` subclass.

The CLI turns these (and only these) into one red line and exit code 1; anything else is
a bug and keeps its traceback. Messages name the file, the field and what was expected.
"""

from __future__ import annotations


class MapqualError(Exception):
    """Base of all errors mapqual knows how to explain to a user."""


class ConfigError(MapqualError):
    """Impossible or inconsistent parameters (res <= 0, RES/res not an integer, ...).

    With ``parameter`` (a config field or keyword name), ``message`` may say ``{parameter}``
    where the parameter is named: ``str(err)`` names the parameter itself ("discovered must
    be ...", what the Python API shows), ``err.naming(flag)`` a command-line flag instead
    ("--discovered must be ...", what the CLI's error handler shows).
    """

    def __init__(self, message: str, parameter: str | None = None) -> None:
        self.template = message
        self.parameter = parameter
        super().__init__(self.naming(parameter))

    def naming(self, name: str | None) -> str:
        """The message with ``{parameter}`` written as ``name`` (the parameter's own name if None)."""
        if self.parameter is None:
            return self.template
        return self.template.replace("{parameter}", name or self.parameter)

    def __reduce__(self):  # pickled across processes (Dask workers): keep the template and parameter
        return (type(self), (self.template, self.parameter))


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


class PredictorFileError(PredictorError, FormatError):
    """A model file is missing, damaged, crafted or not what train-predictor writes."""


class PlanningError(MapqualError):
    """Next-best-view planning failed (no candidate, robot outside the grid, ...)."""


class StudyError(MapqualError):
    """A study (degradation, policy comparison) cannot run or resume."""


class ReportError(MapqualError):
    """A report cannot be assembled from the given runs."""
