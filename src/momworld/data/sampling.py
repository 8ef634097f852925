"""Which planning times a log yields, the temporal-validity flag, and the split by network.

A scene may carry its logged time stamps as `metadata.extra["step_times"]` (T floats, seconds);
without them the steps are taken to be exactly `metadata.dt` apart. A scene may also name the one
planning step it is for as `metadata.extra["sample_step"]` (a NAVSIM token's frame): it then
yields that step only, when its future fits the config, and no other.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from momworld.data.errors import REPAIR_HINT, DatasetError

__all__ = [
    "SAMPLE_STEP_KEY",
    "STEP_TIMES_KEY",
    "DatasetError",
    "history_valid",
    "scene_local_order",
    "interval_steps",
    "pinned_time",
    "planning_times",
    "read_scene_header",
    "split_networks",
    "steps_regular",
]

STEP_TIMES_KEY = "step_times"
SAMPLE_STEP_KEY = "sample_step"
# a step counts as regular when its duration is within this fraction of dt
_TOLERANCE = 0.25


def interval_steps(seconds: float, dt: float, name: str) -> int:
    """A config interval as a whole number of log steps; raises if it is not a multiple of dt."""
    steps = seconds / dt
    if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
        raise DatasetError(f"data.{name}={seconds} s is not a whole multiple of the scenes' "
                           f"time step {dt} s; choose a multiple of {dt}")
    return int(round(steps))


def steps_regular(step_times: np.ndarray | None, start: int, stop: int, dt: float) -> bool:
    """True when every step between log indices start and stop (inclusive) lasts dt
    (within 25 %). Without time stamps the log is regular by construction."""
    if step_times is None or stop <= start:
        return True
    gaps = np.diff(step_times[start: stop + 1])
    return bool(np.all(np.abs(gaps - dt) <= _TOLERANCE * dt))


def history_valid(time_index: int, offset_steps: int, dt: float,
                  step_times: np.ndarray | None = None) -> bool:
    """v_t of the paper's Eq. app_temporal_fallback for the history frame `offset_steps` before
    `time_index`: 0 at the scene's first frames (no predecessor), 0 when the predecessor is
    missing or any frame interval in between is broken (a dropped or stretched step), else 1."""
    previous = time_index - offset_steps
    if previous < 0:
        return False
    return steps_regular(step_times, previous, time_index, dt)


def planning_times(num_steps: int, sample_steps: int, future_steps: int, dt: float,
                   step_times: np.ndarray | None = None) -> np.ndarray:
    """Planning steps t = 0, s, 2s, ... whose whole future (t + future_steps) lies inside the
    log and is regularly timed; samples whose future leaves the log are skipped. (n,) int64."""
    last = num_steps - 1 - future_steps
    if last < 0:
        return np.zeros(0, np.int64)
    times = np.arange(0, last + 1, sample_steps, dtype=np.int64)
    if step_times is None:
        return times
    broken = np.abs(np.diff(step_times) - dt) > _TOLERANCE * dt  # (T-1,) step i -> i+1
    count = np.concatenate([[0], np.cumsum(broken)])  # broken steps before each index
    return times[count[times + future_steps] == count[times]]


def pinned_time(step: int, num_steps: int, future_steps: int, dt: float,
                step_times: np.ndarray | None = None) -> np.ndarray:
    """The scene's one planning step `step` when it is inside the log and its whole future
    (step + future_steps) is too and is regularly timed; else none. (0,) or (1,) int64."""
    if not 0 <= step <= num_steps - 1 - future_steps:
        return np.zeros(0, np.int64)
    if not steps_regular(step_times, step, step + future_steps, dt):
        return np.zeros(0, np.int64)
    return np.array([step], np.int64)


def split_networks(networks: list[str], val_fraction: float) -> tuple[list[str], list[str]]:
    """(train, val) network names; validation maps are never seen in training.

    From the sorted names, round(val_fraction x n) networks (at least one when there are >= 2
    networks and val_fraction > 0, never all) are taken evenly spread over the sorted list, so
    that procedural families named alike are not all sent to one side.
    """
    names = sorted(set(networks))
    n = len(names)
    if n < 2 or val_fraction <= 0:
        return names, []
    n_val = min(max(1, int(round(val_fraction * n))), n - 1)
    picks = {int((i + 0.5) * n / n_val) for i in range(n_val)}
    val = [names[i] for i in sorted(picks)]
    return [x for x in names if x not in val], val


def read_scene_header(path: str | Path) -> tuple[float, np.ndarray | None, int | None]:
    """(dt, step_times or None, sample_step or None) of a scene file, reading only its small
    metadata entry."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(bytes(z["meta_json"]).decode())
        md = meta["metadata"]
        dt = float(md["dt"])
        extra = md.get("extra", {})
        times = extra.get(STEP_TIMES_KEY)
        pinned = extra.get(SAMPLE_STEP_KEY)
        pinned = None if pinned is None else int(pinned)
    except (OSError, KeyError, ValueError, TypeError, EOFError, zipfile.BadZipFile,
            zlib.error) as exc:
        raise DatasetError(f"{path}: not a readable scene file ({exc}); {REPAIR_HINT}") from exc
    return dt, None if times is None else np.asarray(times, np.float64), pinned


def scene_local_order(scene_of_sample: np.ndarray, seed: int, block_scenes: int = 8
                      ) -> np.ndarray:
    """A shuffled order of all samples that keeps scene loading cheap: the scenes are shuffled,
    cut into blocks of `block_scenes`, and the samples of each block are shuffled together.
    With a scene cache of at least `block_scenes` every scene is loaded once per pass.

    scene_of_sample (n,) int scene index of each sample -> (n,) int64 permutation.
    """
    rng = np.random.default_rng(seed)
    scenes = np.unique(scene_of_sample)
    rank = np.empty(int(scenes.max(initial=-1)) + 1, np.int64)
    rank[rng.permutation(scenes)] = np.arange(len(scenes))
    block = rank[scene_of_sample] // max(1, block_scenes)  # (n,) block of each sample
    jitter = rng.random(len(scene_of_sample))
    return np.lexsort((jitter, block)).astype(np.int64)
