"""mapqual from Python, notebook style (each ``# %%`` is a cell in VS Code / Jupytext).

A tiny generated world, a simulated lidar run recorded as a ROS 2 bag, the occupancy map
of that run (`mapqual.build_map`), and its local quality against the world's mesh
(`mapqual.evaluate`): the per-cuboid table and the median of every metric. The same steps
on the command line are ``gen-world``, ``simulate``, ``build-map`` and ``eval-metrics``.

    python examples/api_walkthrough.py [OUT_DIR]

Sizes come from the environment (WORLD_SIZE, WORLD_COUNT, STOPS) so a test can run it small.
"""
# ruff: noqa: E402  (each cell imports what it uses, as a notebook does)

# %% set-up: where the files go, and how big the world is
import os
import sys
import tempfile
from pathlib import Path

import mapqual

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="mapqual-api-"))
out.mkdir(parents=True, exist_ok=True)
WORLD_SIZE = float(os.environ.get("WORLD_SIZE", 20.0))  # m, side of the square world
WORLD_COUNT = int(os.environ.get("WORLD_COUNT", 4))  # assets
STOPS = int(os.environ.get("STOPS", 10))  # lidar sweeps, one per random stop
print(f"mapqual {mapqual.__version__}: files in {out}")

# %% a world: ground, walls and a few boxes placed by a point process (gen-world)
from mapqual.core.base.provenance import provenance
from mapqual.core.sim.world import generate_world
from mapqual.formats.products.world_folder import save_world

world = generate_world("rect", WORLD_COUNT, size=WORLD_SIZE, seed=1)
world_dir = save_world(world, out / "world", provenance(parameters=world.parameters))
print(f"world {world.name}: {len(world.placements)} assets, {world.mesh.n_triangles} triangles")

# %% a lidar run through it, written as a real ROS 2 bag (simulate --experiment random)
from mapqual.core.sim.experiments import Experiment, ExperimentConfig
from mapqual.core.sim.lidar import LidarSimulator, load_sensor
from mapqual.formats.recordings.sim_bag import write_simulation_bag

experiment = Experiment(
    world, LidarSimulator(world.mesh, load_sensor("os1-16"), 0.6), ExperimentConfig(stops=STOPS, seed=1)
)
bag = out / "run.mcap"
counts = write_simulation_bag(bag, experiment, "ros2")
print(f"bag {bag.name}: {counts['scans']} scans, {counts['points']:,} points")

# %% the occupancy map of the run (build-map): OctoMap's update rule, log-odds per voxel
built = mapqual.build_map(bag, res=0.1, max_range=20.0)
print(f"map: {built.counts()['occupied']:,} occupied / {built.counts()['known']:,} known voxels")
for text in built.warnings:
    print("warning:", text)

# %% its local quality, cuboid by cuboid, against the world's mesh (eval-metrics)
quality = mapqual.evaluate(built.to_grid(), world_dir, cuboid=1.0, z_offset=0.1)
print(f"{quality.counts['cuboids']} cuboids, {quality.counts['observed_u_occ']} observed U_occ")

# %% the medians (over observed U_occ cuboids; L1 over observed U_empty ones)
for column, median in quality.medians().items():
    print(f"  {column:>14}  {median:.4g}")

# %% the table, ready for numpy (a record array) or pandas (if installed)
records = quality.to_records()
print(f"table: {len(records)} rows, columns {', '.join(records.dtype.names[:6])}, ...")
try:
    frame = quality.to_pandas()
except ImportError:
    frame = None
if frame is not None:
    print(frame.groupby("set")[quality.columns[0]].median())
