"""Generate a data folder of SUMO scenes: parallel, sharded, resumable.

Layout of DIR:
    networks/<name>.net.xml   the networks (procedural ones built once, user files copied)
    scenes/<scene_id>.npz     one file per scene (`momworld.data.scene_io`)
    manifest.json             format version, arguments, one entry per finished scene

Scene i (0 <= i < scenes) runs on network i mod K with seed drawn from (seed, i), so any
subset of scenes can be made anywhere. `shard=(i, n)` makes the scenes with index mod n == i;
a shard records its scenes in `shards/shard-<i>-of-<n>/manifest.json` (file paths relative to
DIR) and then merges every shard manifest present into `manifest.json` (to gather shards made on other machines, copy their folders
together and call `merge_shards`). The manifest is rewritten after each scene, so an
interrupted run re-run with the same arguments skips the scenes whose file hash matches.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from momworld.data.manifest import (MANIFEST_NAME, Manifest, ManifestError, SceneEntry,
                                    read_manifest, write_manifest)
from momworld.data.scene_io import remove_orphaned_temporaries
from momworld.data.sumo.logger import SceneRequest
from momworld.data.sumo.mapping import read_map
from momworld.data.sumo.networks import (KINDS, NetworkError, NetworkSpec, build_network,
                                         draw_network_specs, user_network_spec)
from momworld.data.sumo.traffic import NoRouteError, TrafficConfig, choose_ego_route
from momworld.data.sumo.worker import SceneTask, TaskResult, run_task
from momworld.executor import ExecutorSpec, Setup, WorkerLost, run_tasks

__all__ = ["GenerateConfig", "GenerateError", "GenerateSummary", "generate", "merge_shards",
           "scene_seed"]


class GenerateError(ValueError):
    """Bad generation input or a failed scene; the message is one line naming the problem."""


@dataclass(frozen=True)
class GenerateConfig:
    """Arguments of `momworld generate` (see the CLI for their meaning)."""

    out: Path
    scenes: int
    seconds: float = 30.0
    seed: int = 0
    workers: int = 2
    shard: tuple[int, int] = (0, 1)
    nets: tuple[str, ...] = ()
    networks: int = 4
    kinds: tuple[str, ...] = KINDS
    density: float = 400.0
    pedestrians: bool = False
    warmup: float = 20.0
    sumo_args: tuple[str, ...] = ()
    standing: float = 0.0  # share of scenes whose ego starts standing (`standing_hold`)
    standing_max_hold: float = 6.0  # such an ego stands uniform [0, this] s, then pulls away
    executor: ExecutorSpec = ExecutorSpec()  # where the scenes run (not in the arguments)

    def __post_init__(self) -> None:
        if self.scenes < 1:
            raise GenerateError(f"--scenes must be at least 1, got {self.scenes}")
        if self.seconds < 1.0:
            raise GenerateError(f"--seconds must be at least 1, got {self.seconds}")
        if self.workers < 1:
            raise GenerateError(f"--workers must be at least 1, got {self.workers}")
        index, count = self.shard
        if count < 1 or not 0 <= index < count:
            raise GenerateError(f"--shard must be i/n with 0 <= i < n, got {index}/{count}")
        if not self.nets and self.networks < 1:
            raise GenerateError("nothing to drive on: give --networks >= 1 or --net FILE")
        bad = [k for k in self.kinds if k not in KINDS]
        if bad or not self.kinds:
            raise GenerateError(f"--kinds: unknown kind {bad[0] if bad else '(none)'!r}; "
                                f"choose from {','.join(KINDS)}")
        if self.density <= 0:
            raise GenerateError(f"--density must be positive, got {self.density}")
        if not 0.0 <= self.standing <= 1.0:
            raise GenerateError(f"--standing must be a share in [0, 1], got {self.standing}")
        if self.standing > 0 and not 0.0 <= self.standing_max_hold < self.seconds:
            raise GenerateError(f"--standing-hold must be in [0, --seconds), got "
                                f"{self.standing_max_hold}")

    def arguments(self, net_hashes: list[str]) -> dict:
        """What determines the folder's content (not workers or shard)."""
        return {"scenes": self.scenes, "seconds": self.seconds, "seed": self.seed,
                "nets": [f"{Path(n).name}:{h[:16]}" for n, h in zip(self.nets, net_hashes)],
                "networks": self.networks, "kinds": list(self.kinds), "density": self.density,
                "pedestrians": self.pedestrians, "warmup": self.warmup,
                "sumo_args": list(self.sumo_args),
                # only when used, so folders made before the option keep their arguments
                **({"standing": self.standing, "standing_hold": self.standing_max_hold}
                   if self.standing > 0 else {})}


