"""Result folders: replaced only when they hold nothing but a previous result."""
import json

import pytest

from mapqual.core.errors import FormatError
from mapqual.formats.atomic import RESULT_MANIFEST, atomic_dir, check_result_dir


def test_result_folders_carry_a_manifest_and_replace_only_themselves(tmp_path):
    out = tmp_path / "r"
    with atomic_dir(out) as tmp:
        (tmp / "a.csv").write_text("1")
        (tmp / "plots").mkdir()
    manifest = json.loads((out / RESULT_MANIFEST).read_text())
    assert manifest["files"] == ["a.csv", "plots"] and manifest["provenance"]["producer"] == "mapqual"
    assert "command" in manifest["provenance"] and "versions" in manifest["provenance"]
    with atomic_dir(out) as tmp:  # a rerun: replaced
        (tmp / "b.csv").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [RESULT_MANIFEST, "b.csv"]
    (out / "extra.txt").write_text("mine")
    with pytest.raises(FormatError, match=r"extra\.txt"):
        with atomic_dir(out) as tmp:
            (tmp / "c.csv").write_text("3")
    assert (out / "extra.txt").read_text() == "mine" and (out / "b.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r"]  # the temporary is gone
    (tmp_path / "f").write_text("x")
    with pytest.raises(FormatError, match="is not a folder"):
        check_result_dir(tmp_path / "f")
    (tmp_path / "empty").mkdir()
    check_result_dir(tmp_path / "empty")  # an empty folder is fine
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / RESULT_MANIFEST).write_text("not json")
    with pytest.raises(FormatError, match="not a mapqual result folder"):
        check_result_dir(tmp_path / "other")


def test_a_folder_changed_while_the_command_ran_is_not_replaced(tmp_path):
    out = tmp_path / "r"
    with pytest.raises(FormatError, match="late.txt"):
        with atomic_dir(out) as tmp:
            (tmp / "a.csv").write_text("1")
            out.mkdir()
            (out / "late.txt").write_text("mine")
    assert (out / "late.txt").read_text() == "mine"
