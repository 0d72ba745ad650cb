"""The one execution layer of actintrack: many independent tasks on Dask, results never lost.

Sweeps (one simulation per task) and campaigns (one movie per task) both go
through :func:`run_tasks`. A task is a :class:`Task`: a stable ``name`` (where
its result lives), the ``params`` that define it (JSON-able) and a ``key``, the
fingerprint of those inputs (by default a hash of ``params``). The work itself
is a function ``func(context) -> dict`` that receives a :class:`TaskContext`
(the task, an empty working folder to write files into, a seed, the attempt
number) and returns a small JSON-able summary.

Where tasks run, retries, resuming and the on-disk layout: docs/execution.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import hashlib
import json
import os
import re
import shutil
import socket
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from actintrack.deprecation import deprecated_method
from actintrack.errors import ActintrackError, NumericalError

if TYPE_CHECKING:  # numpy and pandas are imported where used: `actintrack --help` stays fast
    import numpy as np

__all__ = [
    "Task",
    "TaskContext",
    "TaskOutcome",
    "RunReport",
    "run_tasks",
    "task_key",
    "task_seed_sequence",
    "task_seed",
    "safe_name",
    "open_client",
    "load_cluster_config",
    "read_result",
    "read_error",
    "iter_results",
    "RESULT_FILE",
    "ERRORS_DIR",
    "STAGING_DIR",
    "LOCK_FILE",
    "CLUSTER_KINDS",
]

#: Name of the record written last into every finished task's folder.
RESULT_FILE = "result.json"
#: Folder (inside ``out_dir``) with one ``<name>.json`` per failed task.
ERRORS_DIR = "errors"
#: Folder (inside ``out_dir``) where tasks write before their folder is renamed into place.
STAGING_DIR = ".staging"
#: Lock file that keeps two runs from writing into the same folder at once.
LOCK_FILE = ".actintrack.lock"
#: Batch systems that ``cluster=`` accepts, with their dask-jobqueue classes.
CLUSTER_KINDS = {"slurm": "SLURMCluster", "pbs": "PBSCluster"}

_TOKEN_FILE = ".task-token"
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._=+-]{0,199}$")
_INSTALL_HINT = "pip install 'actintrack[cluster]' (or: pip install dask-jobqueue)"


# --------------------------------------------------------------------------- tasks and seeds

def to_jsonable(value):
    """:func:`actintrack.tables.to_jsonable`, imported on first use (it brings pandas)."""
    from actintrack.tables import to_jsonable as convert

    return convert(value)


def _canonical_json(value) -> str:
    # sort_keys and fixed separators: the same inputs always give the same text;
    # floats are written with repr, which round-trips exactly.
    return json.dumps(to_jsonable(value), sort_keys=True, separators=(",", ":"), allow_nan=False)


def task_key(params: Mapping) -> str:
    """Fingerprint of a task's inputs: the first 16 hex digits of the SHA-256 of their canonical JSON.

    Two parameter sets that differ in any value (types included: ``1`` and
    ``1.0`` are different JSON) get different keys; dictionary order does not matter.
    """
    return hashlib.sha256(_canonical_json(params).encode("utf-8")).hexdigest()[:16]


def safe_name(text: str) -> str:
    """A file-system-safe task name made from ``text`` (other characters become ``_``)."""
    name = re.sub(r"[^A-Za-z0-9._=+-]", "_", str(text)).lstrip(".-") or "task"
    return name[:200]


def _spawn_key(seed_key) -> tuple[int, ...]:
    import numpy as np

    if isinstance(seed_key, (bool, np.bool_)):
        raise TypeError("a seed key must be an integer or a string, not a bool")
    if isinstance(seed_key, (int, np.integer)):
        if seed_key < 0:
            raise ValueError(f"an integer seed key must be >= 0, got {seed_key}")
        return (int(seed_key),)
    if isinstance(seed_key, str):
        # 128 bits of the identity's hash as four 32-bit words: collisions are negligible
        digest = hashlib.sha256(seed_key.encode("utf-8")).digest()[:16]
        return tuple(int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4))
    raise TypeError(f"a seed key must be an integer or a string, got {type(seed_key).__name__}")


def task_seed_sequence(base_seed: int, seed_key: int | str) -> np.random.SeedSequence:
    """The ``SeedSequence`` child of ``base_seed`` for one task.

    Parameters
    ----------
    base_seed : int
        The seed of the whole sweep or campaign (``--seed``), >= 0.
    seed_key : int or str
        The task's identity: its index in a fixed enumeration (then the child is
        ``SeedSequence(base_seed).spawn(n)[seed_key]``), or a string such as the
        task's name, hashed into a 4-word spawn key (then adding or removing
        other tasks changes nothing).
    """
    if isinstance(base_seed, bool) or int(base_seed) != base_seed or base_seed < 0:
        raise ActintrackError(f"seed {base_seed!r}: must be a non-negative whole number")
    import numpy as np

    return np.random.SeedSequence(int(base_seed), spawn_key=_spawn_key(seed_key))


def task_seed(base_seed: int, seed_key: int | str) -> int:
    """A non-negative 63-bit integer seed drawn from :func:`task_seed_sequence`.

    For APIs that take an integer seed (``SimulationParams.seed``).
    """
    import numpy as np

    state = task_seed_sequence(base_seed, seed_key).generate_state(1, np.uint64)[0]
    return int(state) & ((1 << 63) - 1)


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """One unit of work.

    Parameters
    ----------
    name : str
        Stable, unique, file-system-safe identity (letters, digits and ``._=+-``;
        see :func:`safe_name`): the result lives in ``<results_dir>/<name>``.
    params : mapping
        JSON-able description of the inputs, recorded in ``result.json``.
    key : str, optional
        Fingerprint of the inputs; a finished result is reused only when its
        recorded key equals this one. Default: :func:`task_key` of ``params``.
    seed_key : int or str, optional
        Identity used for the task's seed (:func:`task_seed_sequence`). Default: ``name``.
    """

    name: str
    params: Mapping = dataclasses.field(default_factory=dict)
    key: str = ""
    seed_key: int | str | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ActintrackError(
                f"task name {self.name!r}: use 1-200 letters, digits or ._=+- (not starting with . or -)")
        if not self.key:
            object.__setattr__(self, "key", task_key(self.params))
        if self.seed_key is None:
            object.__setattr__(self, "seed_key", self.name)


@dataclasses.dataclass(frozen=True)
class TaskContext:
    """What a task function receives.

    Attributes
    ----------
    task : Task
    workdir : Path
        An empty folder of the task's own. Every file written here ends up in
        the task's result folder, atomically, when the function returns.
    seed_sequence : numpy.random.SeedSequence
        The task's child seed (:func:`task_seed_sequence` of the run's base seed
        and ``task.seed_key``).
    attempt : int
        1 for the first try, 2 for the first retry, ...
    """

    task: Task
    workdir: Path
    seed_sequence: "np.random.SeedSequence"
    attempt: int = 1

    @property
    def params(self) -> Mapping:
        return self.task.params

    @property
    def seed(self) -> int:
        """A non-negative 63-bit integer drawn from the task's seed sequence."""
        import numpy as np

        return int(self.seed_sequence.generate_state(1, np.uint64)[0]) & ((1 << 63) - 1)

    def rng(self) -> np.random.Generator:
        """A fresh generator on the task's seed sequence (the same numbers on every call)."""
        import numpy as np

        return np.random.default_rng(self.seed_sequence)


