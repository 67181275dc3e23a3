"""Policy comparison (thesis §6.3, Fig. 6.2): exploration runs on the shared study runner, and their summary.

`policy_tasks` builds one `TaskSpec` per (world, noise level, run, policy, α) — α only
varies for the statistics policies (``--alpha-sweep``; the baselines ignore it) — and
`exploration_task` runs one exploration and returns its per-stop table
(`mapqual.core.nbv.exploration`). Generated worlds travel as their generation parameters
(`sim_world.generate_world` is deterministic), so remote workers need no shared files;
given world folders are named in the specs by their paths, and so is the quality model
file. This module reads neither: the tasks and checks get them from the ``load_world`` /
``load_model`` functions their caller binds (the formats layer's
``study_inputs.exploration_task`` and ``study_inputs.check_policy_tasks`` take them from
the objects ``study_inputs.policy_inputs`` read on the client, which the runner sends to
every worker, else from the files). Seeds come
from `study_runner.task_seed(seed, world, noise, run)`: every policy of one (world,
noise, run) starts from the same pose with the same noise streams. `policy_tasks` ends with
`check_policy_tasks`: every world is loaded and every parameter goes through the checks
a task makes before exploring, so a bad one fails before the study folder is written.

Summaries (Q in the study's ``q_norm``: with ``thesis`` every run's table is renormalised by
`study_tables` with eq. 6.5's min and max over all cuboids of all runs and steps of the study):

* `resample_curve`: Q as a function of the discovered ratio on a common grid — at ``d``
  the Q of the first stop whose discovered ratio reached ``d`` (NaN beyond the run's
  last stop);
* `path_curve`: Q as a function of the travelled path length on a common grid (`path_grid`)
  — at ℓ the Q of the last stop reached within ℓ metres (NaN beyond the run's path);
* `curve_bands`: per (world type, policy) the mean, min and max over runs (Fig. 6.2, and
  the same against path length); a path-gain run's policy is ``POLICY+path``;
* the paired tests of each policy against each baseline (STUDY/tests.csv) are in
  `mapqual.core.nbv.significance`;
* `policy_summary`: per (world type or ``all``, policy, α) the mean Q at 30/50/70 %
  discovered (a run's Q at a ratio is that of its first stop that reached it — for ratios
  below its first stop, the first stop's; runs that never reach a ratio are left out of
  that mean), the area under the Q–discovered curve between 0.3 and 0.7 divided by 0.4
  (the mean Q there, on the same curve; the part a run never reached counts 0), goals
  and travelled path length, and the number of runs;
* `best_alpha`: the α with the highest mean AUC over the statistics policies.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mapqual.core.base.errors import StudyError
from mapqual.core.nbv.policies import ALPHA_POLICIES, POLICIES
from mapqual.core.runner import TaskOutput, TaskSpec, task_seed

D_GRID = np.round(np.arange(0.0, 1.0001, 0.01), 2)
Q_LEVELS = (0.3, 0.5, 0.7)
AUC_RANGE = (0.3, 0.7)


def _alpha_tag(a: float) -> str:
    return f"{a:g}".replace(".", "p").replace("-", "m")


def policy_tasks(
    worlds: list[dict],
    policies,
    noise_levels,
    runs: int,
    alphas,
    default_alpha: float,
    explore: dict,
    seed: int = 0,
    check: bool = True,
    load_world: Callable | None = None,
    load_model: Callable | None = None,
    gains=("point",),
) -> list[TaskSpec]:
    """Tasks for every combination; ``worlds`` items are ``{"name", "type", "generate": {...}}``
    or ``{"name", "type", "path"}``. ``runs``: the seeds (``--seeds``) per (world, noise level,
    policy). ``gains``: the gains the gain policies (statistics, quality) run with — each gain
    other than ``point`` adds a run per policy and α, with ``gain`` set in its exploration
    parameters and ``-GAIN`` ending its id (a point-gain task keeps the parameters and id it
    had before gains were a study dimension, so older study folders resume).

    ``check`` (default): `check_policy_tasks` on the result (with ``load_world`` and
    ``load_model``) — every world is loaded and every parameter checked as the tasks
    would, so a bad one fails here, before a study folder is written, and not inside the
    first task."""
    if not list(policies):
        raise StudyError(f"--policies: give at least one of {', '.join(POLICIES)}")
    if not list(noise_levels):
        raise StudyError("--noise-levels: give at least one localisation noise level (0 = perfect)")
    for p in policies:
        if p not in POLICIES:
            raise StudyError(f"--policies: unknown policy {p!r}; expected some of {', '.join(POLICIES)}")
    from mapqual.core.sim.noise import POSE_NOISE_LEVELS

    for lvl in noise_levels:
        if isinstance(lvl, bool) or lvl not in POSE_NOISE_LEVELS:
            raise StudyError(
                f"--noise-levels: {lvl!r} is not a localisation noise level; expected some of "
                f"{sorted(POSE_NOISE_LEVELS)}"
            )
    if int(runs) != runs or runs < 1:
        raise StudyError(f"--seeds must be a positive integer; got {runs!r}")
    from mapqual.core.nbv.config import GAINS

    gains = list(dict.fromkeys(gains)) or ["point"]
    for g in gains:
        if g not in GAINS:
            raise StudyError(f"--gains: unknown gain {g!r}; expected some of {', '.join(GAINS)}")
    alphas = sorted({float(a) for a in alphas} | {float(default_alpha)})
    tasks = []
    for w in worlds:
        for lvl in noise_levels:
            for r in range(int(runs)):
                ss = task_seed(int(seed), w["name"], int(lvl), r)
                run_seed = int(ss.generate_state(1)[0])
                for p in policies:
                    for g in gains if POLICIES[p].needs_stats else ["point"]:
                        for a in alphas if p in ALPHA_POLICIES else [None]:
                            tid = f"{w['name']}-n{lvl}-r{r}-{p}" + ("" if a is None else f"-a{_alpha_tag(a)}")
                            ex = dict(explore)
                            if g != "point":
                                tid += f"-{g}"
                                ex["gain"] = g
                            params = {
                                "world": w,
                                "noise": int(lvl),
                                "run": r,
                                "policy": p,
                                "alpha": default_alpha if a is None else a,
                                "seed": run_seed,
                                "explore": ex,
                            }
                            tasks.append(TaskSpec(tid, params))
    if check:
        check_policy_tasks(tasks, load_world, load_model)
    return tasks


def _world_of(spec: dict, load_world: Callable | None):
    """The world of a task: generated from its parameters, or read by ``load_world``."""
    from mapqual.core.sim.world import generate_world

    if "generate" in spec:
        return generate_world(**spec["generate"])
    return _read(load_world, "load_world", spec["path"], "a world folder or mesh")


def _read(loader: Callable | None, name: str, path, what: str):
    """``loader(path)``; a `StudyError` if the caller bound no loader."""
    if loader is None:
        raise StudyError(
            f"{path}: {what} to read: pass {name} (a function reading it; the study commands bind "
            "the file readers)"
        )
    return loader(path)


def _task_config(p: Mapping[str, Any]):
    """(`ExploreConfig`, model file or None) of a task's parameters, as `exploration_task` uses them."""
    from mapqual.core.nbv.exploration import ExploreConfig

    explore = dict(p["explore"])
    model_path = explore.pop("model", None)
    try:
        cfg = ExploreConfig(
            **{
                **explore,
                "policy": p["policy"],
                "alpha": p["alpha"],
                "seed": p["seed"],
                "pose_noise_level": p["noise"],
                "threads": 1,
            }
        )
    except TypeError as err:  # an option ExploreConfig does not know
        raise StudyError(f"exploration parameters: {err}") from err
    policy = POLICIES.get(p["policy"])
    return cfg, (model_path if model_path and policy is not None and policy.needs_predictor else None)


