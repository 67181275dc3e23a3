"""The engine shared by every study: many independent, deterministic tasks, resumable.

A study is a list of `TaskSpec` (an id and JSON-like parameters, numpy arrays allowed)
and one task function ``fn(spec) -> table`` where a table is a dict of equal-length 1D
numpy columns (or a `TaskOutput` with a table and a small JSON ``meta``). `run_tasks`:

* runs the tasks on Dask (`dask.distributed`): by default a `LocalCluster` with one
  single-threaded worker process per core; ``scheduler="tcp://HOST:PORT"`` submits to an
  existing cluster (its workers must have mapqual installed); a `distributed.Client`
  may be passed too; ``serial=True`` runs in this process without Dask (tests, debugging);
* hands each result, as soon as it arrives, to the study's `TaskStore` (the client
  saves, so remote workers need no shared file system);
* sends what the tasks read besides their specs (``inputs``: loaded worlds, models) once
  to every worker (``client.scatter(..., broadcast=True)``) and passes it to the task
  function, so no task reads a path that may exist on the client only;
* checks that every worker runs this client's mapqual (`check_worker_versions`; workers
  joining later too) and refuses other versions with one `StudyError`; reports a worker
  that leaves or is lost (its running tasks are re-run elsewhere: Dask does that) through
  ``on_warning`` instead of leaving the progress bar frozen;
* records the study in the store's manifest (parameters + a digest of every task spec)
  and refuses, with a `StudyError`, to resume a store that holds a different study;
  nothing is written (but the store's lock) before that check and before the scheduler
  is connected, and a new study that fails before its first task is saved is removed
  again (`TaskStore.undo`), so a corrected rerun into the same place starts afresh.
  Callers should still check their parameters before calling `run_tasks` (see
  `degradation.study.check_degradation_tasks`, `nbv.study.check_policy_tasks`): a bad
  parameter is then one plain error line;
* on a rerun skips every task the store holds for this study: finished work is never
  recomputed nor lost, whichever way the previous run ended (exception, Ctrl-C, killed
  worker or client); a held result recording another study's digest or another task id
  (copied from another study) is recomputed, replaced and counted (`StudyResults.replaced`);
* holds the store for the whole run (`TaskStore.check` to `TaskStore.finish`: the study
  folder's lock), so two runs into one store cannot mix their studies.

The local cluster listens on 127.0.0.1 only (scheduler, workers, nannies) and runs no
dashboard unless ``dashboard`` asks for one (then on 127.0.0.1 too, its address reported).

The store is an argument, so this module reads and writes no file itself: the commands
pass the study folder of the formats layer, ``StudyFolder(out)`` (``OUT/study.json`` and
one ``OUT/tasks/<id>.npz`` per task, written atomically).

Determinism: a task must depend only on its spec. Draw randomness from seeds derived with
`task_seed(study_seed, *key)` (a `numpy.random.SeedSequence` keyed by the study seed and
the task's own key, not by its position or its worker), so results are identical whatever
the number of workers, the completion order or the resume history. (Numba compiles for
the CPU it runs on: on a cluster mixing CPU types, fastmath kernels may differ in the last
bits between machines.)
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import os
import re
import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from mapqual.core.base.errors import MapqualError, StudyError
from mapqual.core.base.jsonsafe import json_safe
from mapqual.core.base.provenance import provenance

MANIFEST_FORMAT = "mapqual-study"
MANIFEST_VERSION = 1
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,150}$")

Table = dict  # dict[str, np.ndarray], equal-length 1D columns
ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class TaskSpec:
    """One unit of work: a file-name-safe id and the parameters the task function reads."""

    task_id: str
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class TaskOutput:
    """What a task function may return: a table plus JSON-serialisable metadata."""

    table: Table
    meta: dict = field(default_factory=dict)


@dataclass
class StudyResults:
    """Results of `run_tasks`, in task order."""

    tables: dict[str, Table]
    meta: dict[str, dict]
    computed: list[str]  # ids computed in this run
    reused: list[str]  # ids found on disk
    manifest: dict
    seconds: float = 0.0
    replaced: list[str] = field(default_factory=list)  # ids whose held result was another study's

    def concat(self, ids: Sequence[str] | None = None) -> Table:
        return concat_tables(self.tables[i] for i in (ids or list(self.tables)))


# ---------------------------------------------------------------------------- seeds
def _key_word(part) -> tuple[int, ...]:
    if isinstance(part, (bool, np.bool_)):
        part = int(part)
    if isinstance(part, (int, np.integer)):
        if part < 0:
            raise StudyError(f"seed key parts must be non-negative integers or strings; got {part!r}")
        return (int(part) & 0xFFFFFFFF, int(part) >> 32)
    if isinstance(part, str):
        h = hashlib.blake2b(part.encode(), digest_size=8).digest()
        return (int.from_bytes(h[:4], "little"), int.from_bytes(h[4:], "little"))
    raise StudyError(f"seed key parts must be non-negative integers or strings; got {part!r}")


def task_seed(study_seed: int, *key) -> np.random.SeedSequence:
    """A `SeedSequence` determined by the study seed and a key (ints and strings only)."""
    if isinstance(study_seed, bool) or not isinstance(study_seed, (int, np.integer)) or study_seed < 0:
        raise StudyError(f"study seed must be a non-negative integer; got {study_seed!r}")
    words: list[int] = []
    for part in key:
        words.extend(_key_word(part))
    return np.random.SeedSequence(int(study_seed), spawn_key=tuple(words))


# --------------------------------------------------------------------------- digests
def _feed(h, value) -> None:
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f"nd:{a.dtype.str}:{a.shape}:".encode())
        h.update(a.tobytes())
    elif isinstance(value, Mapping):
        h.update(b"{")
        for k in sorted(value, key=str):
            h.update(f"{k!s}=".encode())
            _feed(h, value[k])
            h.update(b";")
        h.update(b"}")
    elif isinstance(value, (list, tuple)):
        h.update(b"[")
        for v in value:
            _feed(h, v)
            h.update(b",")
        h.update(b"]")
    elif isinstance(value, np.generic):
        _feed(h, value.item())
    else:
        h.update(json.dumps(value, sort_keys=True, default=str).encode())


def tasks_digest(tasks: Sequence[TaskSpec]) -> str:
    """SHA-256 over every task id and its parameters (arrays by dtype, shape and bytes)."""
    h = hashlib.sha256()
    for t in tasks:
        h.update(t.task_id.encode() + b"\0")
        _feed(h, t.params)
        h.update(b"\n")
    return h.hexdigest()


def _normalised(parameters: Mapping) -> dict:
    """The parameters as a manifest file stores them (`json_safe`: NaN/inf as null), so that
    a resume compares like with like."""
    return json.loads(json.dumps(json_safe(dict(parameters)), sort_keys=True))


# ------------------------------------------------------------------------------ storage
class TaskStore(Protocol):
    """Where a study keeps its manifest and its task results (`run_tasks` writes nothing
    itself). The study folder of the formats layer, ``StudyFolder(out)``, is the one the
    commands use; any object with these members will do (a database, memory in tests).

    A run calls `check` first, then `read_manifest` and `saved`; once the scheduler is
    connected, `start` (with the manifest to record if the study is new), `save` for every
    result as it arrives, `load` to read the results back, and `undo` if a new study fails
    before its first result is saved; `finish` ends every run that called `check`, however
    it ended (a store that locks itself against a second run releases the lock there)."""

    name: str  # how messages name the store (a folder's path)

    def check(self) -> None:
        """Refuse (`StudyError`) a place that cannot hold a study; writes nothing. A run
        begins here: `undo` restores the store as it is now."""
        ...

    def read_manifest(self) -> dict | None:
        """The manifest recorded by `start` (None if there is none); a `StudyError` if it is
        unreadable or not a study manifest (its ``format``). Writes nothing."""
        ...

    def saved(self, task_ids: Iterable[str], digest: str) -> dict[str, bool]:
        """For every id among ``task_ids`` whose result the store holds: True if that result
        is this study's (it was saved with ``digest`` under that id), False if it is another
        study's (it is then recomputed and replaced)."""
        ...

    def start(self, manifest: dict | None) -> None:
        """Get ready to save results; record ``manifest`` first if given (a new study)."""
        ...

    def save(self, task_id: str, output: TaskOutput, digest: str) -> None:
        """Keep one result, atomically (all of it or nothing), with the study digest."""
        ...

    def load(self, task_id: str) -> TaskOutput:
        """One saved result; a `StudyError` if it is missing or damaged."""
        ...

    def undo(self) -> None:
        """Remove what this run added since `check`; keeps every saved result."""
        ...

    def finish(self) -> None:
        """The run that began with `check` ended (after `undo`, if any)."""
        ...


