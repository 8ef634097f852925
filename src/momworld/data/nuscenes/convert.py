"""Convert a nuScenes download into a momworld data folder, through nuscenes-devkit.

Input: DATAROOT/VERSION/*.json (the 13 tables), DATAROOT/maps/*.png (the map records' rasters),
DATAROOT/maps/expansion/<location>.json (map expansion v1.3+). Output, like `generate`:
    scenes/<scene name>.npz    one file per scene (`momworld.data.scene_io`)
    manifest.json              arguments, one entry per scene (sha256, split)
    shards/shard-i-of-n/       a shard's own manifest, merged into manifest.json

What a scene holds (see `tracks`, `map_reader`, `scene` for the details):
- keyframes only, 2 Hz (dt 0.5 s; the real times are kept as step times);
- ego: the LIDAR_TOP origin with the vehicle's yaw from `ego_pose` (rear axle) and the lidar's
  calibrated offset. This is the point the ground-truth plans of UniAD / VAD / SparseDrive /
  MomAD follow (their future ego trajectory is the lidar origin of the future keyframes in the
  current lidar frame); momworld's ego frame is x forward, y left at that point with the
  vehicle's heading, so a plan's (x, y) here is the peers' (y, -x) in their lidar frame;
- the command: nuScenes-style, from the lateral offset of the 6 s (12 keyframe) future endpoint
  in the current ego frame, 2 m threshold (the last keyframe within the scene when the future
  is shorter), as PROTOCOLS.md section 1 states;
- agents: every `sample_annotation` track (one column per instance), global box centres,
  devkit `box_velocity` velocities, categories mapped by `tracks.agent_type`;
- map: lanes, connectors, junctions (intersection road segments) of the expansion within
  60 m of the ego's path; crossings, stop lines and drivable area as polygons in the metadata;
- traffic lights: nuScenes logs none; every connector is GREEN (no signal known) and the
  metadata says "traffic_lights": "unknown": red-light scores on these scenes mean nothing;
- split: the official one (`nuscenes.utils.splits`): mini_train / mini_val for v1.0-mini,
  train / val for v1.0-trainval, recorded per scene in the manifest.

Conversion runs in worker processes forked after the devkit loaded the tables and maps (they
share them copy-on-write); scene i of the name-sorted scenes belongs to shard i mod n; a re-run
with the same arguments skips the scenes whose file hash matches the manifest.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from momworld.data.conversion import (ConversionRun, previous_entries, run_jobs, shard_folder,
                                      write_scene)
from momworld.data.manifest import SceneEntry
from momworld.data.nuscenes.devkit import load_devkit, official_splits
from momworld.data.nuscenes.tables import NuScenesError
from momworld.executor import Setup

__all__ = ["VERSIONS", "ConvertConfig", "ConvertSummary", "NuScenesError", "convert"]

VERSIONS = ("v1.0-mini", "v1.0-trainval")
_STATE: dict = {}  # the loaded devkit objects, set before the workers are forked


@dataclass(frozen=True)
class ConvertConfig:
    dataroot: Path
    version: str
    out: Path
    workers: int = 2
    shard: tuple[int, int] = (0, 1)
    executor: object = "local"  # where the scenes are converted (`momworld.executor`)

    def check(self) -> None:
        if self.version not in VERSIONS:
            raise NuScenesError(f"--version {self.version}: expected one of {', '.join(VERSIONS)}")
        if self.workers < 1:
            raise NuScenesError(f"--workers must be at least 1, got {self.workers}")
        if not Path(self.dataroot).is_dir():
            raise NuScenesError(f"--dataroot {self.dataroot}: no such folder")

    def arguments(self) -> dict:
        return {"source": "nuscenes", "version": self.version, "keyframes_hz": 2}

    @property
    def own_folder(self) -> Path:
        return shard_folder(self.out, self.shard)


@dataclass
class ConvertSummary:
    scenes: int = 0
    skipped: int = 0
    frames: int = 0
    seconds: float = 0.0

    @property
    def scenes_per_minute(self) -> float:
        return 60.0 * self.scenes / max(self.seconds, 1e-9)

    def line(self) -> str:
        return (f"{self.scenes} scenes converted ({self.skipped} already there), {self.frames} "
                f"keyframes in {self.seconds:.1f} s = {self.scenes_per_minute:,.1f} scenes/min")


def _load_state(dataroot: str, version: str, out: str) -> None:
    """A worker's devkit tables: inherited from the run when forked, loaded once otherwise
    (a Ray worker, which gets the paths only)."""
    if _STATE.get("out") == Path(out):
        return
    nusc, maps = load_devkit(Path(dataroot), version)
    _STATE.update(nusc=nusc, maps=maps, out=Path(out), scenes={s["name"]: s for s in nusc.scene})


def _convert_one(name: str, split: str) -> SceneEntry:
    """Build and write one scene (in a worker, from the forked `_STATE`)."""
    from momworld.data.nuscenes.scene import build_scene

    nusc, maps, out = _STATE["nusc"], _STATE["maps"], _STATE["out"]
    record = _STATE["scenes"][name]
    location = nusc.get("log", record["log_token"])["location"]
    return write_scene(build_scene(nusc, maps[location], record, split), out, split)


def convert(config: ConvertConfig, on_scene: Callable[[str], None] | None = None,
            on_plan: Callable[[int], None] | None = None) -> ConvertSummary:
    """Convert the missing scenes of this shard; raises `NuScenesError` (one line, the file)."""
    start = time.perf_counter()
    config.check()
    done = previous_entries(config.out, config.own_folder, config.arguments(), NuScenesError)
    # (a foreign folder is refused before the devkit loads)
    nusc, maps = load_devkit(Path(config.dataroot), config.version)
    splits = official_splits(nusc, config.version)
    index, count = config.shard
    names = sorted(splits)
    mine = [n for i, n in enumerate(names) if i % count == index]
    todo = [(n, splits[n]) for n in mine if n not in done]
    _STATE.update(nusc=nusc, maps=maps, out=Path(config.out),
                  scenes={s["name"]: s for s in nusc.scene})
    run = ConversionRun(config.out, config.shard, config.arguments(),
                        [done[n] for n in mine if n in done], NuScenesError)
    summary = ConvertSummary(skipped=len(run.manifest.scenes))
    if on_plan is not None:
        on_plan(len(todo))

    def on_entry(entry: SceneEntry) -> None:
        run.record([entry])
        summary.scenes += 1
        summary.frames += entry.frames
        if on_scene is not None:
            on_scene(entry.scene_id)

    try:
        setup = Setup(context="fork", initializer=_load_state,
                      initargs=(str(config.dataroot), config.version, str(config.out)))
        run_jobs(todo, _convert_one, config.workers, on_entry, NuScenesError,
                 describe=lambda job: job[0], executor=config.executor, setup=setup)
    finally:
        _STATE.clear()
    run.finish()
    summary.seconds = time.perf_counter() - start
    return summary