def exploration_task(
    task: TaskSpec, load_world: Callable | None = None, load_model: Callable | None = None
) -> TaskOutput:
    """One exploration run of a study (top-level so Dask workers can import it). A given
    world folder is read with ``load_world``, the quality policy's model file with
    ``load_model`` (bind them with `functools.partial`, or use the formats layer's
    ``study_inputs.exploration_task``)."""
    from mapqual.core.nbv.exploration import run_exploration

    p = task.params
    world = _world_of(p["world"], load_world)
    cfg, model_path = _task_config(p)
    model = _read(load_model, "load_model", model_path, "a quality model file") if model_path else None
    res = run_exploration(world, cfg, model=model)
    t = res.table
    table = {k: np.asarray(v) for k, v in t.items() if k != "reason"}
    table["reason"] = np.asarray(t["reason"]).astype(str)
    meta = {
        "world": p["world"]["name"],
        "type": p["world"]["type"],
        "policy": p["policy"],
        "alpha": p["alpha"],
        "noise": p["noise"],
        "run": p["run"],
        "seed": p["seed"],
        "stop_reason": res.stop_reason,
        "seconds": res.seconds,
        "goals": int(len(t["stop"]) - 1),
        "gain": str(p["explore"].get("gain", "point")),
    }
    return TaskOutput(table, meta)