def _as_output(task_id: str, result) -> TaskOutput:
    if isinstance(result, TaskOutput):
        out = result
    elif isinstance(result, Mapping):
        out = TaskOutput(dict(result))
    else:
        raise StudyError(
            f"task {task_id}: the task function returned {type(result).__name__}; expected a dict of columns "
            "or TaskOutput"
        )
    lengths = set()
    for name, col in out.table.items():
        arr = np.asarray(col)
        if arr.ndim != 1:
            raise StudyError(f"task {task_id}: column {name!r} has shape {arr.shape}; expected 1D")
        if arr.dtype == object:
            raise StudyError(
                f"task {task_id}: column {name!r} has dtype object; use numbers or fixed-width strings"
            )
        lengths.add(arr.shape[0])
    if len(lengths) > 1:
        raise StudyError(f"task {task_id}: columns have different lengths {sorted(lengths)}")
    return out


def concat_tables(tables: Iterable[Table]) -> Table:
    """Concatenate tables column-wise (all must have the same columns)."""
    tables = list(tables)
    if not tables:
        return {}
    names = list(tables[0])
    for t in tables[1:]:
        if list(t) != names:
            raise StudyError(f"task tables have different columns: {names} vs {list(t)}")
    return {k: np.concatenate([np.asarray(t[k]) for t in tables]) for k in names}