@dataclass
class GenerateSummary:
    scenes: int = 0
    skipped: int = 0
    frames: int = 0
    seconds: float = 0.0
    agents_per_frame: float = 0.0
    failed: list[str] = field(default_factory=list)

    @property
    def frames_per_minute(self) -> float:
        return 60.0 * self.frames / max(self.seconds, 1e-9)

    def line(self) -> str:
        return (f"{self.scenes} scenes made ({self.skipped} already there), {self.frames} frames "
                f"in {self.seconds:.1f} s = {self.frames_per_minute:,.0f} frames/min, "
                f"{self.agents_per_frame:.1f} agents per frame")


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene `index` of a run with `seed` (independent of sharding)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def standing_hold(config: GenerateConfig, seed: int) -> float | None:
    """Seconds the ego of the scene with `seed` stands at its start (uniform in [0,
    `standing_max_hold`]) for a share `standing` of the scenes; None: it departs at speed."""
    if config.standing <= 0:
        return None
    pick, hold = np.random.default_rng([seed, 7_919]).random(2)
    return float(hold * config.standing_max_hold) if pick < config.standing else None


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _networks(config: GenerateConfig) -> tuple[list[NetworkSpec], list[Path], list[str]]:
    """Specs and built files; every network checked for a drivable route."""
    try:
        specs = [user_network_spec(n) for n in config.nets]
    except NetworkError as exc:
        raise GenerateError(str(exc)) from exc
    hashes = [_sha256(Path(s.source)) for s in specs]
    if not config.nets or config.networks > 0:
        specs += draw_network_specs(config.networks, config.kinds, config.seed,
                                    config.pedestrians)
    files = []
    for spec in specs:
        label = spec.source or spec.name
        try:
            sumo_map = read_map(spec.source or build_network(spec, config.out / "networks"),
                                spec.name)
            choose_ego_route(sumo_map, np.random.default_rng(0), 0.0, tries=200)
        except NoRouteError as exc:
            raise GenerateError(f"{label}: no drivable route ({exc})") from exc
        except NetworkError as exc:
            raise GenerateError(str(exc)) from exc
        files.append(build_network(spec, config.out / "networks"))
    return specs, files, hashes


def _previous(config: GenerateConfig, own: Path, arguments: dict) -> dict[str, SceneEntry]:
    """Entries of earlier runs into this folder whose files are intact."""
    entries: dict[str, SceneEntry] = {}
    for path in (config.out / MANIFEST_NAME, own):
        if not path.is_file():
            continue
        try:
            manifest = read_manifest(path.parent)
        except ManifestError as exc:
            raise GenerateError(f"{config.out}: {exc}") from exc
        if manifest.arguments != arguments:
            diff = sorted(k for k in arguments if manifest.arguments.get(k) != arguments[k])
            raise GenerateError(f"{config.out} holds scenes made with other arguments "
                                f"({', '.join(diff) or 'unknown'} differ): use another --out")
        for entry in manifest.scenes:
            file = config.out / entry.file
            if file.is_file() and _sha256(file) == entry.sha256:
                entries[entry.scene_id] = entry
    return entries


def _own_manifest_folder(config: GenerateConfig) -> Path:
    index, count = config.shard
    return config.out if count == 1 else config.out / "shards" / f"shard-{index}-of-{count}"


def merge_shards(folder: str | Path) -> Manifest:
    """Merge `folder/shards/*/manifest.json` (and an existing `manifest.json`) into
    `folder/manifest.json`; all must share the same arguments."""
    folder = Path(folder)
    parts = [p.parent for p in sorted((folder / "shards").glob("shard-*/" + MANIFEST_NAME))]
    if (folder / MANIFEST_NAME).is_file():
        parts.insert(0, folder)
    if not parts:
        raise GenerateError(f"{folder}: no manifest or shard manifests to merge")
    try:
        manifests = [read_manifest(p) for p in parts]
    except ManifestError as exc:
        raise GenerateError(str(exc)) from exc
    arguments = manifests[0].arguments
    for part, manifest in zip(parts, manifests):
        if manifest.arguments != arguments:
            raise GenerateError(f"{part}: made with other arguments than {parts[0]}; "
                                "only shards of one run can be merged")
    entries = {e.scene_id: e for m in manifests for e in m.scenes}
    merged = Manifest(arguments=arguments, scenes=list(entries.values()))
    write_manifest(folder, merged)
    return merged