@dataclasses.dataclass
class TaskOutcome:
    """What happened to one task in a run.

    ``status`` is ``done`` (computed now), ``skipped`` (a finished result with the
    same key was found) or ``failed`` (see ``error`` and the error record).
    """

    name: str
    key: str
    status: str
    attempts: int = 0
    elapsed_s: float = float("nan")
    error: str | None = None
    result: Any = None
    path: str | None = None

    @property
    def ok(self) -> bool:
        return self.status in ("done", "skipped")


@dataclasses.dataclass
class RunReport:
    """The outcome of :func:`run_tasks`, in the order of the tasks given."""

    out_dir: Path
    outcomes: list[TaskOutcome]
    elapsed_s: float
    executor: str

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def n_done(self) -> int:
        return self.count("done")

    @property
    def n_skipped(self) -> int:
        return self.count("skipped")

    @property
    def n_failed(self) -> int:
        return self.count("failed")

    @property
    def ok(self) -> bool:
        return self.n_failed == 0

    @property
    def failed(self) -> list[TaskOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]

    def to_dict(self) -> dict:
        return {
            "out_dir": str(self.out_dir),
            "executor": self.executor,
            "elapsed_s": self.elapsed_s,
            "n_tasks": len(self.outcomes),
            "n_done": self.n_done,
            "n_skipped": self.n_skipped,
            "n_failed": self.n_failed,
            "failed": [{"name": o.name, "error": o.error} for o in self.failed],
        }

    as_dict = deprecated_method("to_dict", "as_dict")

    def to_frame(self):
        """One row per task: name, key, status, attempts, elapsed_s, error, path."""
        import pandas as pd

        return pd.DataFrame([{k: getattr(o, k) for k in ("name", "key", "status", "attempts",
                                                         "elapsed_s", "error", "path")}
                             for o in self.outcomes])