# ---------------------------------------------------------------------------- manifest
def _check_manifest(store: TaskStore, old: dict | None, parameters: dict, digest: str) -> dict | None:
    """``old`` (the store's manifest, None if it has none) if it records this study; a
    `StudyError` if it records another."""
    if old is None:
        return None
    old_par = old.get("parameters", {})
    if old_par != parameters:
        keys = sorted(set(old_par) | set(parameters))
        diff = [
            f"{k}: {old_par.get(k)!r} != {parameters.get(k)!r}"
            for k in keys
            if old_par.get(k) != parameters.get(k)
        ]
        raise StudyError(
            f"{store.name}: holds a study run with different parameters ({'; '.join(diff[:5])}); "
            "use another output folder or delete this one"
        )
    if old.get("tasks_digest") != digest:
        raise StudyError(
            f"{store.name}: holds a study with the same parameters but different tasks "
            f"(digest {str(old.get('tasks_digest'))[:12]} != {digest[:12]}; inputs changed?); "
            "use another output folder or delete this one"
        )
    return old


def _as_store(store) -> TaskStore:
    if isinstance(store, (str, os.PathLike)):
        raise TypeError(f"expected a TaskStore (the study folder: StudyFolder({str(store)!r})), not a path")
    return store


def unsaved_tasks(
    tasks: Sequence[TaskSpec], store: TaskStore, parameters: Mapping | None = None
) -> list[TaskSpec]:
    """The tasks of ``tasks`` that `run_tasks` would still compute in ``store``: all of
    them for a new store, those it holds no result of when it holds this study; a
    `StudyError` (as `run_tasks` gives) when it holds another. Writes nothing. Callers
    check only these before a resume, so a finished part is not re-checked (its inputs,
    such as a world, need not even be readable any more)."""
    tasks = list(tasks)
    store = _as_store(store)
    digest = tasks_digest(tasks)
    store.check()
    try:
        old = _check_manifest(store, store.read_manifest(), _normalised(parameters or {}), digest)
        if old is None:
            return tasks
        held = store.saved((t.task_id for t in tasks), digest)
    finally:
        store.finish()
    return [t for t in tasks if not held.get(t.task_id, False)]


def _new_manifest(parameters: dict, digest: str, n_tasks: int) -> dict:
    return {
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_VERSION,
        "parameters": parameters,
        "tasks_digest": digest,
        "n_tasks": n_tasks,
        "provenance": provenance(parameters),
    }


