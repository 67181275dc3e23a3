"""core.base.textio: small text and YAML files read with one error line naming the file,
the caller's error class, and one implementation shared with formats.files.text_file."""

import pytest

from mapqual.core.base import textio
from mapqual.core.base.errors import FormatError, SimulationError


def test_text_file_errors_name_the_file(tmp_path):
    with pytest.raises(SimulationError, match=r"nothere\.txt: waypoint file not found"):
        textio.read_text_file(tmp_path / "nothere.txt", "waypoint file", SimulationError)
    with pytest.raises(FormatError, match="is a folder; expected a text file"):
        textio.read_text_file(tmp_path)
    binary = tmp_path / "x.bin"
    binary.write_bytes(b"\xff\xfe\x00\x80")
    with pytest.raises(FormatError, match=r"x\.bin: not a UTF-8 text file; expected a stops file"):
        textio.read_text_file(binary, "stops file")
    bom = tmp_path / "bom.txt"
    bom.write_bytes(b"\xef\xbb\xbf1 2\n")
    assert textio.read_text_file(bom) == "1 2\n"  # a leading BOM is dropped


def test_yaml_file_parsed_or_one_error_with_line_and_column(tmp_path):
    good = tmp_path / "s.yaml"
    good.write_text("channels: 16\nvertical_fov_deg: [-15, 15]\n")
    assert textio.read_yaml_file(good) == {"channels": 16, "vertical_fov_deg": [-15, 15]}
    empty = tmp_path / "e.yaml"
    empty.write_text("")
    assert textio.read_yaml_file(empty) is None
    bad = tmp_path / "b.yaml"
    bad.write_text("a: 1\nb: [2\n")
    with pytest.raises(SimulationError, match=r"b\.yaml: not valid YAML at line 3, column 1: .*; damaged$"):
        textio.read_yaml_file(bad, "sensor YAML", SimulationError, "; damaged")


def test_formats_reexports_the_same_readers():
    from mapqual.formats.files import text_file

    assert text_file.read_text_file is textio.read_text_file
    assert text_file.read_yaml_file is textio.read_yaml_file
