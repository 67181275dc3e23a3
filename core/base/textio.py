"""Reading a small text or YAML file (a waypoint list, a sensor description, bag metadata)
with one clear error line naming the file when it is missing, a folder, binary or not valid
YAML.

These readers sit in ``core.base`` because core itself reads such files where a path is all
it has (`mapqual.core.sim.lidar.load_sensor` runs on Dask workers with a path string);
the file layer's ``formats/files/text_file.py`` re-exports them beside its JSON and .npz helpers, so
there is one implementation. ``error`` lets a caller raise its own `MapqualError` subclass
(``SimulationError`` for a waypoint file, ``ConfigError`` for a ``--pairs`` list); the
default is `FormatError`.
"""

from __future__ import annotations

from pathlib import Path

from mapqual.core.base.errors import FormatError, MapqualError


def read_text_file(path: str | Path, what: str = "text file", error: type[MapqualError] = FormatError) -> str:
    """The whole file as text (UTF-8, a leading BOM dropped)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder; expected a {what}") from None
    except UnicodeDecodeError as err:
        raise error(f"{path}: not a UTF-8 text file; expected a {what}") from err
    except OSError as err:
        raise error(f"{path}: cannot read {what} ({err.strerror or err})") from err


def read_yaml_file(
    path: str | Path, what: str = "YAML file", error: type[MapqualError] = FormatError, hint: str = ""
):
    """The parsed YAML document of a file (any type; None if empty). Bad YAML is ``error``
    naming the line and column, then ``hint`` (e.g. ``"; the bag's metadata is damaged"``)."""
    import yaml

    path = Path(path)
    text = read_text_file(path, what, error)
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise error(f"{path}: not valid YAML{where}: {problem}{hint}") from err