# ------------------------------------------------------------------------------ runner
def _saved_note(n_done: int, n_total: int, discarded: bool) -> str:
    if discarded and n_done == 0:
        return "no task was saved; the study folder was not kept"
    return f"{n_done}/{n_total} tasks are saved; rerun to resume"


def _task_failed(
    where: str, task_id: str, err: BaseException, n_done: int, n_total: int, discarded: bool = False
):
    if isinstance(err, MapqualError):
        raise StudyError(
            f"{where}: task {task_id} failed: {err} ({_saved_note(n_done, n_total, discarded)})"
        ) from err
    raise err


def run_tasks(
    tasks: Sequence[TaskSpec],
    fn: Callable[[TaskSpec], Table | TaskOutput],
    store: TaskStore,
    *,
    parameters: Mapping | None = None,
    scheduler=None,
    workers: int | None = None,
    serial: bool = False,
    progress: ProgressFn | None = None,
    load: bool = True,
    dashboard: Callable[[str], None] | None = None,
    inputs: Any = None,
    on_warning: Callable[[str], None] | None = None,
) -> StudyResults:
    """Run (or resume) a study; see the module docstring. Returns the results in task order.

    ``scheduler``: None (a new LocalCluster of ``workers`` processes, default the number of
    cores), a ``"tcp://HOST:PORT"`` address, or a `distributed.Client`. ``progress(done,
    total)`` is called once at the start (tasks already on disk) and after every task.
    ``load=False`` skips reading the tables back (``tables``/``meta`` stay empty).
    ``dashboard``: None (the local cluster runs no dashboard), or a function called with
    one line saying where the Dask dashboard is (the local cluster's, on 127.0.0.1; with
    ``scheduler``, that cluster's own, if it runs one).
    ``fn`` must be picklable (a module-level function, or a `functools.partial` of one) for
    Dask; it gets the spec only, so whatever it reads from files travels in the spec or in
    ``inputs``: any picklable object (not part of the digest), then passed as
    ``fn(spec, inputs=inputs)`` — serially as it is, on Dask sent once to every worker
    (`client.scatter` with ``broadcast=True``), so the workers need none of the client's
    files. ``on_warning`` (default: ignored) is told, one line each, of a worker that left
    or was lost (its tasks are re-run) and of workers whose libraries other than mapqual
    differ from the client's (results may then differ in the last bits).

    ``store`` (a `TaskStore`, e.g. ``StudyFolder(out)``) holds the manifest and the results.
    Nothing is written before its manifest is known to match and the scheduler is
    connected (or the local cluster started), but an existing folder's lock file. A new
    study whose run fails before any task is saved leaves nothing behind (`TaskStore.undo`:
    for a folder, the folder, or the ``study.json`` and ``tasks/`` it added to one that
    existed), so a rerun with corrected parameters into the same place is not refused.
    """
    t0 = time.perf_counter()
    store = _as_store(store)
    tasks = list(tasks)
    ids = [t.task_id for t in tasks]
    for t in tasks:
        if not isinstance(t, TaskSpec) or not isinstance(t.task_id, str) or not _ID_RE.match(t.task_id):
            raise StudyError(
                f"bad task id {getattr(t, 'task_id', t)!r}; expected letters, digits, '.', '_', '-'"
            )
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})[:5]
        raise StudyError(f"duplicate task ids {dup}")
    if workers is not None and (int(workers) != workers or workers < 1):
        raise StudyError(f"--workers must be a positive integer; got {workers!r}")
    if not tasks:
        raise StudyError("the study has no task (an empty list of policies, noise levels, samples...?)")
    store.check()  # from here on the store is this run's (a folder: locked) until `finish`
    try:
        return _run_checked(
            tasks,
            fn,
            store,
            parameters,
            scheduler,
            workers,
            serial,
            progress,
            load,
            dashboard,
            t0,
            inputs,
            on_warning or (lambda line: None),
        )
    finally:
        store.finish()


