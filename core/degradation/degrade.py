"""Controlled degradation of reference cuboids (thesis §4.2.2).

Start from ``C_rec = C_gt`` and edit one voxel per iteration. Each cuboid gets ONE random
permutation of its ``N = n³`` voxels (flat index ``i·n² + j·n + k``), shared by all the
models; at iteration ``i`` (1-based) the voxel ``perm[i-1]`` is edited by the model:

* ``occ``     p = 1
* ``free``    p = 0
* ``unknown`` p = 0.5
* ``random``  p ~ U(0, 1) (one draw per iteration, float32)
* ``shift``   the voxel swaps its value with one of its 26 neighbours, drawn uniformly
  among the 26 offsets ``(di, dj, dk) ∈ {-1, 0, 1}³ \\ {0}``. *Clamped at the border*
  means each coordinate of the neighbour is clipped to ``[0, n-1]``; when clipping lands
  on the voxel itself (e.g. a corner voxel and an offset pointing outwards on every axis
  it moves along) the swap is a no-op and the state repeats the previous one (the
  iteration still counts). Shift may move values of voxels edited earlier.
* ``flip``    p = 1 − p (of the current value)

State ``n`` is the cuboid after ``n`` edits, for ``n = 0 .. iterations``; the undegraded
state ``n = 0`` is always recorded (the reference code lost it). ``iterations ≤ N`` so no
voxel is picked twice; `iterations_for` turns ``--max-fraction`` into a count.

Randomness is keyed by the study seed (see `study_runner.task_seed`): the permutation by
``("perm", sample)``, the model draws by ``("model", sample, model name)``, so results do
not depend on which models are run, in which order, or on how many workers.

`degradation_task` is the study task: one (cuboid, model) pair, all states evaluated in
one batched call of `mapqual.core.quality.metrics.compute_metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from mapqual.core.base.errors import StudyError
from mapqual.core.runner import TaskSpec, task_seed

MODELS = ("occ", "free", "unknown", "random", "shift", "flip")
MODEL_LABELS = {
    "occ": "N_occ",
    "free": "N_free",
    "unknown": "N_unknown",
    "random": "N_random",
    "shift": "N_shift",
    "flip": "N_flip",
}
# the 26 neighbour offsets in lexicographic order of (di, dj, dk)
NEIGHBOUR_OFFSETS = np.array(
    [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)],
    dtype=np.int64,
)


def parse_models(text: str | list | tuple) -> tuple[str, ...]:
    """``"occ,free"`` or a list → validated tuple in the given order (no duplicates)."""
    items = [
        m.strip().lower() for m in (text.split(",") if isinstance(text, str) else text) if str(m).strip()
    ]
    bad = [m for m in items if m not in MODELS]
    if bad or not items:
        raise StudyError(
            f"--models {text!r}: unknown model(s) {bad}; expected a comma list of {','.join(MODELS)}"
        )
    if len(set(items)) != len(items):
        raise StudyError(f"--models {text!r}: a model is listed twice")
    return tuple(items)


def iterations_for(n_voxels: int, iterations: int | None = None, max_fraction: float | None = None) -> int:
    """Number of edits: ``iterations`` or ``floor(max_fraction·N)``; must be in [1, N]."""
    if (iterations is None) == (max_fraction is None):
        raise StudyError("give exactly one of --iterations and --max-fraction")
    if max_fraction is not None:
        f = float(max_fraction)
        if not (0.0 < f <= 1.0):
            raise StudyError(f"--max-fraction must be in (0, 1]; got {max_fraction!r}")
        iterations = max(1, int(math.floor(f * n_voxels + 1e-9)))
    assert iterations is not None  # exactly one of the two was given
    it = int(iterations)
    if it != iterations or not (1 <= it <= n_voxels):
        raise StudyError(
            f"--iterations must be an integer in [1, N={n_voxels}] (each voxel is edited at most once); got "
            f"{iterations!r}"
        )
    return it


def voxel_permutation(n_voxels: int, study_seed: int, sample: int) -> np.ndarray:
    """The permutation of one cuboid's voxels (shared by every model)."""
    rng = np.random.default_rng(task_seed(study_seed, "perm", int(sample)))
    return rng.permutation(n_voxels).astype(np.int64)


def model_rng(study_seed: int, sample: int, model: str) -> np.random.Generator:
    return np.random.default_rng(task_seed(study_seed, "model", int(sample), model))


def _check_cuboid(gt: np.ndarray) -> np.ndarray:
    gt = np.asarray(gt, dtype=np.float32)
    if gt.ndim != 3 or len(set(gt.shape)) != 1 or gt.shape[0] < 2:
        raise StudyError(f"a cuboid must be an (n, n, n) array with n >= 2; got shape {gt.shape}")
    if not np.all(np.isfinite(gt)) or gt.min() < 0 or gt.max() > 1:
        raise StudyError("cuboid values must be occupancy probabilities in [0, 1] (no NaN)")
    return gt


