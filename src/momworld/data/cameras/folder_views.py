"""Render and store the surround views of a data folder's scenes (`momworld generate --cameras`).

`store_folder_views(folder, rig, interval)` writes the rig as the folder's `cameras.json`,
renders every scene of the manifest whose views file is missing, damaged, or made with another
rig or interval, and records each file (path and sha256) in the manifest as it finishes: an
interrupted run re-run with the same arguments renders only what is left. Scenes render in
parallel on the executor (`momworld.executor`: the local pool or Ray, one scene a chunk; pure
numpy / PIL, no threads inside); the manifest is the same whichever ran them, in any order.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from momworld.data.cameras.rig import RIG_FILE, CameraRig, folder_rig, write_rig
from momworld.data.cameras.store import (StoredViews, ViewsFileError, rig_json,
                                         stored_steps, views_file, write_scene_views)
from momworld.data.errors import DataError
from momworld.data.integrity import verified_bytes, verify_scene_file
from momworld.data.manifest import SceneEntry, read_manifest, write_manifest
from momworld.data.sampling import read_scene_header
from momworld.data.scene_io import remove_orphaned_temporaries, scene_from_bytes
from momworld.executor import ExecutorSpec, Setup, WorkerLost, run_tasks

__all__ = ["ViewsError", "ViewsTask", "check_folder_rig", "store_folder_views"]


class ViewsError(ValueError):
    """The folder's views cannot be made (another rig is stored, a scene file is damaged)."""


@dataclass(frozen=True)
class ViewsTask:
    folder: str
    entry: SceneEntry
    rig: dict
    interval: float


def _render(task: ViewsTask) -> tuple[SceneEntry | None, str]:
    """(updated entry, "") or (None, error line); never raises. A temporary of the views file
    that an earlier, killed attempt left is removed first."""
    entry, folder = task.entry, Path(task.folder)
    try:
        target = views_file(entry.scene_id)
        remove_orphaned_temporaries(folder / target)
        path = folder / entry.file
        scene = scene_from_bytes(verified_bytes(path, entry.sha256), path)
        sha = write_scene_views(scene, folder / target, CameraRig.from_dict(task.rig),
                                task.interval)
    except Exception as exc:  # noqa: BLE001  (reported to the caller, never silent)
        return None, f"{entry.scene_id}: {type(exc).__name__}: {exc}"
    return replace(entry, views=target, views_sha256=sha), ""


def _up_to_date(folder: Path, entry: SceneEntry, rig: CameraRig, interval: float) -> bool:
    """The entry's views file is intact (its manifest sha256), of `rig`, every `interval` s."""
    if not entry.views or entry.views != views_file(entry.scene_id):
        return False
    try:
        verify_scene_file(folder / entry.views, entry.views_sha256)
        stored = StoredViews(folder / entry.views)
    except (DataError, ViewsFileError):
        return False
    try:
        dt = read_scene_header(folder / entry.file)[0]
        wanted = stored_steps(entry.frames, dt, interval)
        return stored.matches(rig) and np.array_equal(stored.steps, wanted)
    finally:
        stored.close()


def check_folder_rig(folder: str | Path, rig: CameraRig) -> None:
    """Raise `ViewsError` when `folder` already stores another rig (nothing is written)."""
    folder = Path(folder)
    if (folder / RIG_FILE).is_file():
        try:
            stored = folder_rig(folder)
        except ValueError as exc:
            raise ViewsError(str(exc)) from None
        if rig_json(stored) != rig_json(rig):
            h, w = stored.image_size
            raise ViewsError(f"{folder / RIG_FILE}: the folder's views are of another rig "
                             f"({len(stored.cameras)} cameras, {h}x{w}); use that size "
                             "(--camera-size) or another --out")


def store_folder_views(folder: str | Path, rig: CameraRig, interval: float = 0.5,
                       workers: int = 1, manifest_folder: str | Path | None = None,
                       on_plan: Callable[[int], None] | None = None,
                       on_scene: Callable[[str], None] | None = None,
                       executor: ExecutorSpec | str | None = None) -> tuple[int, int]:
    """Render the missing views of the scenes listed in `manifest_folder`'s manifest (default
    `folder`) on `executor` ('local' default, 'ray', 'auto'); returns (rendered, already
    there). Raises `ViewsError` naming the first scene that failed (the others are kept)."""
    folder = Path(folder)
    own = Path(manifest_folder) if manifest_folder is not None else folder
    stored_steps(1, 1.0, interval)  # the interval is checked before anything is written
    check_folder_rig(folder, rig)
    write_rig(folder, rig)
    manifest = read_manifest(own)
    todo = [e for e in manifest.scenes if not _up_to_date(folder, e, rig, interval)]
    if on_plan is not None:
        on_plan(len(todo))
    by_id = {e.scene_id: i for i, e in enumerate(manifest.scenes)}
    errors: list[str] = []

    def finish(result: tuple[SceneEntry | None, str], scene_id: str) -> None:
        entry, error = result
        if entry is None:
            errors.append(error)
        else:
            manifest.scenes[by_id[entry.scene_id]] = entry
            write_manifest(own, manifest)
        if on_scene is not None:
            on_scene(scene_id)

    tasks = [ViewsTask(str(folder), e, rig.to_dict(), interval) for e in todo]
    executor = ExecutorSpec.of(executor)
    if executor.in_process(workers if len(tasks) > 1 else 1):
        for task in tasks:
            finish(_render(task), task.entry.scene_id)
    elif tasks:
        setup = Setup(context="forkserver", preload=("momworld.data.cameras.folder_views",))
        try:
            with run_tasks(_render, [(t,) for t in tasks], workers, executor, setup) as done:
                for i, result in done:
                    finish(result, tasks[i].entry.scene_id)
        except WorkerLost as exc:
            raise ViewsError(f"{exc} while rendering {tasks[exc.index].entry.scene_id}; "
                             "finished views are kept: re-run the same command") from None
    if errors:
        raise ViewsError(f"{len(errors)} scene view file(s) failed, first: {errors[0]} (the "
                         "others are kept; re-run to retry)")
    return len(todo), len(manifest.scenes) - len(todo)