# ------------------------------------------------------------------------------- checks
def check_exploration_setup(world, cfg, model=None) -> None:
    """The checks `exploration.run_exploration` makes on its world and configuration,
    without exploring (no reference voxelisation, no scan): the same functions and
    constructors, on a one-cuboid stand-in where they need a map — ``ExploreConfig.check``
    (--discovered, --max-goals, --scans-per-stop, --q-stride), the pose noise level, the
    sensor (``load_sensor``), the exploration box (--bbox), the mapper (--res,
    --max-range), the viewpoint statistics (--cuboid, --max-range), the dense grids' size
    (--res: `check_dense_grids`), Q (`MapQuality`:
    --cuboid as a multiple of --res, --z-offset as a multiple of --res, --q-metric, --q-norm,
    p̂, d_r), the planner (`NBVPlanner`:
    policy, --alpha, --search-range, --sensor-range, --mount-height, the quality model),
    the ground grid (--robot-radius, --height-band) and the costmap (--step-cost)."""
    from mapqual.core.base.grid import KEY_OFFSET, VoxelGrid
    from mapqual.core.mapping.mapper import OccupancyMapper
    from mapqual.core.nbv.exploration import check_dense_grids, exploration_box, planner_config
    from mapqual.core.nbv.grids import costmap_bfs, ground_grid
    from mapqual.core.nbv.map_quality import MapQuality
    from mapqual.core.nbv.planner import NBVPlanner
    from mapqual.core.sim.lidar import load_sensor
    from mapqual.core.sim.noise import pose_noise_sigmas
    from mapqual.core.stats.viewpoint_stats import ViewpointStats

    cfg.check()
    pose_noise_sigmas(cfg.pose_noise_level)
    model_l = load_sensor(cfg.sensor)
    box = exploration_box(world, cfg.bbox)
    OccupancyMapper(res=cfg.res, max_range=cfg.max_range, threads=1)
    C = ViewpointStats(
        cuboid=cfg.cuboid, sectors=cfg.sectors, max_range=cfg.max_range
    ).cuboid  # a positive number
    check_dense_grids(box, cfg.res, C)  # before Q's stand-in: a --res far too fine allocates nothing
    one_cell = (0.0, 0.0, 0.0, C, C, C)
    stand_in = VoxelGrid(np.zeros((1, 1, 1), np.float32), cfg.res, np.full(3, KEY_OFFSET), kind="binary")
    MapQuality(stand_in, (0, 0, 0, 1, 1, 1), C, cfg.q_z_offset, cfg.p_hat, cfg.d_r, cfg.q_metric)
    pconf = planner_config(cfg, model_l, box)
    NBVPlanner(pconf, model)
    empty_map = VoxelGrid(
        np.full((1, 1, 1), np.nan, np.float32), cfg.res, np.full(3, KEY_OFFSET), kind="logodds"
    )
    ground = ground_grid(empty_map, one_cell, C, cfg.robot_radius, pconf.height_band, 0.0)
    costmap_bfs(ground, (0, 0), pconf.step_cost)


