"""The plan of `mapqual demo`: every step is an ordinary mapqual command line.

The demo is a list of `DemoStep` s, each a command line of the CLI (paths relative to the
demo folder) with the outputs it writes and the steps it needs. Running the steps one by
one by hand in the demo folder gives the same files; `demo.json` records them, and
`mapqual report` lists them.

Pipeline (thesis chapters 3–6): a seeded tree world (gen-world) → a short exploration run
recorded as a real MCAP bag (``explore --bag`` when that command exists, else ``simulate
--experiment random``) → the occupancy map (build-map) → the reference grid of the world
(build-reference) → all metrics per cuboid (eval-metrics) → the viewpoint statistics
(stats) → the indicator tests and a small random-forest predictor on this one run
(test-indicators, train-predictor, predict-quality) → the next best view from the last
pose (plan-nbv) → the HTML report (report).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mapqual.core.base.errors import ConfigError

DEMO_FORMAT = "mapqual-demo"
DEMO_VERSION = 1


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of the demo. The default runs in a few minutes; `QUICK` keeps every step, smaller."""

    size: float = 25.0  # world side (m)
    trees: int = 12
    stops: int = 12  # recorded stops (simulate) or goals (explore)
    scans_per_stop: int = 3  # sweeps at each stop: voxels need ~2 hits to pass p̂ = 0.8
    seed: int = 7
    res: float = 0.1
    cuboid: float = 1.0
    n_estimators: int = 50
    repeats: int = 5
    nbv_steps: int = 3
    plots: bool = (
        True  # figures of eval-metrics, stats, indicators, predictor (matplotlib is most of their time)
    )
    quick: bool = False

    def check(self) -> DemoConfig:
        if not (self.size >= 12.0):
            raise ConfigError(f"demo --size {self.size!r}: the world must be at least 12 m wide")
        if self.trees < 1 or self.stops < 2:
            raise ConfigError(
                f"demo: --trees {self.trees!r} and --stops {self.stops!r}; expected ≥ 1 tree and ≥ 2 stops"
            )
        return self

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


QUICK = DemoConfig(
    size=16.0,
    trees=3,
    stops=4,
    scans_per_stop=2,
    n_estimators=20,
    repeats=2,
    nbv_steps=1,
    plots=False,
    quick=True,
)


@dataclass
class DemoStep:
    name: str
    title: str
    argv: (
        list[str] | Callable[[Path], list[str]]
    )  # a callable is resolved when the step runs (in the demo folder)
    outputs: list[str]
    needs: list[str] = field(default_factory=list)
    command_name: str = ""  # the subcommand, when argv is resolved later

    @property
    def command(self) -> str:
        """The subcommand name (the first word of the command line)."""
        return self.command_name or (self.argv[0] if isinstance(self.argv, list) else self.name)

    def resolve(self, folder: Path) -> list[str]:
        return list(self.argv(folder)) if callable(self.argv) else list(self.argv)


def _f(x: float) -> str:
    return f"{x:g}"