# --------------------------------------------------------------------------- files

def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def _write_json_atomic(path: Path, payload: Mapping, durable: bool = False) -> None:
    text = json.dumps(to_jsonable(payload), indent=2, allow_nan=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex[:8]}.part"
    try:
        with open(tmp, "w", encoding="utf-8") as handle:
            handle.write(text + "\n")
            if durable:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _read_json(path: Path) -> dict | None:
    try:
        with open(path, encoding="utf-8") as handle:
            value = json.load(handle)
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None


def read_result(out_dir, name: str, results_dir: str = "tasks") -> dict | None:
    """The ``result.json`` record of a finished task, or None when there is none."""
    return _read_json(Path(out_dir) / results_dir / name / RESULT_FILE)


def read_error(out_dir, name: str) -> dict | None:
    """The error record of a failed task, or None."""
    return _read_json(Path(out_dir) / ERRORS_DIR / f"{name}.json")


def iter_results(out_dir, results_dir: str = "tasks", names: Iterable[str] | None = None):
    """Yield ``(name, record)`` for finished tasks (all of them, or those in ``names``), sorted by name."""
    root = Path(out_dir) / results_dir
    if names is None:
        names = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
    for name in names:
        record = _read_json(root / name / RESULT_FILE)
        if record is not None and record.get("status") == "ok":
            yield name, record


def _fsync(path: Path, directory: bool = False) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:
        return  # e.g. directories cannot be opened on Windows: nothing to flush there
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on directories
    finally:
        os.close(fd)


def _flush_tree(folder: Path) -> None:
    """Force every file of a finished task to disk before it is published (survives a machine crash)."""
    for path in folder.rglob("*"):
        if path.is_file():
            _fsync(path)
    _fsync(folder, directory=True)


def _publish(staging: Path, final: Path, token: str) -> None:
    """Rename a finished staging folder into place (atomically replacing an outdated result)."""
    # The token proves the folder is still the one this attempt created: if a new
    # run cleaned the staging area meanwhile (this worker outlived a killed client),
    # files written since then sit in a re-created folder without the token, and
    # publishing them would install an incomplete result.
    token_path = staging / _TOKEN_FILE
    try:
        if token_path.read_text() != token:
            raise OSError("token mismatch")
    except OSError:
        raise RuntimeError(f"{staging}: staging folder was removed while the task ran "
                           "(another run cleaned it); result not published") from None
    token_path.unlink()
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.replace(staging, final)
        return
    except OSError:
        if not final.exists():
            raise
    # An outdated result (other key) is in the way: move it aside, then rename.
    # A crash between the two renames leaves no result, so the task simply runs again.
    trash = staging.parent / f"{final.name}.outdated.{uuid.uuid4().hex[:8]}"
    os.replace(final, trash)
    os.replace(staging, final)
    shutil.rmtree(trash, ignore_errors=True)


def _describe_error(exc: BaseException) -> dict:
    return {"error_type": type(exc).__name__,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))}


# --------------------------------------------------------------------------- the work on a worker

