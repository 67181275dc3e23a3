"""``--config FILE.yaml`` of degrade-study, compare-policies and explore: the file's values are
used, flags override them, an unknown key is one error line naming the file and the key, and
the resolved configuration written as OUTPUT/config.yaml reads back to the same configuration.

References: the resolved configuration the run writes and the parameters the run itself
records in its own result files (summary.json / the study's task parameters)."""

from __future__ import annotations

import json

import pytest
import yaml
from cli_helpers import error_line, run_cli, write_small_reference

from mapqual.core.sim.world import generate_world
from mapqual.formats.products.world_folder import save_world

STUDY = "samples: 2\niterations: 4\ncuboid: 0.4\nmodels: occ\nno-plots: true\nserial: true\n"


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return save_world(generate_world("rect", 3, 16.0, "uniform", 5), tmp_path_factory.mktemp("cw") / "w")


def _config(folder) -> dict:
    return yaml.safe_load((folder / "config.yaml").read_text())


def test_degrade_study_file_flags_and_written_config(tmp_path, capsys):
    ref = write_small_reference(tmp_path / "ref.npz")
    (tmp_path / "study.yaml").write_text(STUDY + "seed: 3\n")
    out = tmp_path / "s"
    code, _, err = run_cli(
        ["degrade-study", ref, "--config", tmp_path / "study.yaml", "--seed", "4", "-o", out], capsys
    )
    assert code == 0, err
    cfg = _config(out)
    # from the file (the key with dashes, and `no-plots: true` as plots off), the flag over the file
    assert cfg["samples"] == 2 and cfg["iterations"] == 4 and cfg["cuboid"] == 0.4 and cfg["models"] == "occ"
    assert cfg["plots"] is False and cfg["serial"] is True and cfg["seed"] == 4
    assert cfg["good_fraction"] == 0.2  # a default: every option is in the resolved configuration
    summary = json.loads((out / "summary.json").read_text())
    assert not list(out.glob("*.png"))  # plots off, as the file says
    run = summary["parameters"]  # what the study itself records
    assert (run["seed"], run["samples"], run["iterations"], run["models"]) == (4, 2, 4, ["occ"])
    # the written file is a --config file: the same resolved configuration again
    again = tmp_path / "again.yaml"
    again.write_text((out / "config.yaml").read_text())
    code, _, err = run_cli(["degrade-study", "--config", again], capsys)
    assert code == 0, err
    assert _config(out) == cfg


def test_explore_config_file(world, tmp_path, capsys):
    (tmp_path / "run.yaml").write_text(
        f"world: {world}\npolicy: nomega\nmax-goals: 1\ndiscovered: 0.99\nscans_per_stop: 2\nseed: 1\n"
    )
    out = tmp_path / "run"
    code, _, err = run_cli(["explore", "--config", tmp_path / "run.yaml", "--seed", "2", "-o", out], capsys)
    assert code == 0, err
    cfg = _config(out)
    assert cfg["world"] == str(world) and cfg["policy"] == "nomega" and cfg["max_goals"] == 1
    assert cfg["seed"] == 2 and cfg["scans_per_stop"] == 2 and cfg["height_band"] == [0.2, 1.0]
    recorded = json.loads((out / "summary.json").read_text())
    text = json.dumps(recorded)
    assert '"policy": "nomega"' in text and '"max_goals": 1' in text and '"seed": 2' in text
    # config.yaml is part of the result folder: the run can replace it, from its own config
    code, _, err = run_cli(["explore", "--config", out / "config.yaml", "-o", tmp_path / "run2"], capsys)
    assert code == 0, err
    assert {**_config(tmp_path / "run2"), "output": str(out)} == cfg


def test_compare_policies_config_file(world, tmp_path, capsys):
    (tmp_path / "c.yaml").write_text(
        f"world: [{world}]\npolicies: nobs\nnoise_levels: '0'\nruns: 1\nmax_goals: 1\ndiscovered: 0.99\n"
        "serial: true\nalpha-sweep: '1'\n"
    )
    out = tmp_path / "study"
    code, _, err = run_cli(["compare-policies", "--config", tmp_path / "c.yaml", "-o", out], capsys)
    assert code == 0, err
    cfg = _config(out)
    assert cfg["world"] == [str(world)] and cfg["policies"] == "nobs"
    assert cfg.get("seeds", cfg.get("runs")) == 1  # the option is --seeds (alias --runs)
    assert cfg["max_goals"] == 1 and cfg["serial"] is True
    code, _, err = run_cli(["compare-policies", "--config", out / "config.yaml"], capsys)
    assert code == 0, err  # the same study: resumed from its own folder
    assert _config(out) == cfg


@pytest.mark.parametrize(
    "text,message",
    [
        ("samples: 2\nsampels: 3\n", "unknown key 'sampels'; mapqual degrade-study takes "),
        ("- samples\n", "expected a mapping of option names to values, got list"),
        ("samples: [2\n", "not valid YAML at line"),
    ],
)
def test_bad_config_file_is_one_line(text, message, tmp_path, capsys):
    ref = write_small_reference(tmp_path / "ref.npz")
    (tmp_path / "bad.yaml").write_text(text)
    code, _, err = run_cli(
        ["degrade-study", ref, "--config", tmp_path / "bad.yaml", "-o", tmp_path / "s"], capsys
    )
    line = error_line(err)
    assert code == 1 and str(tmp_path / "bad.yaml") in line and message in line, line
    assert not (tmp_path / "s").exists()


def test_bad_value_in_config_file_names_the_option(tmp_path, capsys):
    ref = write_small_reference(tmp_path / "ref.npz")
    (tmp_path / "bad.yaml").write_text("samples: many\n")
    code, _, err = run_cli(
        ["degrade-study", ref, "--config", tmp_path / "bad.yaml", "-o", tmp_path / "s"], capsys
    )
    assert code == 2 and "--samples" in err and "many" in err
