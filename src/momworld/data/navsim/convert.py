"""Convert OpenScene logs + nuPlan maps into a momworld data folder, one scene per navsim token.

Input: LOGS/<log name>.pkl (OpenScene `meta_datas` pickles, `logs`), MAPS/<location>/<version>/
map.gpkg (nuPlan maps v1.0), and a navsim scene filter (`filters`). Output, like `generate`:
    scenes/<token>.npz         one file per navsim scene (`momworld.data.scene_io`)
    manifest.json              arguments, one entry per scene (sha256, split = filter name)
    shards/shard-i-of-n/       a shard's own manifest, merged into manifest.json

Work is split by log: log i of the name-sorted logs belongs to shard i mod n and one worker
converts a whole log (its pickle is read once); each worker reads a city map on first use and
keeps it. A re-run with the same arguments skips the scenes whose file hash matches.

Two-stage splits (navhard_two_stage): with `synthetic` (navsim's `synthetic_scene_pickles`
folder) the stage-two scenes are converted too, each with the log it belongs to (same shard),
named by its `initial_token`. `extra["two_stage"]` says per scene: `stage` (1 or 2); for stage
two the stage-one scene it continues (`stage_one_token`, from the split's
`reactive_all_mapping` when given, else navsim's `corresponding_original_initial_token`), its
`role` ("now": the pair at t = 4 s continuing the scene at 0 s; "previous": 3.5 s after -0.5 s),
its pair `partner`, `start_rear_axle` (x, y in the map frame: where navsim measures the
distance to the stage-one plan's endpoint) and `sigma2` = 0.1 m^2; for stage one its role and
`stage_two_tokens`. `two_stage.groups` and `metrics.pdm.two_stage_score` turn this into
navsim's weighting. The steps after a synthetic scene's last frame (nuPlan objects in the
pickle) are kept as `extra["extended_future"]` (agents and red connectors per 0.5 s step), not
as scene steps: no ego state is logged there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from momworld.data.conversion import (ConversionRun, previous_entries, run_jobs, shard_folder,
                                      write_scene)
from momworld.data.manifest import SceneEntry
from momworld.data.navsim.filters import SceneFilter, select_scenes
from momworld.data.navsim.logs import NavsimError, read_log

__all__ = ["ConvertConfig", "ConvertSummary", "NavsimError", "convert"]

_MAPS: dict = {}  # a worker's city maps, by location
NAVHARD_SIGMA2 = 0.1  # m^2, navsim's SceneAggregator


@dataclass(frozen=True)
class ConvertConfig:
    logs: Path
    maps: Path
    out: Path
    scene_filter: SceneFilter = field(default_factory=SceneFilter)
    workers: int = 2
    hz: int = 2  # 2: the logged frames; 10: resampled for the 0.1 s presets
    shard: tuple[int, int] = (0, 1)
    synthetic: Path | None = None  # navsim's synthetic_scene_pickles (two-stage splits)
    executor: object = "local"  # where the logs are converted (`momworld.executor`)

    def check(self) -> None:
        if self.hz not in (2, 10):
            raise NavsimError(f"--hz {self.hz}: expected 2 (the logs) or 10 (resampled)")
        if self.workers < 1:
            raise NavsimError(f"--workers must be at least 1, got {self.workers}")
        for option, folder in (("--logs", self.logs), ("--maps", self.maps)):
            if not Path(folder).is_dir():
                raise NavsimError(f"{option} {folder}: no such folder")
        two_stage = self.scene_filter.include_synthetic_scenes
        if two_stage and self.synthetic is None:
            raise NavsimError(f"--split {self.scene_filter.name} has stage-two (synthetic) "
                              "scenes: give --synthetic-scenes (navsim's synthetic_scene_pickles)")
        if self.synthetic is not None and not two_stage:
            raise NavsimError(f"--synthetic-scenes: --split {self.scene_filter.name} does not "
                              "include synthetic scenes (include_synthetic_scenes: true)")
        if self.synthetic is not None and not Path(self.synthetic).is_dir():
            raise NavsimError(f"--synthetic-scenes {self.synthetic}: no such folder")

    def arguments(self) -> dict:
        return {"source": "navsim", "hz": self.hz, **self.scene_filter.arguments()}

    @property
    def own_folder(self) -> Path:
        return shard_folder(self.out, self.shard)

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
    stage_two: int = 0  # synthetic (navhard stage-two) scenes among `scenes`
    orphan_synthetic: int = 0  # synthetic scenes of logs outside this run

    @property
    def scenes_per_minute(self) -> float:
        return 60.0 * self.scenes / max(self.seconds, 1e-9)

    def line(self) -> str:
        missing = (f"; {self.unmatched_tokens} of the filter's tokens are in none of the logs"
                   if self.unmatched_tokens else "")
        two = f" ({self.stage_two} of them stage-two synthetic scenes)" if self.stage_two else ""
        orphans = (f"; {self.orphan_synthetic} synthetic scenes belong to logs outside --logs"
                   if self.orphan_synthetic else "")
        return (f"{self.scenes} scenes converted{two} ({self.skipped} already there) from "
                f"{self.logs} logs, {self.frames} frames in {self.seconds:.1f} s = "
                f"{self.scenes_per_minute:,.1f} scenes/min{missing}{orphans}")


def _map_index(maps: Path, location: str):
    from momworld.data.navsim.gpkg_read import find_map_file, read_nuplan_map
    from momworld.data.navsim.map_crop import MapIndex

    if location not in _MAPS:
        _MAPS[location] = MapIndex.build(read_nuplan_map(find_map_file(maps, location), location))
    return _MAPS[location]


def _stage_two(path: Path, maps: Path, scene_filter: SceneFilter, lidar2ego: dict, roles: dict,
               hz: int):
    """The momworld scene of one synthetic scene file."""
    from momworld.data.navsim.resample import resample_scene
    from momworld.data.navsim.scene import build_scene
    from momworld.data.navsim.synthetic import read_synthetic

    synthetic = read_synthetic(path, lidar2ego)
    meta = synthetic.metadata
    history = int(meta["num_history_frames"])
    try:
        index = _map_index(maps, str(meta["map_name"]))
    except NavsimError as exc:
        raise NavsimError(f"{path}: {exc}") from None
    scene = build_scene(synthetic.frames, index, history, str(path))
    token = synthetic.token
    role = roles.get(token, {})
    original = meta.get("corresponding_original_initial_token")
    current = synthetic.frames[history - 1]["ego2global_translation"]
    scene.metadata.extra.update(
        frame_type="synthetic", synthetic_scene_token=str(meta["scene_token"]),
        corresponding_original_scene=str(meta["corresponding_original_scene"]),
        extended_future=synthetic.extended.to_json(),
        two_stage={"stage": 2, "stage_one_token": role.get("stage_one_token", original),
                   "role": role.get("role"), "partner": role.get("partner"),
                   "start_rear_axle": [round(float(current[0]), 4),
                                       round(float(current[1]), 4)],
                   "sigma2": NAVHARD_SIGMA2,
                   "reactive": token in set(scene_filter.synthetic_tokens)})
    return resample_scene(scene, hz // 2)


def convert_log(path: Path, maps: Path, out: Path, scene_filter: SceneFilter,
                done: frozenset[str], hz: int = 2, synthetic: tuple = ()) -> list[SceneEntry]:
    """Every selected scene of one log (and, for a two-stage split, the selected synthetic
    scenes of that log: `synthetic` holds its (file, scene_metadata) pairs) not in `done`:
    built, checked, then written."""
    from momworld.data.navsim.resample import resample_scene
    from momworld.data.navsim.scene import build_scene
    from momworld.data.navsim.synthetic import select_synthetic

    log = read_log(path)
    selection = select_scenes(log.frames, scene_filter).windows
    two_stage = scene_filter.include_synthetic_scenes
    roles_one, roles_two = scene_filter.two_stage_roles() if two_stage else ({}, {})
    scenes = []
    for token, start in selection:
        if token in done:
            continue
        frames = log.frames[start: start + scene_filter.num_frames]
        try:
            index = _map_index(maps, str(frames[0]["map_location"]))
        except NavsimError as exc:
            raise NavsimError(f"{path}: {exc}") from None
        scene = build_scene(frames, index, scene_filter.num_history_frames, str(path))
        if two_stage:
            scene.metadata.extra.update(frame_type="original",
                                        two_stage={"stage": 1, **roles_one.get(token, {})})
        scenes.append(resample_scene(scene, hz // 2))
    if two_stage:
        finals = {str(log.frames[s + scene_filter.num_frames - 1]["token"]) for _, s in selection}
        mount = {k: log.frames[0][k] for k in ("lidar2ego_translation", "lidar2ego_rotation")
                 if k in log.frames[0]}
        for file, meta in select_synthetic(list(synthetic), scene_filter, finals):
            if str(meta["initial_token"]) not in done:
                scenes.append(_stage_two(file, maps, scene_filter, mount, roles_two, hz))
    # all of the log's scenes are valid before the first file is written
    return [write_scene(scene, out, scene_filter.dataset_split) for scene in scenes]


def convert(config: ConvertConfig, on_log: Callable[[int], None] | None = None,
            on_plan: Callable[[int], None] | None = None) -> ConvertSummary:
    """Convert the missing scenes of this shard's logs; raises `NavsimError` (one line)."""
    start = time.perf_counter()
    config.check()
    done = previous_entries(config.out, config.own_folder, config.arguments(), NavsimError)
    index, count = config.shard
    all_logs = config.log_files()
    logs = [p for i, p in enumerate(all_logs) if i % count == index]
    synthetic: dict = {}
    summary = ConvertSummary(skipped=len(done))
    if config.synthetic is not None:
        from momworld.data.navsim.synthetic import index_synthetic

        synthetic = index_synthetic(Path(config.synthetic))
        names = {p.name.removesuffix(".pkl") for p in all_logs}
        summary.orphan_synthetic = sum(len(v) for k, v in synthetic.items() if k not in names)
    run = ConversionRun(config.out, config.shard, config.arguments(), list(done.values()),
                        NavsimError)
    if on_plan is not None:
        on_plan(len(logs))

    def on_entries(entries: list[SceneEntry]) -> None:
        run.record(entries)
        summary.scenes += len(entries)
        summary.stage_two += sum(1 for e in entries if e.scene_id in stage_two_ids)
        summary.frames += sum(e.frames for e in entries)
        summary.logs += 1
        if on_log is not None:
            on_log(summary.logs)

    stage_two_ids = {str(m["initial_token"]) for v in synthetic.values() for _, m in v}
    args = (Path(config.maps), Path(config.out), config.scene_filter, frozenset(done), config.hz)
    jobs = [(path, *args, tuple(synthetic.get(path.name.removesuffix(".pkl"), ())))
            for path in logs]
    try:
        run_jobs(jobs, convert_log, config.workers, on_entries, NavsimError,
                 describe=lambda job: str(job[0]), executor=config.executor)
    finally:
        _MAPS.clear()
    run.finish()
    if count == 1 and config.scene_filter.tokens is not None:  # navsim drops such tokens
        found = {e.scene_id for e in run.manifest.scenes}
        summary.unmatched_tokens = len(config.scene_filter.tokens - found)
    summary.seconds = time.perf_counter() - start
    return summary