def _execute_task(task: Task, func: Callable[[TaskContext], Any], out_dir: str, results_dir: str,
                  retries: int, base_seed: int, durable: bool = True) -> TaskOutcome:
    """Run one task with its retries; publish its folder or report its failure (runs on a worker)."""
    out = Path(out_dir)
    final = out / results_dir / task.name
    staging_root = out / STAGING_DIR
    seed_sequence = task_seed_sequence(base_seed, task.seed_key)
    earlier: list[dict] = []
    attempt = 0
    t_start = time.perf_counter()
    started_utc = _utc_now()
    while attempt <= retries:
        attempt += 1
        token = uuid.uuid4().hex
        staging = staging_root / f"{task.name}.{token[:12]}"
        staging.mkdir(parents=True)
        try:
            (staging / _TOKEN_FILE).write_text(token)
        except BaseException:  # a full disk, say: no empty task folder left behind
            shutil.rmtree(staging, ignore_errors=True)
            raise
        t0 = time.perf_counter()
        try:
            context = TaskContext(task=task, workdir=staging, seed_sequence=seed_sequence, attempt=attempt)
            result = func(context)
            elapsed = time.perf_counter() - t0
            files = sorted(str(p.relative_to(staging)) for p in staging.rglob("*")
                           if p.is_file() and p.name != _TOKEN_FILE)
            from actintrack import __version__

            record = {
                "name": task.name,
                "key": task.key,
                "status": "ok",
                "params": task.params,
                "result": result,
                "seed": {"base_seed": base_seed, "seed_key": task.seed_key,
                         "spawn_key": list(seed_sequence.spawn_key), "seed": context.seed},
                "attempts": attempt,
                "earlier_errors": [{k: e[k] for k in ("attempt", "error")} for e in earlier],
                "started_utc": started_utc,
                "finished_utc": _utc_now(),
                "elapsed_s": elapsed,
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "files": files,
                "actintrack_version": __version__,
            }
            # result.json is written last: a folder that has it is complete. With `durable`,
            # every file reaches the disk before the rename, so a machine that crashes
            # (not just a killed process) cannot leave a published folder with truncated files.
            _write_json_atomic(staging / RESULT_FILE, record)
            if durable:
                _flush_tree(staging)
            _publish(staging, final, token)
            if durable:
                _fsync(final.parent, directory=True)
            return TaskOutcome(task.name, task.key, "done", attempts=attempt, elapsed_s=elapsed,
                               result=to_jsonable(result), path=str(final))
        except Exception as exc:  # noqa: BLE001 -- any failure of the task is recorded, none stops the run
            shutil.rmtree(staging, ignore_errors=True)
            earlier.append({"attempt": attempt, **_describe_error(exc)})
            if isinstance(exc, (ActintrackError, NumericalError)):
                break  # bad input, or a blow-up with the same seed and step, fails the same way: no retry
    last = earlier[-1]
    return TaskOutcome(task.name, task.key, "failed", attempts=attempt,
                       elapsed_s=time.perf_counter() - t_start, error=last["error"],
                       result={"attempt_errors": earlier})


# --------------------------------------------------------------------------- clusters