def degradation_states(
    gt: np.ndarray,
    model: str,
    perm: np.ndarray,
    iterations: int,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """All states ``(iterations+1, n, n, n)`` float32 of one cuboid under one model."""
    gt = _check_cuboid(gt)
    n = gt.shape[0]
    N = n**3
    if model not in MODELS:
        raise StudyError(f"unknown degradation model {model!r}; expected one of {MODELS}")
    perm = np.asarray(perm, dtype=np.int64)
    if perm.ndim != 1 or perm.shape[0] < iterations or iterations < 0 or iterations > N:
        raise StudyError(
            f"need a permutation of at least {iterations} of the {N} voxels; got shape {perm.shape}"
        )
    if np.any(perm < 0) or np.any(perm >= N) or np.unique(perm[:iterations]).size != iterations:
        raise StudyError("the voxel permutation has out-of-range or repeated indices")
    if model in ("random", "shift") and rng is None:
        raise StudyError(f"model {model!r} needs a random generator")
    idx = perm[:iterations]
    states = np.empty((iterations + 1, N), dtype=np.float32)
    cur = gt.reshape(-1).copy()
    states[0] = cur
    if model == "shift":
        assert rng is not None  # checked above
        choice = rng.integers(0, len(NEIGHBOUR_OFFSETS), size=iterations)
        ijk = np.stack(np.unravel_index(idx, (n, n, n)), axis=1)
        nb = np.clip(ijk + NEIGHBOUR_OFFSETS[choice], 0, n - 1)
        other = np.ravel_multi_index(nb.T, (n, n, n))
        for it in range(iterations):
            a, b = idx[it], other[it]
            cur[a], cur[b] = cur[b], cur[a]
            states[it + 1] = cur
        return states.reshape(iterations + 1, n, n, n)
    if model == "random":
        assert rng is not None  # checked above
        draws = rng.random(iterations).astype(np.float32)
    for it in range(iterations):
        v = idx[it]
        if model == "occ":
            cur[v] = 1.0
        elif model == "free":
            cur[v] = 0.0
        elif model == "unknown":
            cur[v] = 0.5
        elif model == "random":
            cur[v] = draws[it]
        else:  # flip
            cur[v] = np.float32(1.0) - cur[v]
        states[it + 1] = cur
    return states.reshape(iterations + 1, n, n, n)


# ------------------------------------------------------------------------ study tasks
def make_degradation_tasks(
    cuboids: np.ndarray,
    models: tuple[str, ...],
    *,
    iterations: int,
    seed: int,
    metric_options: Mapping,
    samples: np.ndarray | None = None,
) -> list[TaskSpec]:
    """One task per (cuboid, model); ``cuboids`` is (K, n, n, n) reference values."""
    cuboids = np.asarray(cuboids)
    if cuboids.ndim != 4:
        raise StudyError(f"cuboids must be (K, n, n, n); got shape {cuboids.shape}")
    ids = np.arange(len(cuboids)) if samples is None else np.asarray(samples, dtype=np.int64)
    tasks = []
    for s, gt in zip(ids, cuboids):
        gt8 = np.ascontiguousarray(gt, dtype=np.float32)
        for m in models:
            tasks.append(
                TaskSpec(
                    f"s{int(s):05d}-{m}",
                    {
                        "sample": int(s),
                        "model": m,
                        "gt": gt8,
                        "iterations": int(iterations),
                        "seed": int(seed),
                        "metric_options": dict(metric_options),
                    },
                )
            )
    return tasks


def degradation_task(spec: TaskSpec) -> dict:
    """Study task: every state of one (cuboid, model) and all its metrics, as a table."""
    p = spec.params
    gt = _check_cuboid(p["gt"])
    n = gt.shape[0]
    model = p["model"]
    sample = int(p["sample"])
    iterations = int(p["iterations"])
    perm = voxel_permutation(n**3, p["seed"], sample)
    rng = model_rng(p["seed"], sample, model) if model in ("random", "shift") else None
    states = degradation_states(gt, model, perm, iterations, rng)
    columns = evaluate_states(gt, states, p["metric_options"])
    table = {
        "sample": np.full(iterations + 1, sample, dtype=np.int32),
        "model": np.full(iterations + 1, model, dtype="U8"),
        "n": np.arange(iterations + 1, dtype=np.int32),
    }
    table.update(columns)
    return table


WD_NAMES = {"wd": ("occ", "free"), "wd_occ": ("occ",), "wd_free": ("free",)}
STUDY_METRICS = ("dkl", "wd_occ", "cov", "acc", "ahd", "kap")  # the default selection (the thesis' study)


def split_metrics(metrics) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``--metrics`` → (names for `compute_metrics`, Wasserstein kinds solved here).

    ``wd`` means both WD_occ and WD_free (as in `compute_metrics`); ``wd_occ`` / ``wd_free``
    select one (the thesis' study uses WD_occ only, which halves the dominant cost).
    """
    from mapqual.core.quality.registry import METRICS, check_metrics

    items = [
        m.strip() for m in (metrics.split(",") if isinstance(metrics, str) else metrics) if str(m).strip()
    ]
    kinds: list[str] = []
    rest: list[str] = []
    for m in items:
        if m in WD_NAMES:
            kinds += [k for k in WD_NAMES[m] if k not in kinds]
        else:
            rest.append(m)
    for m in rest:
        if m in METRICS and METRICS[m].cuboid_set == "empty":
            raise StudyError(
                f"--metrics: {m} is the U_empty metric; the degradation study samples U_occ cuboids only"
            )
    if not rest and not kinds:
        raise StudyError(f"--metrics {metrics!r}: no metric selected")
    try:
        rest_t = check_metrics(rest) if rest else ()
    except Exception as err:  # MetricsError: name the option
        raise StudyError(f"--metrics {metrics!r}: {err}") from err
    return tuple(rest_t), tuple(kinds)


def _changed_rows(flat: np.ndarray) -> np.ndarray:
    """Indices of the states that differ from the previous one (row 0 always)."""
    keep = np.ones(len(flat), dtype=bool)
    keep[1:] = np.any(flat[1:] != flat[:-1], axis=1)
    return np.flatnonzero(keep)


def evaluate_states(gt: np.ndarray, states: np.ndarray, options: Mapping) -> dict:
    """Metrics of every state against the cuboid's reference, batched.

    Consecutive identical states (``free`` on an empty voxel, a shift between two empty
    voxels, ...) are evaluated once. Wasserstein distances, on the distinct histograms
    only: the undegraded state is solved exactly as POT (cold start, plain iteration), the
    others as one warm-started chain (`sinkhorn_cuboids(chain=..., accelerate=True)`: each
    state starts from the previous state's scalings; one segment, so the values do not
    depend on the number of threads); a state on which the chain does not converge
    (exhausts the 1000 iterations, or is abandoned once its error, extrapolated, cannot
    reach the threshold in time) is solved again from a cold start with POT's plain
    iteration, so non-converged values are POT's too. All states count as observed.
    ``options["wd_solver"] == "converged"``: every distinct state solved cold by
    `sinkhorn_converged_cuboids` instead (to the tolerance, no 1000-iteration cap).
    """
    from mapqual.core.quality.metrics import compute_metrics
    from mapqual.core.quality.sinkhorn import (
        POT_MAX_ITER,
        SinkhornState,
        redo_unconverged_as_pot,
        sinkhorn_cuboids,
        transport_histograms,
    )

    k = states.shape[0]
    names, wd_kinds = split_metrics(options.get("metrics", STUDY_METRICS))
    flat = states.reshape(k, -1)
    out: dict[str, np.ndarray] = {}
    if names:
        rows = _changed_rows(flat)
        owner = np.cumsum(np.isin(np.arange(k), rows)) - 1
        sub = states[rows]
        gts = np.broadcast_to(gt, sub.shape)
        cols = compute_metrics(
            gts,
            sub,
            float(options["res"]),
            options.get("occ_thresholds", (0.8,)),
            options.get("reg_dists", (0.05,)),
            names,
            observed=True,
        )
        for name, col in cols.items():
            arr = np.asarray(col)[owner]
            out[name] = arr.astype(np.float32) if arr.dtype.kind == "f" else arr.astype(np.int32)
    for kind in wd_kinds:
        hist = transport_histograms(flat, kind)
        rows = _changed_rows(hist)
        owner = np.cumsum(np.isin(np.arange(k), rows)) - 1
        a = hist[rows]
        b = np.ascontiguousarray(np.broadcast_to(transport_histograms(gt[None], kind), a.shape))
        reg = float(options.get("wd_reg", 1.0))
        if options.get("wd_solver", "pot") == "converged":
            from mapqual.core.quality.sinkhorn_converged import sinkhorn_converged_cuboids

            out[f"wd_{kind}"] = sinkhorn_converged_cuboids(a, b, reg=reg)[0][owner].astype(np.float32)
            continue
        # the undegraded state exactly as POT (cold start, plain steps) ...
        val = np.empty(len(rows))
        val[:1], first = sinkhorn_cuboids(a[:1], b[:1], reg=reg, max_iter=POT_MAX_ITER)
        if len(rows) > 1:
            # ... then the chain, each state warm-started from the previous one
            m = len(rows) - 1
            warm = SinkhornState(np.repeat(first.u, m, 0), np.repeat(first.v, m, 0), np.zeros(m, np.int64))
            val[1:], state = sinkhorn_cuboids(
                a[1:],
                b[1:],
                reg=reg,
                max_iter=POT_MAX_ITER,
                warm=warm,
                accelerate=True,
                chain=m,
                give_up=True,
            )
            # where the accelerated chain did not converge (ran out of iterations, or gave up
            # on a state stagnating above the stop threshold) its iterate is not POT's:
            # solve those states again as POT does
            redo_unconverged_as_pot(a[1:], b[1:], val[1:], state, reg)
        out[f"wd_{kind}"] = val[owner].astype(np.float32)
    return out