def _run_checked(
    tasks: list[TaskSpec],
    fn,
    store: TaskStore,
    parameters,
    scheduler,
    workers,
    serial: bool,
    progress: ProgressFn | None,
    load: bool,
    dashboard: Callable[[str], None] | None,
    t0: float,
    inputs: Any = None,
    warn: Callable[[str], None] = lambda line: None,
) -> StudyResults:
    where = store.name
    ids = [t.task_id for t in tasks]
    digest = tasks_digest(tasks)
    params = _normalised(parameters or {})
    manifest = _check_manifest(store, store.read_manifest(), params, digest)  # a foreign study: refused
    held = store.saved(ids, digest)
    done = {i for i, ours in held.items() if ours}
    replaced = [i for i in ids if i in held and not held[i]]  # another study's files: recomputed
    todo = [t for t in tasks if t.task_id not in done]
    reused = [i for i in ids if i in done]
    n_total = len(tasks)
    n_done = len(done)
    fresh = manifest is None and not reused  # a new study: undone if it fails before its first task
    computed: list[str] = []

    def finished(task_id: str, result) -> None:
        nonlocal n_done
        store.save(task_id, _as_output(task_id, result), digest)
        computed.append(task_id)
        n_done += 1
        if progress:
            progress(n_done, n_total)

    def failed(task_id: str, err: BaseException):
        _task_failed(where, task_id, err, n_done, n_total, discarded=fresh and not computed)

    try:
        with contextlib.ExitStack() as stack:
            client = _open_client(scheduler, workers, stack, dashboard, warn) if todo and not serial else None
            if manifest is None:  # a new study: its manifest is recorded now
                manifest = _new_manifest(params, digest, n_total)
                store.start(manifest)
            else:
                store.start(None)
            if progress:
                progress(n_done, n_total)
            if todo:
                if serial:
                    for t in todo:
                        try:
                            result = fn(t) if inputs is None else fn(t, inputs=inputs)
                        except Exception as err:
                            failed(t.task_id, err)
                        finished(t.task_id, result)
                else:
                    _run_dask(
                        todo,
                        fn,
                        where,
                        digest,
                        client,
                        finished,
                        failed,
                        lambda: n_done,
                        n_total,
                        discarded=lambda: fresh and not computed,
                        inputs=inputs,
                        warn=warn,
                    )
    except BaseException:
        if fresh and not computed:
            store.undo()
        raise

    tables: dict[str, Table] = {}
    meta: dict[str, dict] = {}
    if load:
        for i in ids:
            o = store.load(i)
            tables[i], meta[i] = o.table, o.meta
    assert manifest is not None  # read or recorded above
    return StudyResults(tables, meta, computed, reused, manifest, time.perf_counter() - t0, replaced)


LOCAL_HOST = "127.0.0.1"  # the local cluster listens here only: nobody else on the network reaches it


