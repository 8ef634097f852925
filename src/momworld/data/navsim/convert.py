"""Convert OpenScene logs + nuPlan maps into a momworld data folder, one scene per navsim token.

Input: LOGS/<log name>.pkl (OpenScene `meta_datas` pickles, `logs`), MAPS/<location>/<version>/
map.gpkg (nuPlan maps v1.0), and a navsim scene filter (`filters`). Output, like `generate`:
    scenes/<token>.npz         one file per navsim scene (`momworld.data.scene_io`)
    manifest.json              arguments, one entry per scene (sha256, split = filter name)
    shards/shard-i-of-n/       a shard's own manifest, merged into manifest.json

Work is split by log: log i of the name-sorted logs belongs to shard i mod n and one worker
converts a whole log (its pickle is read once); each worker reads a city map on first use and
keeps it. A re-run with the same arguments skips the scenes whose file hash matches.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import time
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from momworld.data.manifest import (MANIFEST_NAME, Manifest, ManifestError, SceneEntry,
                                    read_manifest, write_manifest)
from momworld.data.navsim.filters import SceneFilter, select_scenes
from momworld.data.navsim.logs import NavsimError, read_log
from momworld.data.process_guard import worker_pool
from momworld.data.scene_io import save_scene

__all__ = ["ConvertConfig", "ConvertSummary", "NavsimError", "convert"]

_MAPS: dict = {}  # a worker's city maps, by location


@dataclass(frozen=True)
class ConvertConfig:
    logs: Path
    maps: Path
    out: Path
    scene_filter: SceneFilter = field(default_factory=SceneFilter)
    workers: int = 2
    hz: int = 2  # 2: the logged frames; 10: resampled for the 0.1 s presets
    shard: tuple[int, int] = (0, 1)

    def check(self) -> None:
        if self.hz not in (2, 10):
            raise NavsimError(f"--hz {self.hz}: expected 2 (the logs) or 10 (resampled)")
        if self.workers < 1:
            raise NavsimError(f"--workers must be at least 1, got {self.workers}")
        for option, folder in (("--logs", self.logs), ("--maps", self.maps)):
            if not Path(folder).is_dir():
                raise NavsimError(f"{option} {folder}: no such folder")

    def arguments(self) -> dict:
        return {"source": "navsim", "hz": self.hz, **self.scene_filter.arguments()}

    @property
    def own_folder(self) -> Path:
        index, count = self.shard
        return self.out if count == 1 else self.out / "shards" / f"shard-{index}-of-{count}"

    def log_files(self) -> list[Path]:
        """The logs of the filter (all of LOGS without `log_names`), name-sorted; a listed log
        that is not there is an error."""
        found = {p.name.removesuffix(".pkl"): p for p in Path(self.logs).glob("*.pkl")}
        names = self.scene_filter.log_names
        if names is None:
            return [found[n] for n in sorted(found)]
        missing = sorted(set(names) - set(found))
        if missing:
            raise NavsimError(f"{Path(self.logs) / (missing[0] + '.pkl')}: no such log file "
                              f"({len(missing)} logs of {self.scene_filter.source} missing)")
        return [found[n] for n in sorted(set(names))]


@dataclass
class ConvertSummary:
    scenes: int = 0
    skipped: int = 0
    frames: int = 0
    logs: int = 0
    seconds: float = 0.0
    unmatched_tokens: int = 0  # filter tokens in none of the logs (known for a whole run)

    @property
    def scenes_per_minute(self) -> float:
        return 60.0 * self.scenes / max(self.seconds, 1e-9)

    def line(self) -> str:
        missing = (f"; {self.unmatched_tokens} of the filter's tokens are in none of the logs"
                   if self.unmatched_tokens else "")
        return (f"{self.scenes} scenes converted ({self.skipped} already there) from "
                f"{self.logs} logs, {self.frames} frames in {self.seconds:.1f} s = "
                f"{self.scenes_per_minute:,.1f} scenes/min{missing}")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _previous(config: ConvertConfig) -> dict[str, SceneEntry]:
    entries: dict[str, SceneEntry] = {}
    for folder in dict.fromkeys((config.out, config.own_folder)):
        if not (folder / MANIFEST_NAME).is_file():
            continue
        try:
            manifest = read_manifest(folder)
        except ManifestError as exc:
            raise NavsimError(str(exc)) from None
        if manifest.arguments != config.arguments():
            raise NavsimError(f"{config.out} holds scenes made with other arguments "
                              f"({manifest.arguments}): use another --out")
        for entry in manifest.scenes:
            file = config.out / entry.file
            if file.is_file() and _sha256(file) == entry.sha256:
                entries[entry.scene_id] = entry
    return entries


def _map_index(maps: Path, location: str):
    from momworld.data.navsim.gpkg_read import find_map_file, read_nuplan_map
    from momworld.data.navsim.map_crop import MapIndex

    if location not in _MAPS:
        _MAPS[location] = MapIndex.build(read_nuplan_map(find_map_file(maps, location), location))
    return _MAPS[location]


def convert_log(path: Path, maps: Path, out: Path, scene_filter: SceneFilter,
                done: frozenset[str], hz: int = 2) -> list[SceneEntry]:
    """Every selected scene of one log not in `done`: built, checked, then written."""
    from momworld.data.navsim.resample import resample_scene
    from momworld.data.navsim.scene import build_scene

    log = read_log(path)
    windows = [(t, s) for t, s in select_scenes(log.frames, scene_filter).windows
               if t not in done]
    scenes = []
    for _token, start in windows:
        frames = log.frames[start: start + scene_filter.num_frames]
        try:
            index = _map_index(maps, str(frames[0]["map_location"]))
        except NavsimError as exc:
            raise NavsimError(f"{path}: {exc}") from None
        scene = build_scene(frames, index, scene_filter.num_history_frames, str(path))
        scenes.append(resample_scene(scene, hz // 2))
    entries = []
    for scene in scenes:  # all of the log's scenes are valid before the first file is written
        file = f"scenes/{scene.metadata.scene_id}.npz"
        data = save_scene(scene, out / file)
        entries.append(SceneEntry(scene_id=scene.metadata.scene_id, file=file,
                                  network=scene.metadata.network, frames=scene.num_steps,
                                  sha256=hashlib.sha256(data).hexdigest(),
                                  agents_per_frame=float(scene.agents.valid.sum()
                                                         / max(scene.num_steps, 1)),
                                  split=scene_filter.dataset_split))
    return entries


def _run(logs: list[Path], config: ConvertConfig, done: frozenset[str],
         on_entries: Callable[[list[SceneEntry]], None]) -> None:
    args = (Path(config.maps), Path(config.out), config.scene_filter, done, config.hz)
    if config.workers == 1 or len(logs) <= 1:
        for path in logs:
            on_entries(convert_log(path, *args))
        return
    with worker_pool(min(config.workers, len(logs)), multiprocessing.get_context("fork")) as pool:
        pending = {pool.submit(convert_log, path, *args): path for path in logs}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                path = pending.pop(future)
                try:
                    on_entries(future.result())
                except BrokenProcessPool:
                    raise NavsimError(f"a worker died while converting {path}; finished "
                                      "scenes are kept: re-run the same command") from None


def convert(config: ConvertConfig, on_log: Callable[[int], None] | None = None,
            on_plan: Callable[[int], None] | None = None) -> ConvertSummary:
    """Convert the missing scenes of this shard's logs; raises `NavsimError` (one line)."""
    from momworld.data.sumo.generate import GenerateError, merge_shards

    start = time.perf_counter()
    config.check()
    done = _previous(config)
    index, count = config.shard
    logs = [p for i, p in enumerate(config.log_files()) if i % count == index]
    config.out.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(arguments=config.arguments(), scenes=list(done.values()))
    write_manifest(config.own_folder, manifest)
    summary = ConvertSummary(skipped=len(done))
    if on_plan is not None:
        on_plan(len(logs))

    def on_entries(entries: list[SceneEntry]) -> None:
        manifest.scenes.extend(entries)
        write_manifest(config.own_folder, manifest)
        summary.scenes += len(entries)
        summary.frames += sum(e.frames for e in entries)
        summary.logs += 1
        if on_log is not None:
            on_log(summary.logs)

    try:
        _run(logs, config, frozenset(done), on_entries)
    finally:
        _MAPS.clear()
    if count > 1:
        try:
            merge_shards(config.out)
        except GenerateError as exc:
            raise NavsimError(str(exc)) from None
    elif config.scene_filter.tokens is not None:  # navsim drops such tokens silently
        found = {e.scene_id for e in manifest.scenes}
        summary.unmatched_tokens = len(config.scene_filter.tokens - found)
    summary.seconds = time.perf_counter() - start
    return summary