def load_cluster_config(path, kind: str) -> tuple[dict, dict]:
    """Read a dask-jobqueue configuration file (TOML or YAML).

    The file holds the keyword arguments of ``dask_jobqueue.SLURMCluster`` (or
    ``PBSCluster``), either at the top level or in a ``[slurm]`` / ``[pbs]`` /
    ``[cluster]`` table, plus how many workers to ask for:

    - ``jobs = 10``: submit 10 jobs (each with ``processes`` workers), or
    - ``workers = 40``: as many jobs as needed for 40 workers, or
    - ``adapt_minimum_jobs`` / ``adapt_maximum_jobs``: let Dask scale between them.

    Nested tables are passed on as dictionaries (``scheduler_options = {dashboard_address = ":8787"}``).

    Returns
    -------
    (cluster_kwargs, scaling)
    """
    path = Path(path)
    if not path.is_file():
        raise ActintrackError(f"{path}: cluster config file not found")
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        else:
            import tomllib

            data = tomllib.loads(path.read_text(encoding="utf-8"))
    except Exception as exc:  # noqa: BLE001 -- any parse error is the user's file
        raise ActintrackError(f"{path}: cannot read cluster config ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise ActintrackError(f"{path}: cluster config must be a table of options")
    for section in (kind, "cluster", "jobqueue"):
        if isinstance(data.get(section), dict):
            data = data[section]
            break
    sections = {"cluster", "jobqueue", *CLUSTER_KINDS}  # tables of other kinds in the same file
    kwargs = {str(k).replace("-", "_"): v for k, v in data.items() if k not in sections}
    scaling = {k: kwargs.pop(k) for k in ("jobs", "workers", "adapt_minimum_jobs", "adapt_maximum_jobs")
               if k in kwargs}
    for k, v in scaling.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ActintrackError(f"{path}: {k} must be a non-negative whole number, got {v!r}")
    return kwargs, scaling


def _jobqueue_cluster(kind: str, cluster_config, workers: int | None):
    kind = str(kind).lower()
    if kind not in CLUSTER_KINDS:
        raise ActintrackError(f"cluster {kind!r}: choose one of {', '.join(CLUSTER_KINDS)}", parameter="cluster")
    try:
        import dask_jobqueue
    except ImportError:
        raise ActintrackError(f"cluster {kind} needs dask-jobqueue, which is not installed: {_INSTALL_HINT}",
                              parameter="cluster") from None
    kwargs, scaling = load_cluster_config(cluster_config, kind) if cluster_config else ({}, {})
    cls = getattr(dask_jobqueue, CLUSTER_KINDS[kind])
    try:
        cluster = cls(**kwargs)
    except TypeError as exc:
        where = cluster_config or "dask's jobqueue configuration"
        raise ActintrackError(f"{where}: bad option for {cls.__name__} ({exc})") from None
    except ValueError as exc:  # e.g. cores/memory missing from both the file and dask's config
        where = cluster_config or "dask's jobqueue configuration"
        raise ActintrackError(f"{where}: {cls.__name__}: {exc}") from None
    if workers:
        cluster.scale(n=workers)
    elif "workers" in scaling:
        cluster.scale(n=scaling["workers"])
    elif "adapt_minimum_jobs" in scaling or "adapt_maximum_jobs" in scaling:
        cluster.adapt(minimum_jobs=scaling.get("adapt_minimum_jobs", 0),
                      maximum_jobs=scaling.get("adapt_maximum_jobs", max(1, scaling.get("adapt_minimum_jobs", 1))))
    else:
        cluster.scale(jobs=scaling.get("jobs", 1))
    return cluster


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None, cluster: str | None = None,
                cluster_config=None, n_tasks: int | None = None):
    """A ``distributed.Client`` on the requested cluster, closed (with any cluster it started) on exit.

    Yields ``(client, description)``. Arguments as for :func:`run_tasks`;
    ``n_tasks`` caps the number of local workers (no idle processes for a small run).
    """
    import logging

    from distributed import Client, LocalCluster

    if scheduler and cluster:
        raise ActintrackError("give either scheduler or cluster, not both", parameter=("scheduler", "cluster"))
    if scheduler:
        if workers:
            raise ActintrackError("workers applies to a local or batch cluster, not to scheduler "
                                  "(the running cluster has its own workers)", parameter=("workers", "scheduler"))
        if not re.match(r"^(tcp|tls|inproc|ucx|ws|wss)://", str(scheduler)):
            raise ActintrackError(f"scheduler {scheduler!r}: expected an address like tcp://host:8786",
                                  parameter="scheduler")
        try:
            client = Client(str(scheduler), timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ActintrackError(f"scheduler {scheduler}: cannot connect ({exc})", parameter="scheduler") from None
        try:
            yield client, f"scheduler {scheduler}"
        finally:
            client.close()
        return
    if cluster:
        batch = _jobqueue_cluster(cluster, cluster_config, workers)
        try:
            client = Client(batch)
            try:
                yield client, f"{cluster} cluster ({type(batch).__name__})"
            finally:
                client.close()
        finally:
            batch.close()
        return
    n = workers if workers is not None else _default_workers()
    if n_tasks is not None:
        n = max(1, min(n, n_tasks))
    local = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                         dashboard_address=None, silence_logs=logging.ERROR)
    try:
        client = Client(local)
        try:
            yield client, f"local cluster ({n} worker{'s' if n != 1 else ''})"
        finally:
            client.close()
    finally:
        local.close()


