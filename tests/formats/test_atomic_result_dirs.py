"""Result folders: replaced only when they hold nothing but a previous result."""

import json

import pytest

from mapqual.core.base.errors import FormatError
from mapqual.formats.files.atomic import RESULT_MANIFEST, atomic_dir, check_result_dir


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


def test_atomic_set_publishes_everything_or_nothing(tmp_path, monkeypatch):
    from mapqual.formats.files import atomic

    main, side, world, pic = (
        tmp_path / "g.npz",
        tmp_path / "g.csv",
        tmp_path / "g_world",
        tmp_path / "pics" / "p.png",
    )
    main.write_text("old main")
    side.write_text("old side")
    world.mkdir()
    (world / "a").write_text("old a")

    def listing():
        return sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))

    before = listing()
    with pytest.raises(OSError, match="No space"):
        with atomic.atomic_set() as stage:
            stage(main).write_text("new main")
            stage(main).with_suffix(".csv").write_text("new side")  # a side file derived from the staged name
            stage(world).mkdir()
            stage(pic).write_text("png")
            raise OSError(28, "No space left on device")
    assert listing() == before + ["pics"]  # the picture's folder was made; nothing else changed
    assert (
        main.read_text() == "old main"
        and side.read_text() == "old side"
        and (world / "a").read_text() == "old a"
    )

    moved = []
    real = atomic.os.replace
    monkeypatch.setattr(atomic.os, "replace", lambda a, b: (moved.append(str(b)), real(a, b))[1])
    with atomic.atomic_set() as stage:
        with atomic.atomic_path(stage(main)) as tmp:  # writers may be atomic themselves
            tmp.write_text("new main")
        stage(main).with_suffix(".csv").write_text("new side")
        w = stage(world)
        w.mkdir()
        (w / "b").write_text("new b")
        stage(pic).write_text("png")
        assert not pic.exists() and main.read_text() == "old main"  # nothing published before the end
    assert main.read_text() == "new main" and side.read_text() == "new side" and pic.read_text() == "png"
    assert sorted(p.name for p in world.iterdir()) == ["b"]  # the folder replaced as a whole
    assert listing() == sorted(
        ["g.npz", "g.csv", "g_world", "g_world/b", "pics", "pics/p.png"]
    )  # no staging left
    in_main_folder = [
        m for m in moved if m in (str(main), str(side), str(world))
    ]  # not the moves inside the staging
    assert in_main_folder and in_main_folder[-1] == str(main), (
        moved
    )  # the main output last, after its side files


def test_a_result_of_another_command_or_holding_an_input_is_not_replaced(tmp_path):
    out = tmp_path / "run"
    with atomic_dir(out, command="explore", parameters={"seed": 3}) as tmp:
        (tmp / "map.ot").write_text("the map")
        (tmp / "run.mcap").write_text("the bag")
    manifest = json.loads((out / RESULT_MANIFEST).read_text())
    assert manifest["command"] == "explore" and manifest["provenance"]["parameters"] == {"seed": 3}
    with pytest.raises(FormatError, match=r"map\.ot: an input of this run lies inside the output folder"):
        check_result_dir(out, "eval-metrics", [out / "map.ot", tmp_path / "ref.npz"])
    with pytest.raises(FormatError, match=r"holds a result of `mapqual explore`, not of eval-metrics"):
        with atomic_dir(out, command="eval-metrics", inputs=[tmp_path / "map.npz"]) as tmp:
            (tmp / "cuboids.csv").write_text("x")
    assert sorted(p.name for p in out.iterdir()) == [RESULT_MANIFEST, "map.ot", "run.mcap"]
    with atomic_dir(out, command="explore", inputs=[tmp_path / "world"]) as tmp:  # the same command: a rerun
        (tmp / "map.ot").write_text("new map")
    assert (out / "map.ot").read_text() == "new map" and not (out / "run.mcap").exists()
    (out / RESULT_MANIFEST).write_text(json.dumps({"files": ["map.ot"]}))  # a manifest without its command
    with pytest.raises(FormatError, match="an unnamed command"):
        check_result_dir(out, "explore")
    check_result_dir(
        tmp_path / "new", "explore", [out / "map.ot"]
    )  # nothing to lose in a folder still to make


def test_an_unwritable_place_names_the_output_not_the_staging(tmp_path, monkeypatch):
    from mapqual.formats.files import atomic

    def refused(*a, **k):
        raise OSError(2, "No such file or directory")

    monkeypatch.setattr(atomic.tempfile, "mkstemp", refused)
    monkeypatch.setattr(atomic.tempfile, "mkdtemp", refused)
    for opener in (
        lambda: atomic.atomic_path(tmp_path / "x.npz"),
        lambda: atomic.atomic_dir(tmp_path / "res"),
    ):
        with pytest.raises(
            FormatError, match=r"(x\.npz|res): cannot write in .* \(No such file or directory\)"
        ):
            with opener():
                pass
    with pytest.raises(FormatError, match=r"g\.npz: cannot write in"):
        with atomic.atomic_set() as stage:
            stage(tmp_path / "g.npz")


def test_a_result_written_before_manifests_named_their_command_is_rerun(tmp_path):
    out = tmp_path / "metrics"
    with atomic_dir(out, command="eval-metrics") as d:
        (d / "cuboids.csv").write_text("x")
    m = json.loads((out / RESULT_MANIFEST).read_text())
    del m["command"]
    m["provenance"]["command"] = "mapqual -q eval-metrics --map m.npz --reference r.npz -o metrics"
    (out / RESULT_MANIFEST).write_text(json.dumps(m))
    check_result_dir(out, "eval-metrics")  # its command line names the command
    with pytest.raises(FormatError, match="not of explore"):
        check_result_dir(out, "explore")
