"""mapqual.core._version reads distribution versions without importlib.metadata, with its answers."""

import subprocess
import sys
from importlib import metadata
from pathlib import Path

from mapqual.core import _version
from mapqual.core.base.provenance import library_versions

ROOT = Path(__file__).resolve().parents[2]


def test_every_installed_distribution_has_the_version_importlib_metadata_gives():
    names = {d.metadata["Name"] for d in metadata.distributions() if d.metadata["Name"]}
    assert len(names) > 20  # the venv's packages
    for name in sorted(names):
        assert _version.distribution_version(name) == metadata.version(name), name
    assert _version.__version__ == metadata.version("mapqual")
    assert _version.distribution_version("no-such-distribution-mapqual") is None


def test_provenance_versions_are_importlib_metadata_s():
    versions = library_versions()
    for name in ("numpy", "scipy", "numba", "pot", "scikit-learn", "mapqual"):
        assert versions[name] == metadata.version(name)


def test_two_copies_in_a_folder_ask_importlib_metadata_and_an_egg_gives_its_pkg_info(tmp_path, monkeypatch):
    (tmp_path / "twice-1.0.dist-info").mkdir()
    (tmp_path / "twice-2.0.dist-info").mkdir()
    (tmp_path / "old_style-3.0-py3.11.egg-info").mkdir()
    (tmp_path / "old_style-3.0-py3.11.egg-info" / "PKG-INFO").write_text(
        "Name: old-style\nVersion: 3.0.1\n\nx"
    )
    (tmp_path / "no_info.egg-info").mkdir()
    (tmp_path / "Fine_Name-4.1.post2.dist-info").mkdir()
    monkeypatch.setattr(sys, "path", [str(tmp_path)])
    _version._listed_versions.cache_clear()
    try:
        listed = _version._listed_versions()
        assert listed == {"twice": None, "old_style": "3.0.1", "no_info": None, "fine_name": "4.1.post2"}
        assert _version.distribution_version("fine-name") == "4.1.post2"  # PEP 503 spelling
    finally:
        _version._listed_versions.cache_clear()


def test_a_command_start_does_not_import_importlib_metadata(tmp_path):
    code = "import sys, mapqual.core.base.provenance as p; p.library_versions(); "
    code += "print('importlib.metadata' in sys.modules)"
    for cwd in (ROOT, tmp_path):  # the source tree (its mapqual.egg-info, if built) and elsewhere
        res = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=cwd
        )
        assert res.stdout.strip() == "False"
