"""The library halves of ``mapqual ingest`` and ``mapqual simulate``, without the CLI.

* `ingest_to_scanlog` copies a source into a scan log whose scans read back equal, prints
  nothing, and refuses an output that is not ``*.mcap`` or is the source itself;
* `write_simulation_bag` records a tiny experiment: one cloud, one tf and one ground-truth
  pose per sweep, one static tf and one provenance record; the same experiment twice gives
  the same bytes.
"""

from __future__ import annotations

import numpy as np
import pytest

from mapqual.core.base.errors import ConfigError
from mapqual.core.base.scan import Scan
from mapqual.formats.recordings.scanlog import ScanLog, write_scanlog
from mapqual.formats.sources.ingest import ingest_to_scanlog


def _scans(rng, n=3):
    return [
        Scan(
            (i + 1) * 100_000_000,
            np.array([0.5 * i, 0.0, 1.0]),
            [0, 0, 0, 1],
            rng.uniform(-3, 3, (200, 3)).astype(np.float32),
        )
        for i in range(n)
    ]


def test_ingest_to_scanlog_copies_every_scan(tmp_path, rng, capsys):
    scans = _scans(rng)
    src = write_scanlog(tmp_path / "in.mcap", scans)
    steps = []
    out, source = ingest_to_scanlog(src, tmp_path / "out.mcap", progress=steps.append)
    assert capsys.readouterr() == ("", "")
    assert source.summary.scans_kept == 3 and sum(steps) == 3
    back = list(ScanLog(out))
    assert len(back) == 3
    for a, b in zip(scans, back, strict=True):
        assert a.stamp_ns == b.stamp_ns
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_allclose(a.origin, b.origin)


def test_ingest_to_scanlog_refuses_bad_outputs(tmp_path, rng):
    src = write_scanlog(tmp_path / "in.mcap", _scans(rng))
    with pytest.raises(ConfigError, match="name it \\*.mcap"):
        ingest_to_scanlog(src, tmp_path / "out.bag")
    with pytest.raises(ConfigError, match="would overwrite the source"):
        ingest_to_scanlog(src, src)


def test_write_simulation_bag_topics_and_determinism(tmp_path):
    from mapqual.core.sim.experiments import Experiment, ExperimentConfig
    from mapqual.core.sim.lidar import LidarSimulator, load_sensor
    from mapqual.core.sim.world import generate_world
    from mapqual.formats.recordings.sim_bag import GROUND_TRUTH_TOPIC, PROVENANCE_TOPIC, write_simulation_bag

    world = generate_world("rect", 2, size=20.0, seed=3)

    def record(path):
        exp = Experiment(
            world, LidarSimulator(world.mesh, load_sensor("os1-16"), 0.6), ExperimentConfig(stops=2, seed=3)
        )
        return write_simulation_bag(path, exp, "ros2", None, {"producer": "test"})

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    counts = record(tmp_path / "a" / "run.mcap")
    assert counts["scans"] == 2 and counts["points"] > 0 and counts["cloud_topic"] == "/ouster/points"
    topics = counts["topics"]
    assert topics["/ouster/points"] == 2 and topics[GROUND_TRUTH_TOPIC] == 2 and topics["/tf"] == 2
    assert topics["/tf_static"] == 1 and topics[PROVENANCE_TOPIC] == 1
    record(tmp_path / "b" / "run.mcap")  # the same name: a bag records its own name
    assert (tmp_path / "a" / "run.mcap").read_bytes() == (tmp_path / "b" / "run.mcap").read_bytes()
