"""Worker pools whose processes die with the run that started them, and stop on Ctrl-C.

A pool's workers must not outlive a run killed with SIGKILL: they would go on writing into a
folder nobody watches, and keep the pool's helpers alive (a fork server and multiprocessing's
resource tracker each live as long as some process holds their pipe). Every worker of a
`worker_pool`

- asks Linux for SIGKILL when its parent dies (`prctl(PR_SET_PDEATHSIG)`): this covers spawned
  workers, whose parent is the run, and fork-server workers when the fork server goes;
- watches the run's process in a daemon thread and exits within `WATCH_SECONDS` when it is
  gone: this covers fork-server workers (their parent is the fork server, which waits for
  them) and systems without prctl.

With the workers gone, the fork server and the resource tracker read the end of their pipes and
exit. When the run itself stops with an exception (Ctrl-C's KeyboardInterrupt included), the
pool's workers are terminated at once instead of finishing the work they hold.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

__all__ = ["WATCH_SECONDS", "die_with_parent", "guard_worker", "process_alive", "worker_pool"]

WATCH_SECONDS = 0.25  # how often a worker looks for its run
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def process_alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, killed but not yet reaped, counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            state = fh.read().rsplit(b")", 1)[1].split()[0]
        return state not in (b"Z", b"X")
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True


def _load_prctl():
    """libc's prctl, looked up once at import (not in a child between fork and exec)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()


def die_with_parent() -> None:
    """SIGKILL this process when its parent dies (Linux only; elsewhere a no-op). Also a
    `preexec_fn` for tools run with `subprocess`."""
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


def _watch(run_pid: int, parent_pid: int) -> None:
    while process_alive(run_pid) and os.getppid() == parent_pid:
        time.sleep(WATCH_SECONDS)
    os._exit(1)  # no cleanup: the run that would read our results is gone


def guard_worker(run_pid: int) -> None:
    """In a worker process: exit when process `run_pid` (the run) or this process's parent
    dies. Call first thing in the worker (a pool initializer)."""
    parent = os.getppid()
    die_with_parent()
    if not process_alive(run_pid) or os.getppid() != parent:  # died before prctl took hold
        os._exit(1)
    threading.Thread(target=_watch, args=(run_pid, parent), name="run-watchdog",
                     daemon=True).start()


def _initialize(run_pid: int, initializer: Callable[..., Any] | None,
                initargs: tuple) -> None:
    guard_worker(run_pid)
    if initializer is not None:
        initializer(*initargs)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Kill the pool's workers now and drop the work not started."""
    stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if stop is not None:
        stop()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


@contextmanager
def worker_pool(workers: int, context, initializer: Callable[..., Any] | None = None,
                initargs: tuple = ()) -> Iterator[ProcessPoolExecutor]:
    """A `ProcessPoolExecutor` of `workers` processes from the multiprocessing `context`
    whose workers die with this process (see the module's docstring); `initializer(*initargs)`
    runs in each worker after the guard. On an exception in the block (KeyboardInterrupt
    included) the workers are terminated at once; otherwise the pool is shut down normally."""
    pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_initialize,
                               initargs=(os.getpid(), initializer, initargs))
    try:
        yield pool
    except BaseException:
        _terminate(pool)
        raise
    pool.shutdown(wait=True)
