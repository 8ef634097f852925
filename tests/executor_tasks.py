"""Tasks for the executor tests (importable by local and Ray workers)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from momworld.data.scene_io import atomic_write_bytes

_PREPARED: dict = {}


def prepare(salt: str) -> None:
    _PREPARED["salt"] = salt


def write_square(folder: str, k: int) -> dict:
    """Write `k`'s square (and what the worker was prepared with) to `folder/k.json`."""
    record = {"k": k, "square": k * k, "salt": _PREPARED.get("salt", ""),
              "omp": os.environ.get("OMP_NUM_THREADS")}
    atomic_write_bytes(Path(folder) / f"{k:03d}.json", json.dumps(record).encode())
    return record


def die_once(folder: str, marker: str, k: int) -> dict:
    """Like `write_square`, but the first attempt at k == 1 kills its worker process."""
    if k == 1 and not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os._exit(1)
    return write_square(folder, k)


def fail_on(folder: str, bad: int, k: int) -> dict:
    if k == bad:
        raise ValueError(f"task {k} refuses")
    return write_square(folder, k)


def blas_threads(_: int) -> int:
    from threadpoolctl import threadpool_info

    return max((p["num_threads"] for p in threadpool_info()), default=1)



def _steady_planner(kill: bool):
    import numpy as np

    from momworld.sim.planners import DrivePlanner

    class Steady(DrivePlanner):
        """8 m/s straight on; with `kill`, its first plan on route 01 kills its worker
        process (once per marker folder `$RAY_TEST_DIR`: Ray's retry drives the route)."""

        name = "steady"

        def plan(self, observer, ego):
            if kill and observer.scene_id.endswith("01"):
                marker = Path(os.environ["RAY_TEST_DIR"]) / "drive-route-01"
                if not marker.exists():
                    marker.write_text(str(os.getpid()))
                    os._exit(1)
            t = 0.5 * np.arange(1, 13)
            return np.stack([8.0 * t, 0 * t, 0 * t], -1), 0.5

    return Steady()


def steady() -> object:
    return _steady_planner(kill=False)


def steady_dies_once() -> object:
    return _steady_planner(kill=True)


def scorer_dies_mid_write(scene, t, vocab, interval, marker: str = ""):
    """`pdm_subscores`; the first call in a process while `marker` does not exist makes that
    process die inside its next atomic write, after the temporary file is written and before
    its rename (the shard's scores): what a worker killed mid-write leaves."""
    from momworld.data.target_build import pdm_subscores

    if marker and not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))

        def die(_fd):
            os._exit(1)

        os.fsync = die  # this process only; `atomic_write_bytes` syncs before it renames
    return pdm_subscores(scene, t, vocab, interval)