def check_policy_tasks(
    tasks: list[TaskSpec], load_world: Callable | None = None, load_model: Callable | None = None
) -> None:
    """Before a study folder is written: load every world of ``tasks`` (``load_world``: a
    missing or truncated mesh fails here), load the quality model (``load_model``) if a
    task uses it, and run
    `check_exploration_setup` for every distinct (world, policy, α, noise level), with
    the configuration each task builds (`_task_config`)."""
    world_key, world = None, None
    models: dict = {}
    seen: set = set()
    for t in tasks:
        p = t.params
        key = (p["world"]["name"], p["policy"], p["alpha"], p["noise"], p["explore"].get("gain"))
        if key in seen:
            continue
        seen.add(key)
        if world_key != p["world"]["name"]:  # the tasks come world by world: one in memory
            world_key, world = p["world"]["name"], _world_of(p["world"], load_world)
        cfg, model_path = _task_config(p)
        if model_path and model_path not in models:
            models[model_path] = _read(load_model, "load_model", model_path, "a quality model file")
        check_exploration_setup(world, cfg, models.get(model_path))


# ---------------------------------------------------------------------------- summaries
def resample_curve(discovered: np.ndarray, q: np.ndarray, grid: np.ndarray = D_GRID) -> np.ndarray:
    """Q at each ratio of ``grid``: Q of the first stop whose discovered ratio reached it."""
    d = np.maximum.accumulate(np.asarray(discovered, dtype=np.float64))
    q = np.asarray(q, dtype=np.float64)
    ok = np.isfinite(q)
    d, q = d[ok], q[ok]
    out = np.full(len(grid), np.nan)
    if not len(d):
        return out
    idx = np.searchsorted(d, grid - 1e-12, side="left")
    inside = idx < len(d)
    out[inside] = q[idx[inside]]
    out[grid < d[0] - 1e-12] = np.nan  # below the first scan's ratio the run says nothing
    return out


def reached_curve(curve: np.ndarray) -> np.ndarray:
    """``curve`` (from `resample_curve`) with the ratios below the run's first stop given that
    stop's Q: its map had already reached them (the plotted curve leaves them NaN, as no map of
    the run was that small). Beyond the last stop it stays NaN."""
    c = np.array(curve, dtype=np.float64)
    finite = np.isfinite(c)
    if finite.any():
        first = int(np.argmax(finite))
        c[:first] = c[first]
    return c


def _auc(
    curve: np.ndarray, grid: np.ndarray = D_GRID, lo: float = AUC_RANGE[0], hi: float = AUC_RANGE[1]
) -> float:
    """Mean Q over discovered ratios ``lo``..``hi`` (trapezoids on ``grid``) of a `reached_curve`:
    the ratios the run never reached count 0; NaN only for a run without any finite Q."""
    c = np.asarray(curve, dtype=np.float64)
    if not np.isfinite(c).any():
        return math.nan
    sel = (grid >= lo - 1e-9) & (grid <= hi + 1e-9)
    return float(np.trapezoid(np.nan_to_num(c[sel], nan=0.0), grid[sel]) / (hi - lo))


def study_tables(results, q_norm: str = "thesis") -> tuple[dict, dict | None]:
    """The runs' tables with Q in ``q_norm`` (`map_quality.normalise_table`): ``thesis`` takes
    eq. 6.5's min and max of each term over all cuboids of all runs and steps of the study
    (`map_quality.q_bounds`), so that the curves compare; ``fixed`` keeps the tables' Q. Also
    the bounds (None for ``fixed`` or tables without the raw terms)."""
    from mapqual.core.nbv.map_quality import check_q_norm, has_terms, normalise_table, q_bounds

    check_q_norm(q_norm)
    with_terms = [t for t in results.tables.values() if has_terms(t)]
    if q_norm == "fixed" or not with_terms:
        return dict(results.tables), None
    bounds = q_bounds(with_terms)
    return {tid: normalise_table(t, q_norm, bounds) for tid, t in results.tables.items()}, bounds