def _tasks(config: GenerateConfig, specs: list[NetworkSpec], files: list[Path],
           done: dict[str, SceneEntry]) -> list[SceneTask]:
    index, count = config.shard
    traffic = TrafficConfig(density=config.density, pedestrians=config.pedestrians)
    tasks = []
    for i in range(index, config.scenes, count):
        scene_id = f"scene-{i:06d}"
        if scene_id in done:
            continue
        k = i % len(specs)
        seed = scene_seed(config.seed, i)
        hold = standing_hold(config, seed)
        extra = {"index": i} if hold is None else {"index": i, "standing_hold": hold}
        request = SceneRequest(scene_id, specs[k].name, str(files[k].resolve()), seed,
                               config.seconds, config.warmup, traffic,
                               sumo_args=config.sumo_args, extra=extra, standing_hold=hold)
        tasks.append(SceneTask(request, str(config.out), f"scenes/{scene_id}.npz"))
    return tasks


def _run_pool(tasks: list[SceneTask], workers: int, on_result: Callable[[TaskResult], None],
              executor: ExecutorSpec) -> None:
    """Run tasks on the executor: locally in worker processes forked from a clean fork server
    (which imports the worker module once, and never libsumo's simulation), or as Ray tasks;
    a SUMO start failure stops the run. The workers die with this process, and an
    interruption (Ctrl-C) stops them at once."""
    setup = Setup(context="forkserver", preload=("momworld.data.sumo.worker",))
    try:
        with run_tasks(run_task, [(t,) for t in tasks], workers, executor, setup) as results:
            for _, result in results:
                on_result(result)
                if result.start_failure:
                    raise GenerateError(result.error)
    except WorkerLost as exc:
        raise GenerateError(
            f"{exc} while making {tasks[exc.index].request.scene_id}; finished scenes are "
            "kept: re-run the same command to resume") from None


def generate(config: GenerateConfig, on_scene: Callable[[TaskResult], None] | None = None,
             on_plan: Callable[[int], None] | None = None) -> GenerateSummary:
    """Make the folder's missing scenes; returns a summary. Raises `GenerateError`.

    on_plan(count) is called once with the number of scenes to make, on_scene per scene."""
    start = time.perf_counter()
    config.out.mkdir(parents=True, exist_ok=True)
    if (config.out / MANIFEST_NAME).is_file():  # a foreign version is refused before any work
        try:
            read_manifest(config.out)
        except ManifestError as exc:
            raise GenerateError(str(exc)) from exc
    specs, files, hashes = _networks(config)
    arguments = config.arguments(hashes)
    own_folder = _own_manifest_folder(config)
    done = _previous(config, own_folder / MANIFEST_NAME, arguments)
    index, count = config.shard
    mine = {k: e for k, e in done.items() if int(k.split("-")[-1]) % count == index}
    tasks = _tasks(config, specs, files, done)
    summary = GenerateSummary(skipped=len(mine))
    manifest = Manifest(arguments=arguments, scenes=list(mine.values()))
    remove_orphaned_temporaries(own_folder / MANIFEST_NAME)  # this run (shard) is its one writer
    write_manifest(own_folder, manifest)
    if on_plan is not None:
        on_plan(len(tasks))
    agent_frames = 0.0

    def on_result(result: TaskResult) -> None:
        nonlocal agent_frames
        if result.entry is not None:
            manifest.scenes.append(result.entry)
            write_manifest(own_folder, manifest)
            summary.scenes += 1
            summary.frames += result.entry.frames
            agent_frames += result.entry.agents_per_frame * result.entry.frames
        else:
            summary.failed.append(result.error)
        if on_scene is not None:
            on_scene(result)

    if tasks:
        _run_pool(tasks, config.workers, on_result, config.executor)
    if count > 1:
        merge_shards(config.out)
    summary.seconds = time.perf_counter() - start
    summary.agents_per_frame = agent_frames / max(summary.frames, 1)
    if summary.failed:
        raise GenerateError(f"{len(summary.failed)} scene(s) failed, first: {summary.failed[0]}"
                            " (the others are kept; re-run to retry)")
    return summary