def _open_client(
    scheduler,
    workers,
    stack: contextlib.ExitStack,
    dashboard: Callable[[str], None] | None = None,
    warn: Callable[[str], None] = lambda line: None,
):
    """The Dask client the tasks go to, its workers checked (`check_worker_versions`); what
    this opens is closed when ``stack`` exits."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as err:  # pragma: no cover - dask[distributed] is a dependency
        raise StudyError(f"dask.distributed is not available ({err}); use serial mode") from err

    if scheduler is None:
        if dashboard is not None and importlib.util.find_spec("bokeh") is None:
            raise StudyError("--dashboard needs the bokeh package (pip install bokeh); or drop --dashboard")
        import dask

        n = int(workers or os.cpu_count() or 1)
        # one single-threaded process per core: numba kernels inside tasks stay on one
        # thread too (dask already sets OMP/MKL/OPENBLAS threads to 1). Scheduler, nannies
        # and workers listen on 127.0.0.1. The scheduler always runs an HTTP server: with
        # the dashboard (which shows tasks, logs and call stacks to whoever reaches it)
        # only if asked, else with its health check only, on 127.0.0.1 either way
        http = ["distributed.http.health"]
        routes = {} if dashboard is not None else {"distributed.scheduler.http.routes": http}
        with dask.config.set(routes):  # read when the scheduler starts, in this process
            cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                host=LOCAL_HOST,
                dashboard_address=f"{LOCAL_HOST}:0",
                worker_dashboard_address=None,
                scheduler_kwargs={"dashboard": dashboard is not None},
                silence_logs=40,
                env={"NUMBA_NUM_THREADS": "1", "PYTHONWARNINGS": _worker_warnings()},
            )
        stack.callback(cluster.close)
        client = Client(cluster)
        stack.callback(client.close)  # closed before the cluster
        if dashboard is not None:
            dashboard(f"Dask dashboard: {client.dashboard_link} (this machine only)")
        check_worker_versions(client, warn=warn)
        return client
    if isinstance(scheduler, str):
        if not re.match(r"^(tcp|tls|inproc|ucx|ws|wss)://", scheduler):
            raise StudyError(f"--scheduler {scheduler!r}; expected an address like tcp://HOST:PORT")
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as err:
            raise StudyError(f"--scheduler {scheduler}: cannot connect ({err})") from err
        stack.callback(client.close)  # only the runner's own client; the cluster stays up
    else:
        client = scheduler
    if dashboard is not None:
        assert client.scheduler is not None  # a connected client has its scheduler's address
        services = client.scheduler_info().get("services", {})
        dashboard(
            f"Dask dashboard: {client.dashboard_link}"
            if "dashboard" in services
            else f"Dask dashboard: none (the scheduler {client.scheduler.address} runs none)"
        )
    check_worker_versions(client, warn=warn)
    return client


# ------------------------------------------------------------------- the cluster's workers
VERSION_LIBS = ("python", "numpy", "numba", "scipy", "pot", "scikit-learn", "open3d")  # they shape results


def _worker_warnings() -> str:
    """PYTHONWARNINGS for local workers: the user's, plus silence for numba's TBB probe.

    numba probes TBB when open3d has loaded an older libtbb and falls back to OpenMP by itself
    (the CLI filters the same warning in its own process); unfiltered, every worker prints it.
    """
    own = "ignore:The TBB threading layer requires TBB version"
    user = os.environ.get("PYTHONWARNINGS", "")
    return f"{user},{own}" if user else own


def _worker_versions() -> dict[str, str]:
    """Run on a worker (`check_worker_versions`): the mapqual and library versions it runs."""
    from mapqual.core.base.provenance import library_versions

    return library_versions()


def _worker_name(addr: str, info: Mapping | None = None) -> str:
    name = (info or {}).get("name")
    return f"{addr} ({name})" if name is not None and str(name) != addr else addr


def check_worker_versions(client, workers: Sequence[str] | None = None, warn=lambda line: None) -> None:
    """Refuse (`StudyError`, one line) a cluster with a worker that cannot import mapqual or
    runs another mapqual version than this client: its results could differ, and a study
    folder records one version. ``workers``: these addresses only (a worker that joined);
    default all. Other libraries that shape results (`VERSION_LIBS`) differing from the
    client's are one ``warn`` line (results may differ in the last bits)."""
    from mapqual.core.base.provenance import library_versions

    mine = library_versions()
    try:
        got = client.run(_worker_versions, workers=list(workers) if workers else None, on_error="return")
    except Exception as err:  # the scheduler went away, a worker left meanwhile...
        if workers:  # workers that joined and left again: the next poll reports them
            return
        raise StudyError(f"cannot ask the Dask workers for their mapqual version ({err})") from err
    fix = f"install mapqual {mine['mapqual']} (the client's) on every worker, or use workers that run it"
    others = []
    for addr, v in sorted(got.items()):
        if isinstance(v, (OSError, TimeoutError)):  # the worker went away meanwhile (CommClosedError)
            continue
        if isinstance(v, BaseException) or not isinstance(v, Mapping):
            raise StudyError(f"Dask worker {addr} cannot run mapqual tasks ({type(v).__name__}: {v}); {fix}")
        if v.get("mapqual") != mine["mapqual"]:
            raise StudyError(
                f"Dask worker {addr} runs mapqual {v.get('mapqual')}, this client {mine['mapqual']}: {fix}"
            )
        diff = [f"{k} {v.get(k)} (here {mine.get(k)})" for k in VERSION_LIBS if v.get(k) != mine.get(k)]
        if diff:
            others.append(f"{addr}: {', '.join(diff)}")
    if others:
        warn(
            f"Dask workers run other library versions than this client ({'; '.join(others[:3])}"
            f"{'; ...' if len(others) > 3 else ''}); results may differ in the last bits"
        )