def path_grid(tables, points: int = 101) -> np.ndarray:
    """A common path-length grid (m) for the Q-against-path curves: 0 to the longest run's path."""
    longest = max((float(np.nanmax(t["travelled"])) for t in tables if len(t["travelled"])), default=0.0)
    return np.linspace(0.0, max(longest, 1e-9), int(points))


def path_curve(travelled: np.ndarray, q: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Q at each path length of ``grid``: Q of the last stop (with a Q) reached within that many
    metres — the map held after driving so far; NaN beyond the run's path."""
    t = np.maximum.accumulate(np.asarray(travelled, dtype=np.float64))
    q = np.asarray(q, dtype=np.float64)
    ok = np.isfinite(q)
    t, q = t[ok], q[ok]
    out = np.full(len(grid), np.nan)
    if not len(t):
        return out
    idx = np.maximum(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0)
    out[:] = q[idx]
    out[grid > t[-1] + 1e-9] = np.nan
    return out


def run_rows(results, q_norm: str = "thesis", grid_by_path: np.ndarray | None = None) -> list[dict]:
    """One summary record per run from a `StudyResults` (tables + meta), Q in ``q_norm``
    (`study_tables`); ``curve`` on `D_GRID`, ``path_curve`` on ``grid_by_path`` (default:
    `path_grid` of the study)."""
    rows = []
    tables, _ = study_tables(results, q_norm)
    if grid_by_path is None:
        grid_by_path = path_grid(tables.values())
    for tid, table in tables.items():
        m = results.meta[tid]
        curve = resample_curve(table["discovered"], table["Q"])
        reached = reached_curve(curve)
        rec = {
            "task": tid,
            **{k: m[k] for k in ("world", "type", "policy", "alpha", "noise", "run", "goals", "stop_reason")},
            "gain": m.get("gain", "point"),
            "final_discovered": float(np.max(table["discovered"])),
            "final_Q": float(table["Q"][-1]),
            **{
                f"final_{k}": float(table[k][-1]) if k in table else math.nan
                for k in ("Q_occ", "Q_empty", "Q_observed", "observed_fraction")
            },
            "path_length": float(table["travelled"][-1]),
            "seconds": float(m.get("seconds", math.nan)),  # the run's wall time (one core)
            "auc": _auc(reached),
            "curve": curve,
            "path_curve": path_curve(table["travelled"], table["Q"], grid_by_path),
            "decision_seconds": float(np.nanmean(table["decision_seconds"]))
            if np.isfinite(table["decision_seconds"]).any()
            else math.nan,
        }
        for lv in Q_LEVELS:
            rec[f"Q@{int(lv * 100)}"] = float(reached[int(round(lv * 100))])  # NaN: never reached
        rows.append(rec)
    return rows


def curve_bands(rows: list[dict], default_alpha: float, key: str = "curve") -> dict:
    """{(type, policy): (mean, min, max, runs)} of the rows' ``key`` curves (``curve``: Q against
    discovered, ``path_curve``: against path length) over runs at the default α (baselines:
    all their runs); a path-gain run's policy is named ``POLICY+path``."""
    from mapqual.core.nbv.significance import policy_label

    out: dict = {}
    groups: dict = {}
    for r in rows:
        if r["policy"] in ALPHA_POLICIES and not math.isclose(r["alpha"], default_alpha):
            continue
        groups.setdefault((r["type"], policy_label(r)), []).append(r[key])
    for key, curves in sorted(groups.items()):
        c = np.array(curves)
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                out[key] = (np.nanmean(c, axis=0), np.nanmin(c, axis=0), np.nanmax(c, axis=0), len(curves))
    return out


def _mean(v) -> float:
    v = np.asarray([x for x in v if x is not None and np.isfinite(x)], dtype=np.float64)
    return float(v.mean()) if v.size else math.nan


def policy_summary(rows: list[dict], by_type: bool = True) -> list[dict]:
    """Aggregate rows per (type or 'all', policy, α): means of Q@levels, AUC, goals, path length.
    A path-gain run's policy is ``POLICY+path`` (`significance.policy_label`)."""
    from mapqual.core.nbv.significance import policy_label

    groups: dict = {}
    for r in rows:
        a = r["alpha"] if r["policy"] in ALPHA_POLICIES else math.nan
        for t in (r["type"], "all") if by_type else ("all",):
            groups.setdefault((t, policy_label(r), a), []).append(r)
    out = []
    order = {p: i for i, p in enumerate(POLICIES)}
    for (t, p, a), rs in sorted(
        groups.items(),
        key=lambda kv: (
            kv[0][0] == "all",
            kv[0][0],
            order[kv[0][1].split("+")[0]],
            kv[0][1],
            -1 if math.isnan(kv[0][2]) else kv[0][2],
        ),
    ):
        rec = {"type": t, "policy": p, "alpha": a, "runs": len(rs)}
        for lv in Q_LEVELS:
            k = f"Q@{int(lv * 100)}"
            rec[k] = _mean(r[k] for r in rs)
        rec["auc"] = _mean(r["auc"] for r in rs)
        rec["goals"] = _mean(r["goals"] for r in rs)
        rec["path_length"] = _mean(r["path_length"] for r in rs)
        rec["final_discovered"] = _mean(r["final_discovered"] for r in rs)
        rec["decision_seconds"] = _mean(r["decision_seconds"] for r in rs)
        out.append(rec)
    return out


def best_alpha(summary: list[dict]) -> tuple[float | None, dict]:
    """The α with the highest mean AUC over the statistics policies (type 'all'), and the means per α."""
    per: dict = {}
    for r in summary:
        if r["type"] == "all" and r["policy"] in ALPHA_POLICIES and np.isfinite(r["auc"]):
            per.setdefault(r["alpha"], []).append(r["auc"])
    means = {a: float(np.mean(v)) for a, v in per.items()}
    if not means:
        return None, means
    return max(means, key=lambda a: (means[a], -a)), means


def world_entries(world_paths, suite: str | None, count: int, size: float, seed: int) -> list[dict]:
    """World specs for `policy_tasks`: given folders/meshes, or a generated suite."""
    from mapqual.core.sim.world import ASSETS, DISTRIBUTIONS

    out: list[dict] = []
    for p in world_paths or []:
        p = Path(p)
        if not p.exists():
            raise StudyError(f"--world {p}: no such world folder or mesh")
        kind = _world_type(p)
        out.append({"name": p.name if p.is_dir() else p.stem, "type": kind, "path": str(p.resolve())})
    if suite:
        dists: tuple[str, ...]
        if suite == "thesis":
            dists, assets = DISTRIBUTIONS, [a for a in ASSETS if a != "mixed"]
        elif suite == "small":
            dists, assets = DISTRIBUTIONS[:1], [a for a in ASSETS if a != "mixed"]
        else:
            raise StudyError(
                f"--suite {suite!r}; expected 'thesis' (3 distributions x 4 assets) or 'small' "
                "(poisson-cluster x 4 assets)"
            )
        for d in dists:
            for a in assets:
                out.append(
                    {
                        "name": f"{a}_{d}_{count}",
                        "type": a,
                        "generate": {
                            "asset": a,
                            "count": int(count),
                            "size": float(size),
                            "distribution": d,
                            "seed": int(seed),
                        },
                    }
                )
    if not out:
        raise StudyError(
            "compare-policies needs worlds: --world FOLDER (repeatable) and/or --suite thesis|small"
        )
    names = [w["name"] for w in out]
    if len(set(names)) != len(names):
        raise StudyError(f"world names must be unique; got {names}")
    return out


def _world_type(path: Path) -> str:
    import json

    meta = path / "world.json"
    if meta.is_file():
        try:
            return str(json.loads(meta.read_text()).get("parameters", {}).get("asset", path.name))
        except ValueError:
            pass
    return path.name if path.is_dir() else path.stem
