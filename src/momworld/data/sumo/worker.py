"""What a worker process does for one scene: simulate it, write its file, report back.

libsumo holds one simulation per process, so scenes run in worker processes (forked from
a fork server); each keeps the maps it has read. A failure comes back as a message naming the scene.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from momworld.data.manifest import SceneEntry
from momworld.data.scene_io import remove_orphaned_temporaries, save_scene
from momworld.data.sumo.logger import SceneError, SceneRequest, SumoStartError, log_scene
from momworld.data.sumo.mapping import SumoMap, read_map
from momworld.data.sumo.networks import NetworkError
from momworld.data.sumo.traffic import NoRouteError

__all__ = ["SceneTask", "TaskResult", "run_task"]

_MAPS: dict[str, SumoMap] = {}


@dataclass(frozen=True)
class SceneTask:
    """request: what to simulate; folder: the data folder; file: path relative to it."""

    request: SceneRequest
    folder: str
    file: str


@dataclass(frozen=True)
class TaskResult:
    """entry on success; otherwise error (one line) and whether SUMO could not even start."""

    scene_id: str
    entry: SceneEntry | None = None
    error: str = ""
    start_failure: bool = False


def _map(net_file: str, name: str) -> SumoMap:
    if net_file not in _MAPS:
        _MAPS[net_file] = read_map(net_file, name)
    return _MAPS[net_file]


def run_task(task: SceneTask) -> TaskResult:
    """Simulate one scene and write `folder/file` atomically (never raises); a temporary of
    that file an earlier, killed attempt left is removed first."""
    req = task.request
    try:
        remove_orphaned_temporaries(Path(task.folder) / task.file)
        scene = log_scene(_map(req.net_file, req.network), req)
        data = save_scene(scene, Path(task.folder) / task.file)
    except SumoStartError as exc:
        return TaskResult(req.scene_id, error=f"{req.scene_id}: {exc}", start_failure=True)
    except (SceneError, NetworkError, NoRouteError) as exc:
        return TaskResult(req.scene_id, error=f"{req.scene_id}: {exc}")
    except Exception as exc:  # noqa: BLE001  (reported, never silent)
        return TaskResult(req.scene_id, error=f"{req.scene_id}: {type(exc).__name__}: {exc}")
    per_frame = float(scene.agents.valid.sum(axis=1).mean()) if scene.num_steps else 0.0
    entry = SceneEntry(req.scene_id, task.file, req.network, scene.num_steps,
                       hashlib.sha256(data).hexdigest(), int(req.seed), round(per_frame, 3))
    return TaskResult(req.scene_id, entry)