# --------------------------------------------------------------------------- the run

@contextlib.contextmanager
def _exclusive(out_dir: Path):
    """Hold an advisory lock on ``out_dir`` (released by the OS even when the process is killed)."""
    try:
        import fcntl
    except ImportError:  # Windows: no advisory lock, trust the user
        yield
        return
    handle = open(out_dir / LOCK_FILE, "a+")
    try:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ActintrackError(f"{out_dir}: another run is writing into this folder "
                                  "(wait for it to finish, or use another output folder, out)",
                                  parameter="out") from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"{socket.gethostname()} {os.getpid()} {_utc_now()}\n")
        handle.flush()
        yield
    finally:
        handle.close()


def _finished(out: Path, results_dir: str, task: Task) -> dict | None:
    record = _read_json(out / results_dir / task.name / RESULT_FILE)
    if record and record.get("status") == "ok" and record.get("key") == task.key and record.get("name") == task.name:
        return record
    return None


def _check_options(workers, retries):
    if workers is not None and (isinstance(workers, bool) or int(workers) != workers or workers < 0):
        raise ActintrackError(f"workers {workers!r}: must be a whole number >= 0", parameter="workers")
    if isinstance(retries, bool) or int(retries) != retries or retries < 0:
        raise ActintrackError(f"retries {retries!r}: must be a whole number >= 0")


