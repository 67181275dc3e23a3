"""Pictures carry what produced them: producer and the running command's provenance."""

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from PIL import Image

from mapqual.core.base import provenance as prov_mod
from mapqual.formats.files.pictures import save_figure


def test_png_pdf_svg_name_the_command_and_versions(tmp_path, monkeypatch):
    monkeypatch.setattr(prov_mod, "_CURRENT_COMMAND", ["mapqual", "eval-metrics", "--cuboid", "0.5"])
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    png = save_figure(fig, tmp_path / "a.png", "mapqual eval-metrics", dpi=50)
    text = Image.open(png).text
    assert text["Software"] == "mapqual eval-metrics"
    desc = json.loads(text["Description"])
    assert desc["command"] == "mapqual eval-metrics --cuboid 0.5" and "numpy" in desc["versions"]
    from mapqual_cli.report.gather import file_record

    assert (
        file_record(png).command == "mapqual eval-metrics --cuboid 0.5"
    )  # the report lists the picture's command
    save_figure(fig, tmp_path / "b.png", description="given")
    assert Image.open(tmp_path / "b.png").text["Description"] == "given"
    svg = save_figure(fig, tmp_path / "c.svg").read_text()
    assert "eval-metrics --cuboid 0.5" in svg
    pdf = save_figure(fig, tmp_path / "d.pdf").read_bytes()
    assert b"/Subject" in pdf and b"eval-metrics --cuboid 0.5" in pdf
    from mapqual.formats.files.ownership import file_kind

    jpg = save_figure(fig, tmp_path / "e.jpg")  # no metadata fields: a comment segment
    assert b"eval-metrics --cuboid 0.5" in jpg.read_bytes()[:4096] and file_kind(jpg) == "mapqual-picture"
    plt.close(fig)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.png",
        "b.png",
        "c.svg",
        "d.pdf",
        "e.jpg",
    ]  # no temporaries