class _WorkerWatch:
    """Follows the cluster's workers during a run, polling the scheduler every `WATCH_SECONDS`
    (`Client.processing`, which names every worker): a worker that is gone is one warning
    line (Dask re-runs its tasks elsewhere), a worker that joined (a restarted one too) is
    version-checked (`check_worker_versions`). (Polling, not the scheduler's event topic
    ``all``: its ``replicate`` events, which a broadcast scatter makes, cannot be sent to a
    client in distributed 2026.11.)"""

    def __init__(self, client, warn) -> None:
        self.client, self.warn = client, warn
        self.names = self._names()
        self.workers = self._workers()
        self.last = time.monotonic()

    def _names(self) -> dict:
        try:
            info = self.client.scheduler_info(n_workers=-1).get("workers", {})
        except TypeError:  # pragma: no cover - older distributed: every worker by default
            info = self.client.scheduler_info().get("workers", {})
        return {a: w.get("name") for a, w in info.items()}

    def _workers(self) -> set[str]:
        return {str(a) for a in self.client.processing()}

    def poll(self, force: bool = False) -> None:
        """Compare the workers with the last poll's (at most every `WATCH_SECONDS`, unless ``force``)."""
        if not force and time.monotonic() - self.last < WATCH_SECONDS:
            return
        self.last = time.monotonic()
        try:
            now = self._workers()
        except Exception:  # the scheduler is away for a moment: the next poll sees it
            return
        for addr in sorted(self.workers - now):
            line = f"Dask worker {_worker_name(addr, {'name': self.names.get(addr)})} lost; " + (
                "its tasks are re-run on the other workers"
                if now
                else "no worker is left: the study waits for one (Ctrl-C stops it; saved tasks are kept)"
            )
            self.warn(line)
        joined = sorted(now - self.workers)
        if joined:
            check_worker_versions(self.client, joined, self.warn)
            with contextlib.suppress(Exception):
                self.names.update(self._names())
        self.workers = now


WATCH_SECONDS = 1.0  # how often a run looks at the cluster's workers
WAIT_SECONDS = 0.05  # the result loop's sleep while no task finishes (worker events are read then)


def _run_dask(
    todo,
    fn,
    where,
    digest,
    client,
    finished,
    failed,
    n_done,
    n_total,
    discarded=lambda: False,
    inputs=None,
    warn=lambda line: None,
) -> None:
    from distributed import as_completed

    futures = []
    # keys unique per run: a scheduler remembers erred/cancelled keys of earlier runs
    run = uuid.uuid4().hex[:8]
    prefix = f"mapqual-{digest[:8]}-{run}-"
    watch = _WorkerWatch(client, warn)
    try:
        extra: dict[str, Any] = {}
        if inputs is not None:  # once to every worker, not once per task nor read from a path there
            if not watch.workers:  # a scatter needs a worker; tasks would wait for one too
                warn("the Dask scheduler has no worker yet: the study waits for one (Ctrl-C stops it)")
                client.wait_for_workers(1)
                watch.poll(force=True)  # the new workers' versions are checked first
            [extra["inputs"]] = client.scatter([inputs], broadcast=True, hash=False)
        keys = [prefix + t.task_id for t in todo]
        futures = client.map(fn, todo, key=keys, pure=False, **extra)
        by_key = {f.key: t.task_id for f, t in zip(futures, todo)}
        done = as_completed(futures, loop=client.loop, with_results=True, raise_errors=False)
        while not done.is_empty():
            batch = done.next_batch(block=False)
            # before results are saved: a worker that joined is checked before its first result
            watch.poll(force=bool(batch))
            if not batch:
                time.sleep(WAIT_SECONDS)
                continue
            for fut, result in batch:
                task_id = by_key[fut.key]
                if fut.status != "finished":
                    err = (
                        fut.exception()
                        if fut.status == "error"
                        else StudyError(f"task {task_id} {fut.status}")
                    )
                    client.cancel(futures)
                    if type(err).__name__ == "KilledWorker":
                        raise StudyError(
                            f"{where}: task {task_id} killed its worker repeatedly ({err}); "
                            f"{_saved_note(n_done(), n_total, discarded())}"
                        ) from err
                    failed(task_id, err)
                finished(task_id, result)
                fut.release()
        watch.poll(force=True)  # a worker lost while the last tasks ran: still reported
    except BaseException:
        if futures:
            try:
                client.cancel(futures)
            except Exception:
                pass
        raise