def run_tasks(tasks: Iterable[Task], func: Callable[[TaskContext], Any], out_dir, workers: int | None = None,
              scheduler: str | None = None, cluster: str | None = None, retries: int = 1,
              progress: bool = True, *, cluster_config=None, base_seed: int = 0,
              results_dir: str = "tasks", description: str = "tasks", durable: bool = True) -> RunReport:
    """Run every task not finished yet; each writes its own result folder atomically.

    Parameters
    ----------
    tasks : iterable of Task
        Unique names. Order only sets the order of submission and of the report.
    func : callable
        ``func(context: TaskContext) -> JSON-able summary``. Must be importable
        (or picklable by cloudpickle) on the workers. Files it writes into
        ``context.workdir`` become the task's result folder.
    out_dir : path
        Where results go: ``out_dir/<results_dir>/<name>/`` (with ``result.json``),
        ``out_dir/errors/<name>.json`` for failures. Must be visible to the
        workers (local disk for a local cluster, a shared file system otherwise).
    workers : int, optional
        Local cluster size (default: the CPU cores available, at most one per
        pending task); with ``cluster``, the number of workers to ask for;
        0 runs the tasks in this process without Dask.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    cluster : {'slurm', 'pbs'}, optional
        Start a dask-jobqueue cluster (options from ``cluster_config``).
    retries : int
        Extra attempts for a task whose function raises (bad-input errors excepted).
    progress : bool
        Show a progress bar over the tasks (on stderr) as they finish.
    cluster_config : path, optional
        TOML/YAML file with the dask-jobqueue options (:func:`load_cluster_config`).
    base_seed : int
        Base of every task's seed (:func:`task_seed_sequence`).
    results_dir : str
        Sub-folder of ``out_dir`` holding the result folders.
    description : str
        Label of the progress bar.
    durable : bool
        Flush every file of a finished task to disk (fsync) before publishing it, so
        that results also survive a crash of the machine (power loss, kernel panic),
        not only of the process. Costs a few ms per file; off for throw-away runs.

    Returns
    -------
    RunReport
        One :class:`TaskOutcome` per task, in the order given.
    """
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    _check_options(workers, retries)
    tasks = list(tasks)
    seen: set[str] = set()
    for task in tasks:
        if not isinstance(task, Task):
            raise TypeError(f"run_tasks expects Task objects, got {type(task).__name__}")
        if task.name in seen:
            raise ActintrackError(f"task name {task.name!r} appears twice: names must be unique")
        seen.add(task.name)
    task_seed_sequence(base_seed, 0)  # validates the base seed before anything starts
    if not _NAME_RE.match(results_dir) or results_dir in (ERRORS_DIR, STAGING_DIR):
        raise ActintrackError(f"results_dir {results_dir!r}: not a usable folder name")

    out = Path(out_dir).expanduser().resolve()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ActintrackError(f"{out_dir}: cannot create the output folder ({exc.strerror})") from None

    outcomes: dict[str, TaskOutcome] = {}
    with _exclusive(out):
        # Leftovers of a killed run: half-written task folders that were never published.
        shutil.rmtree(out / STAGING_DIR, ignore_errors=True)
        pending = []
        for task in tasks:
            record = _finished(out, results_dir, task)
            if record is None:
                pending.append(task)
            else:
                with contextlib.suppress(FileNotFoundError):  # stale: the task did finish after all
                    (out / ERRORS_DIR / f"{task.name}.json").unlink()
                outcomes[task.name] = TaskOutcome(task.name, task.key, "skipped", attempts=0,
                                                  elapsed_s=float(record.get("elapsed_s", float("nan"))),
                                                  result=record.get("result"),
                                                  path=str(out / results_dir / task.name))
        bar = tqdm(total=len(tasks), initial=len(outcomes), unit="task", desc=description,
                   disable=not (progress and pending), file=sys.stderr, dynamic_ncols=True, leave=True)
        executor = "nothing to do"
        n_failed = 0

        def record_outcome(outcome: TaskOutcome, task: Task) -> None:
            nonlocal n_failed
            outcomes[task.name] = outcome
            error_path = out / ERRORS_DIR / f"{task.name}.json"
            if outcome.status == "failed":
                n_failed += 1
                attempt_errors = (outcome.result or {}).get("attempt_errors", []) if isinstance(
                    outcome.result, dict) else []
                _write_json_atomic(error_path, {
                    "name": task.name, "key": task.key, "status": "failed", "params": task.params,
                    "attempts": outcome.attempts, "error": outcome.error,
                    "attempt_errors": attempt_errors, "finished_utc": _utc_now()})
                outcome.path = str(error_path)
                bar.set_postfix(failed=n_failed, refresh=False)
            else:
                with contextlib.suppress(FileNotFoundError):
                    error_path.unlink()
            bar.update(1)

        try:
            if pending and workers == 0:
                executor = "this process"
                for task in pending:
                    record_outcome(_execute_task(task, func, str(out), results_dir, retries, base_seed, durable),
                                   task)
            elif pending:
                from distributed import as_completed

                with open_client(workers, scheduler, cluster, cluster_config, n_tasks=len(pending)) as (client, executor):
                    futures = {}
                    for task in pending:
                        future = client.submit(_execute_task, task, func, str(out), results_dir, retries,
                                               base_seed, durable, pure=False,
                                               key=f"actintrack-{task.name}-{uuid.uuid4().hex[:8]}")
                        futures[future] = task
                    for future in as_completed(futures):
                        task = futures[future]
                        try:
                            outcome = future.result()
                        except Exception as exc:  # noqa: BLE001 -- e.g. KilledWorker: the worker died
                            published = _finished(out, results_dir, task)  # it may have died just after publishing
                            if published is not None:
                                outcome = TaskOutcome(task.name, task.key, "done",
                                                      attempts=int(published.get("attempts", 1)),
                                                      elapsed_s=float(published.get("elapsed_s", float("nan"))),
                                                      result=published.get("result"),
                                                      path=str(out / results_dir / task.name))
                                future.release()
                                record_outcome(outcome, task)
                                continue
                            outcome = TaskOutcome(task.name, task.key, "failed", attempts=1,
                                                  error=_describe_error(exc)["error"],
                                                  result={"attempt_errors": [{"attempt": 1, **_describe_error(exc)}]})
                        future.release()
                        record_outcome(outcome, task)
        finally:
            bar.close()
    ordered = [outcomes[t.name] for t in tasks if t.name in outcomes]
    return RunReport(out_dir=out, outcomes=ordered, elapsed_s=time.perf_counter() - t_start, executor=executor)
