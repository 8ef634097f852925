"""How the parallel stages run their tasks: a local process pool (the default) or a Ray cluster.

Every parallel stage (`generate`, `convert`, `targets`, `eval`'s PDM scoring and PDM-Closed
planning, `drive`) splits its work into deterministic chunks (a scene, a log, a cache shard, a
list of sample indices, a route) and hands them to `run_tasks`, which yields `(chunk index,
result)` as chunks finish. What a chunk writes it writes itself, through the stage's atomic
writers, or returns to the run, which writes it (manifests, result tables) in chunk order; no
result depends on where, when or in which order a chunk ran, so the same arguments give the
same folder on either executor, and an interrupted run of either resumes from the files.

- `local`: `process_guard.worker_pool` (workers die with the run, a Ctrl-C stops them at once);
  a dead worker stops the run (`WorkerLost`), rerunning the command resumes it.
- `ray`: one Ray task per chunk (one CPU each); `--workers N` is the number of chunks in
  flight. A worker that dies (killed, out of memory, its node lost) is retried by Ray up to
  `RAY_RETRIES` times; an error raised by the task itself is not retried and reaches the run
  as that error. The run joins the cluster at `address` ("" starts a local one, or joins
  `RAY_ADDRESS`); when the run dies, Ray ends its tasks. `auto` uses Ray when it is installed
  and a cluster is already running, else the local pool.

Workers pin BLAS and torch to one thread each. Chunks carry paths and small arrays; what all
chunks share (`Setup.initargs`: a vocabulary, a dataset's description) is sent once per worker.
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

__all__ = ["EXECUTORS", "ExecutorError", "ExecutorSpec", "RAY_INSTALL", "RAY_RETRIES",
           "Setup", "WorkerLost", "pin_threads", "run_tasks"]

EXECUTORS = ("local", "ray", "auto")
RAY_RETRIES = 3  # Ray reruns a chunk whose worker died this many times
RAY_INSTALL = "pip install 'momworld[ray]'"
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class ExecutorError(RuntimeError):
    """An executor that cannot run (Ray missing, no cluster at the address); one line."""


class WorkerLost(ExecutorError):
    """A worker process died while it held chunk `index` (finished chunks are kept)."""

    def __init__(self, index: int, message: str) -> None:
        super().__init__(message)
        self.index = index


@dataclass(frozen=True)
class ExecutorSpec:
    """kind: 'local', 'ray' or 'auto'; address: the Ray cluster to join ('' a local one)."""

    kind: str = "local"
    address: str = ""

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ExecutorError(f"executor {self.kind!r}: expected one of "
                                f"{', '.join(EXECUTORS)}")
        if self.address and self.kind == "local":
            raise ExecutorError("--ray-address needs --executor ray or auto")

    @classmethod
    def of(cls, value: ExecutorSpec | str | None) -> ExecutorSpec:
        if isinstance(value, ExecutorSpec):
            return value
        return cls(value or "local")

    def resolve(self) -> str:
        """'local' or 'ray' (ExecutorError when Ray is asked for and cannot run)."""
        if self.kind == "local":
            return "local"
        if self.kind == "ray":
            _ray_session(self.address)
            return "ray"
        try:
            import ray
        except ImportError:
            return "local"
        if ray.is_initialized():
            return "ray"
        if self.address:  # asked for: a cluster that cannot be reached is an error
            _ray_session(self.address)
            return "ray"
        if not (os.environ.get("RAY_ADDRESS") or _running_cluster()):
            return "local"
        try:
            _ray_session(os.environ.get("RAY_ADDRESS") or "auto")
        except ExecutorError:  # a stale address file of a cluster that is gone
            return "local"
        return "ray"

    def in_process(self, workers: int) -> bool:
        """Whether a stage runs its chunks in this process (local with at most one worker)."""
        return workers <= 1 and self.resolve() == "local"


@dataclass(frozen=True)
class Setup:
    """How a worker is prepared. context: the local pool's start method ('spawn',
    'forkserver' or 'fork'); preload: modules a fork server imports once; initializer(*initargs)
    runs once per worker (per run, on Ray) before its first chunk; picklable."""

    context: str = "spawn"
    preload: tuple[str, ...] = ()
    initializer: Callable[..., Any] | None = None
    initargs: tuple = ()


def pin_threads() -> None:
    """One BLAS / OpenMP / torch thread in this process."""
    for name in _THREAD_VARS:
        os.environ[name] = "1"
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    torch = sys.modules.get("torch")  # a later import reads the variables above
    if torch is not None:
        torch.set_num_threads(1)


def _prepare_local(initializer, initargs: tuple) -> None:
    pin_threads()
    if initializer is not None:
        initializer(*initargs)


@contextmanager
def run_tasks(fn: Callable[..., Any], tasks: Sequence[tuple], workers: int,
              executor: ExecutorSpec | str | None = None, setup: Setup = Setup()
              ) -> Iterator[Iterator[tuple[int, Any]]]:
    """`with run_tasks(fn, tasks, workers, executor, setup) as results: for i, r in results:`
    runs fn(*tasks[i]) for every i on `workers` workers and yields (i, result) as each
    finishes. An exception raised by fn reaches the caller as itself; a dead worker (after
    Ray's retries) as `WorkerLost`. Leaving the block early (an error, Ctrl-C) stops the work
    not finished: local workers are terminated, Ray tasks cancelled."""
    spec = ExecutorSpec.of(executor)
    kind = spec.resolve()
    runner = _ray_results if kind == "ray" else _local_results
    results = runner(fn, list(tasks), max(1, workers), setup, spec)
    try:
        yield results
    finally:
        results.close()


def _local_results(fn, tasks: list[tuple], workers: int, setup: Setup, spec: ExecutorSpec
                   ) -> Iterator[tuple[int, Any]]:
    from momworld.data.process_guard import worker_pool

    if not tasks:
        return
    context = multiprocessing.get_context(setup.context)
    if setup.preload:
        context.set_forkserver_preload(list(setup.preload))
    with worker_pool(min(workers, len(tasks)), context, _prepare_local,
                     (setup.initializer, setup.initargs)) as pool:
        pending = {pool.submit(fn, *args): i for i, args in enumerate(tasks)}
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in sorted(finished, key=pending.__getitem__):
                    index = pending.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool:
                        raise WorkerLost(index, "a worker process died") from None
                    yield index, result
        finally:
            for future in pending:
                future.cancel()


# ------------------------------------------------------------------------------- Ray
_RUNS = itertools.count()
_PREPARED: set[str] = set()  # in a Ray worker: the runs whose initializer ran here


def _ray():
    try:
        import ray
    except ImportError:
        raise ExecutorError(f"--executor ray needs Ray: {RAY_INSTALL}") from None
    return ray


def _running_cluster() -> bool:
    """Whether this machine runs a Ray cluster started with `ray start` (its address file)."""
    try:
        from ray._private.services import get_ray_address_from_environment

        return bool(get_ray_address_from_environment("auto", None))
    except Exception:  # noqa: BLE001  (no cluster, or Ray's internals moved: not auto-joined)
        return False


def _ray_session(address: str):
    """Ray, connected: joins `address` ('' starts a local instance unless RAY_ADDRESS is set)
    unless this process is connected already."""
    ray = _ray()
    if ray.is_initialized():
        return ray
    import logging

    try:
        ray.init(address=address or None, include_dashboard=False,
                 logging_level=logging.WARNING, configure_logging=True)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        where = address or os.environ.get("RAY_ADDRESS", "") or "a local instance"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ExecutorError(f"Ray at {where}: {first}") from None
    return ray


def _ray_call(run: str, prepare, fn, args: tuple):
    """In a Ray worker: the run's initializer once per worker, then fn(*args)."""
    if run not in _PREPARED:
        pin_threads()
        initializer, initargs = prepare
        if initializer is not None:
            initializer(*initargs)
        _PREPARED.add(run)
    return fn(*args)


def _ray_results(fn, tasks: list[tuple], workers: int, setup: Setup, spec: ExecutorSpec
                 ) -> Iterator[tuple[int, Any]]:
    ray = _ray_session(spec.address)
    from ray.exceptions import RayTaskError, TaskCancelledError

    if not tasks:
        return
    remote = ray.remote(num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False)(_ray_call)
    run = f"{os.getpid()}-{next(_RUNS)}-{os.urandom(4).hex()}"
    prepare = ray.put((setup.initializer, setup.initargs))
    queue = iter(enumerate(tasks))
    pending: dict = {}

    def submit() -> None:
        for index, args in itertools.islice(queue, workers - len(pending)):
            pending[remote.remote(run, prepare, fn, tuple(args))] = index

    try:
        submit()
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for ref in finished:
                index = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except RayTaskError as exc:
                    cause = getattr(exc, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from None
                    raise
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.OutOfMemoryError, TaskCancelledError) as exc:
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                    raise WorkerLost(index, f"a Ray worker died {RAY_RETRIES + 1} times "
                                            f"({type(exc).__name__}: {first[:120]})") from None
                yield index, result
            submit()
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
