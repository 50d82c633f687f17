"""One executor for every campaign: a list of tasks, each a call fn(shared, task) of a module-level function,
run on local worker processes (the default) or on a Ray cluster (`--address HOST:PORT` or RAY_ADDRESS).

- **Results in task order**, whatever the order they finish in, so a campaign's outcome depends on its tasks
  and seeds alone, not on the executor, the number of workers or the cluster.
- **`shared` travels once per worker**, not once per task: a local pool's initializer receives it, on Ray it
  is put in the object store once and each worker process fetches it the first time it needs it. What a task
  needs from files (a model, a calibration) travels in it as an Asset (the file's bytes), so no worker needs
  the driver's file system; Asset.path() writes it once into the worker's cache, named by its sha256.
- **A worker that dies has its tasks run again**: Ray retries a task whose worker process died
  (`max_retries`); locally a dead process breaks the pool, which is started anew with the tasks not yet
  finished. A task's result is taken once, by its index, so none is lost and none counted twice. A task that
  raises is not retried: its error ends the campaign (a deterministic task would fail again).
- **Ray is optional and imported here only**, when a cluster is asked for (`pip install 'fovguard[cluster]'`).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from tqdm import tqdm

from fovguard.common.config import ConfigError
from fovguard.deploy.processes import RunFailed

MAX_RETRIES = 3  # runs of a task after the first whose worker died
EXTRA = "pip install 'fovguard[cluster]'"  # the optional dependencies of a cluster and of the optimiser

Task = Any
TaskFn = Callable[[Any, Task], Any]  # fn(shared, task) -> result; module-level, so workers import it by name


@dataclass(frozen=True)
class Asset:
    """A file a task needs, by value: its name, sha256 and bytes (it reaches a worker without a shared file
    system), and where it came from (origin: absolute path, size and mtime there)."""

    name: str
    sha256: str
    data: bytes = field(repr=False)
    origin: tuple[str, int, int] | None = None

    @classmethod
    def of(cls, path: str | Path) -> "Asset":
        """The file at path; ConfigError (one line) when it cannot be read."""
        p = Path(path)
        try:
            data = p.read_bytes()
            st = p.stat()
        except OSError as err:
            raise ConfigError(f"{p} cannot be read: {err.strerror or err}") from None
        return cls(p.name, hashlib.sha256(data).hexdigest(), data, (str(p.absolute()), st.st_size, st.st_mtime_ns))

    def path(self) -> Path:
        """The file on this host: its origin when this host has it unchanged (same size and mtime: the driver's
        host), else CACHE/<sha256>/<name>, written once (atomically) by the first task that needs it."""
        if self.origin is not None:
            try:
                st = os.stat(self.origin[0])
                if (st.st_size, st.st_mtime_ns) == self.origin[1:]:
                    return Path(self.origin[0])
            except OSError:
                pass
        p = cache_dir() / self.sha256 / self.name
        if not p.is_file():
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp = p.with_name(f".{self.name}.{os.getpid()}.tmp")
            tmp.write_bytes(self.data)
            tmp.replace(p)
        return p


def cache_dir() -> Path:
    """Where a worker keeps the assets it received: FOVGUARD_CACHE, else fovguard-assets in the temp directory."""
    return Path(os.environ.get("FOVGUARD_CACHE") or Path(tempfile.gettempdir()) / "fovguard-assets")


class _Worker:
    """Per worker process: the shared value of the map it works for (by the map's key) and that map's cache."""

    key: str | None = None
    value: Any = None
    cache: dict = {}

    @classmethod
    def enter(cls, key: str, value: Any) -> None:
        if key != cls.key:
            cls.leave()
            cls.key, cls.value, cls.cache = key, value, {}

    @classmethod
    def leave(cls) -> None:
        """Close what the tasks kept (anything with a close()) and forget the map."""
        for obj in cls.cache.values():
            close = getattr(obj, "close", None)
            if callable(close):
                close()
        cls.key, cls.value, cls.cache = None, None, {}


def worker_cache() -> dict:
    """A dict that lives as long as this worker works for the current map (its tasks keep what is costly to
    make in it: an estimator, a world); what has a close() is closed when the map ends or the next begins."""
    return _Worker.cache


def _init_local(key: str, shared: Any) -> None:
    """A local pool's worker: dies with the driver (a killed campaign leaves no worker behind), then the map's
    shared value."""
    from fovguard.deploy.processes import die_with_parent

    die_with_parent()
    _Worker.enter(key, shared)


def _call_local(fn: TaskFn, key: str, task: Task) -> Any:
    return fn(_Worker.value, task)


def _call_ray(fn: TaskFn, key: str, boxed: list, task: Task) -> Any:
    """On a Ray worker: the shared value (fetched once per worker process and map: `boxed` holds its reference
    unresolved), then the task."""
    if key != _Worker.key:
        import ray

        _Worker.enter(key, ray.get(boxed[0]))
    return fn(_Worker.value, task)


class LocalExecutor:
    """Tasks on `workers` local processes (spawned; default one per core), or in this process with 1."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.name = f"local, {self.workers} process{'es' if self.workers > 1 else ''}"
        self.retried = 0  # tasks run again because their worker died

    def map(self, fn: TaskFn, tasks: Sequence[Task], shared: Any = None, desc: str = "tasks",
            progress: bool = True) -> list:
        key = _key(fn)
        results: dict[int, Any] = {}
        with tqdm(total=len(tasks), unit="task", desc=f"{desc} [{self.name}]", disable=not progress) as bar:
            if self.workers == 1 or len(tasks) <= 1:
                _Worker.enter(key, shared)
                try:
                    for i, task in enumerate(tasks):
                        results[i] = fn(shared, task)
                        bar.update()
                finally:
                    _Worker.leave()
            else:
                self._pool_map(fn, key, tasks, shared, results, bar)
        return [results[i] for i in range(len(tasks))]

    def _pool_map(self, fn: TaskFn, key: str, tasks: Sequence[Task], shared: Any, results: dict, bar: tqdm) -> None:
        import multiprocessing as mp

        runs = {i: 0 for i in range(len(tasks))}
        while len(results) < len(tasks):
            todo = [i for i in range(len(tasks)) if i not in results]
            pool = ProcessPoolExecutor(min(self.workers, len(todo)), mp_context=mp.get_context("spawn"),
                                       initializer=_init_local, initargs=(key, shared))
            try:
                pending = {pool.submit(_call_local, fn, key, tasks[i]): i for i in todo}
                for i in todo:
                    runs[i] += 1
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        i = pending.pop(f)
                        try:
                            results[i] = f.result()
                        except BrokenProcessPool:
                            continue  # its worker died: run again in a new pool
                        bar.update()
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
            lost = [i for i in range(len(tasks)) if i not in results]
            over = [i for i in lost if runs[i] > MAX_RETRIES]
            if over:
                raise RunFailed(f"task {over[0]} of {desc_of(fn)}: its worker died {runs[over[0]]} times")
            self.retried += len(lost)

    def close(self) -> None:
        """Nothing outlives map()."""


class RayExecutor:
    """Tasks on a Ray cluster: `address` as ray.init takes it (HOST:PORT, 'auto', 'local'), or the instance this
    process already started (ray.is_initialized()). Each task may run MAX_RETRIES more times when its worker
    process or node dies."""

    def __init__(self, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError(f"a Ray cluster needs ray: {EXTRA}") from None
        self.ray = ray
        self.owned = not ray.is_initialized()
        if self.owned:
            try:
                ray.init(address=address, log_to_driver=False, logging_level="ERROR")
            except (ConnectionError, RuntimeError, ValueError) as err:
                raise ConfigError(f"cannot join the Ray cluster at {address}: {str(err).splitlines()[0]}") from None
        res = ray.cluster_resources()
        nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
        self.workers = max(1, int(res.get("CPU", 1)))
        self.name = f"ray, {nodes} node{'s' if nodes != 1 else ''}, {self.workers} CPUs"
        self._remote = ray.remote(max_retries=MAX_RETRIES, retry_exceptions=False)(_call_ray)

    def map(self, fn: TaskFn, tasks: Sequence[Task], shared: Any = None, desc: str = "tasks",
            progress: bool = True) -> list:
        ray = self.ray
        key = _key(fn)
        boxed = [ray.put(shared)]  # in a list: Ray passes the reference unresolved, the worker fetches it once
        refs = [self._remote.remote(fn, key, boxed, task) for task in tasks]
        index = {r: i for i, r in enumerate(refs)}
        results: dict[int, Any] = {}
        pending = list(refs)
        with tqdm(total=len(tasks), unit="task", desc=f"{desc} [{self.name}]", disable=not progress) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for r in done:
                    try:
                        results[index[r]] = ray.get(r)
                    except ray.exceptions.RayTaskError as err:  # the task itself raised: its own error
                        raise err.as_instanceof_cause() from None
                    except ray.exceptions.WorkerCrashedError:
                        raise RunFailed(f"task {index[r]} of {desc}: its worker died {MAX_RETRIES + 1} times") from None
                    bar.update()
        return [results[i] for i in range(len(tasks))]

    def close(self) -> None:
        """Leave the cluster (a local instance this executor started stops with it)."""
        if self.owned and self.ray.is_initialized():
            self.ray.shutdown()


Executor = LocalExecutor | RayExecutor


def make_executor(address: str | None = None, workers: int | None = None) -> Executor:
    """A Ray cluster when address (or RAY_ADDRESS) names one, or a Ray instance is already running in this
    process; local processes otherwise."""
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None:
        import sys

        ray = sys.modules.get("ray")  # imported only if someone already uses Ray in this process
        if ray is None or not ray.is_initialized():
            return LocalExecutor(workers)
    return RayExecutor(address)


def _key(fn: TaskFn) -> str:
    """A key of one map call: the function's name and a fresh id (a worker never mixes two maps' values)."""
    import uuid

    return f"{fn.__module__}.{fn.__qualname__}/{uuid.uuid4().hex}"


def desc_of(fn: TaskFn) -> str:
    return fn.__qualname__