def plan_demo(cfg: DemoConfig, available: set[str]) -> list[DemoStep]:
    """The demo's steps for the commands ``available`` in this installation."""
    cfg.check()
    seed = str(cfg.seed)
    figs = [] if cfg.plots else ["--no-plots"]
    steps = [
        DemoStep(
            "world",
            "generate a tree world",
            [
                "gen-world",
                "--asset",
                "trees",
                "--count",
                str(cfg.trees),
                "--size",
                _f(cfg.size),
                "--seed",
                seed,
                "--preview",
                "world/preview.png",
                "-o",
                "world",
            ],
            ["world/world.json", "world/preview.png"],
        )
    ]
    if "explore" in available:
        bag = "explore/run.mcap"
        steps.append(
            DemoStep(
                "recording",
                "explore it (NBV, nobs policy) and record the run as an MCAP bag",
                [
                    "explore",
                    "--world",
                    "world",
                    "--policy",
                    "nobs",
                    "--max-goals",
                    str(cfg.stops),
                    "--discovered",
                    "0.99",
                    "--scans-per-stop",
                    str(cfg.scans_per_stop),
                    "--seed",
                    seed,
                    "--res",
                    _f(cfg.res),
                    "--cuboid",
                    _f(cfg.cuboid),
                    "--bag",
                    "-o",
                    "explore",
                ],
                [bag, "explore/summary.json", "explore/trajectory.tum"],
                ["world"],
            )
        )
        pose_source = "explore/trajectory.tum"
    else:
        bag = "recording/run.mcap"
        steps.append(
            DemoStep(
                "recording",
                "drive it (random stops) and record the run as an MCAP bag",
                [
                    "simulate",
                    "--world",
                    "world",
                    "--experiment",
                    "random",
                    "--stops",
                    str(cfg.stops),
                    "--scans-per-stop",
                    str(cfg.scans_per_stop),
                    "--seed",
                    seed,
                    "-o",
                    bag,
                ],
                [bag, bag + ".json"],
                ["world"],
            )
        )
        pose_source = bag
    steps += [
        DemoStep(
            "map",
            "build the occupancy map from the bag",
            ["build-map", bag, "--res", _f(cfg.res), "--preview", "map/map.png", "-o", "map/map.npz"],
            ["map/map.npz", "map/map.png"],
            ["recording"],
        ),
        DemoStep(
            "reference",
            "voxelise the world mesh into the reference grid",
            [
                "build-reference",
                "world",
                "--res",
                _f(cfg.res),
                "--preview",
                "reference/reference.png",
                "-o",
                "reference/reference.npz",
            ],
            ["reference/reference.npz", "reference/reference.png"],
            ["world"],
        ),
        DemoStep(
            "metrics",
            "evaluate every metric per cuboid (map vs reference)",
            [
                "eval-metrics",
                "--map",
                "map/map.npz",
                "--reference",
                "reference/reference.npz",
                "--cuboid",
                _f(cfg.cuboid),
                *figs,
                "-o",
                "metrics",
            ],
            ["metrics/cuboids.csv"],
            ["map", "reference"],
        ),
        DemoStep(
            "cuboid",
            "draw the best-mapped tree cuboid: reference / map / thresholded map (Fig. 3.2)",
            lambda folder: [
                "show-cuboid",
                "metrics",
                "--at",
                *[f"{v:g}" for v in best_cuboid(folder / "metrics" / "cuboids.csv", cfg.cuboid)],
                "-o",
                "views/cuboid.png",
            ],
            ["views/cuboid.png"],
            ["metrics"],
            command_name="show-cuboid",
        ),
        DemoStep(
            "stats",
            "viewpoint statistics of the recording",
            ["stats", bag, "--cuboid", _f(cfg.cuboid), *figs, "-o", "stats/stats.npz"],
            ["stats/stats.npz", "stats/stats.csv"],
            ["recording"],
        ),
        DemoStep(
            "indicators",
            "test the statistics as quality indicators (Mann–Whitney)",
            [
                "test-indicators",
                "--stats",
                "stats/stats.npz",
                "--metrics",
                "metrics",
                *figs,
                "-o",
                "indicators",
            ],
            ["indicators/ratios.md"],
            ["metrics", "stats"],
        ),
        DemoStep(
            "predictor",
            "train a small quality predictor on this run",
            [
                "train-predictor",
                "--stats",
                "stats/stats.npz",
                "--metrics",
                "metrics",
                "--n-estimators",
                str(cfg.n_estimators),
                "--repeats",
                str(cfg.repeats),
                "--seed",
                seed,
                *figs,
                "-o",
                "predictor",
            ],
            ["predictor/model.skops", "predictor/report.json"],
            ["metrics", "stats"],
        ),
        DemoStep(
            "prediction",
            "predict the quality of every observed cell without the reference",
            [
                "predict-quality",
                "--model",
                "predictor",
                "--stats",
                "stats/stats.npz",
                "--map",
                "map/map.npz",
                *figs,
                "-o",
                "prediction",
            ],
            ["prediction/predicted.csv"],
            ["predictor", "map"],
        ),
        DemoStep(
            "nbv",
            "plan the next best views from the last pose",
            lambda folder: [
                "plan-nbv",
                "--map",
                "map/map.npz",
                "--stats",
                "stats/stats.npz",
                "--pose",
                *[f"{v:.3f}" for v in last_pose(folder / pose_source)],
                "--policy",
                "nobs",
                "--steps",
                str(cfg.nbv_steps),
                "--seed",
                seed,
                "-o",
                "nbv",
            ],
            ["nbv/goals.json"],
            ["map", "stats"],
            command_name="plan-nbv",
        ),
        DemoStep(
            "report",
            "gather everything into one HTML page",
            ["report", ".", "--title", "mapqual demo", "-o", "report.html"],
            ["report.html"],
            [],
        ),
    ]
    return steps


def best_cuboid(table: Path, cuboid: float) -> tuple[float, float, float]:
    """Centre of the observed U_occ cuboid with the most occupied map voxels (most reference
    voxels if none)."""
    from mapqual.formats.products.stats_file import read_table

    cols, _ = read_table(table)
    occ = np.asarray(cols["set"]).astype(str) == "occ"
    if not occ.any():
        raise ConfigError(f"{table}: no U_occ cuboid to draw")
    n_rec = next((k for k in cols if k.startswith("n_rec")), None)
    score = np.asarray(cols[n_rec] if n_rec else cols["n_gt"], dtype=float)
    observed = np.asarray(cols.get("observed", np.ones(occ.size, bool))).astype(bool)
    score = (
        np.where(occ & observed, score, -1.0)
        if (occ & observed).any()
        else np.where(occ, np.asarray(cols["n_gt"], float), -1.0)
    )
    i = int(np.argmax(score))
    x, y, z = (round(float(cols[k][i]) + 0.5 * cuboid, 3) for k in ("x", "y", "z"))
    return x, y, z


def last_pose(path: Path) -> tuple[float, float, float]:
    """(x, y, yaw) of the last pose of a run: a TUM trajectory, or the last scan of a bag."""
    from mapqual.core.base.transforms import quat_to_euler

    path = Path(path)
    if path.suffix.lower() in (".tum", ".txt"):
        from mapqual.formats.products.trajectory import read_tum

        traj = read_tum(path)
        if len(traj) == 0:
            raise ConfigError(f"{path}: empty trajectory; cannot find the robot's last pose")
        return (
            float(traj.positions[-1, 0]),
            float(traj.positions[-1, 1]),
            float(quat_to_euler(traj.quats[-1])[2]),
        )
    from mapqual.formats.sources.registry import IngestOptions, open_scan_source

    last = None
    for scan in open_scan_source(path, IngestOptions()):
        last = scan
    if last is None:
        raise ConfigError(f"{path}: no scan in the recording; cannot find the robot's last pose")
    return float(last.origin[0]), float(last.origin[1]), float(quat_to_euler(np.asarray(last.orientation))[2])


def quick_config(quick: bool, **overrides) -> DemoConfig:
    base = QUICK if quick else DemoConfig()
    return replace(base, **{k: v for k, v in overrides.items() if v is not None}).check()
