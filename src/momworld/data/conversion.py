"""The run plumbing every dataset converter shares (`momworld convert nuscenes|navsim`) and the
staged output folder of every exporter (`momworld export ...`).

A conversion run writes, like `generate`:
    scenes/<scene id>.npz      one file per scene (`momworld.data.scene_io`)
    manifest.json              arguments, one entry per scene (sha256, split)
    shards/shard-i-of-n/       a shard's own manifest, merged into manifest.json
and is resumable: `previous_entries` keeps the scenes of earlier runs with the same arguments
whose file hash still matches; `ConversionRun` rewrites the shard's manifest after every job, so
a killed or refused run keeps what it finished. Errors are the converter's own `DataError`
subclass (one line naming the file).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from momworld.data.errors import DataError
from momworld.data.manifest import (MANIFEST_NAME, Manifest, ManifestError, SceneEntry,
                                    read_manifest, write_manifest)
from momworld.data.scene_io import remove_orphaned_temporaries, save_scene
from momworld.data.schema import Scene
from momworld.executor import ExecutorSpec, Setup, WorkerLost, run_tasks

__all__ = ["ConversionRun", "previous_entries", "run_jobs", "shard_folder", "staged_output",
           "write_scene"]


def shard_folder(out: Path, shard: tuple[int, int]) -> Path:
    """Where shard i of n keeps its manifest: `out` itself for one shard."""
    index, count = shard
    return Path(out) if count == 1 else Path(out) / "shards" / f"shard-{index}-of-{count}"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def previous_entries(out: Path, own: Path, arguments: dict, error: type[DataError]
                     ) -> dict[str, SceneEntry]:
    """Entries of earlier runs into `out` (its manifest and this shard's) whose files are intact;
    a folder made with other arguments is refused."""
    entries: dict[str, SceneEntry] = {}
    for folder in dict.fromkeys((Path(out), Path(own))):
        if not (folder / MANIFEST_NAME).is_file():
            continue
        try:
            manifest = read_manifest(folder)
        except ManifestError as exc:
            raise error(str(exc)) from None
        if manifest.arguments != arguments:
            raise error(f"{out} holds scenes made with other arguments "
                        f"({manifest.arguments}): use another --out")
        for entry in manifest.scenes:
            file = Path(out) / entry.file
            if file.is_file() and _sha256(file) == entry.sha256:
                entries[entry.scene_id] = entry
    return entries


def write_scene(scene: Scene, out: Path, split: str) -> SceneEntry:
    """Write `scene` to `out/scenes/<id>.npz` (atomically) and return its manifest entry."""
    name = scene.metadata.scene_id
    file = f"scenes/{name}.npz"
    remove_orphaned_temporaries(Path(out) / file)  # of an earlier attempt at this scene, killed
    data = save_scene(scene, Path(out) / file)
    return SceneEntry(scene_id=name, file=file, network=scene.metadata.network,
                      frames=scene.num_steps, sha256=hashlib.sha256(data).hexdigest(),
                      agents_per_frame=float(scene.agents.valid.sum() / max(scene.num_steps, 1)),
                      split=split)


class ConversionRun:
    """The manifest of one shard of a run: earlier entries first, each job's entries appended
    and written at once."""

    def __init__(self, out: Path, shard: tuple[int, int], arguments: dict,
                 kept: Sequence[SceneEntry], error: type[DataError]) -> None:
        self.out, self.shard, self.error = Path(out), shard, error
        self.own = shard_folder(out, shard)
        self.out.mkdir(parents=True, exist_ok=True)
        self.manifest = Manifest(arguments=arguments, scenes=list(kept))
        remove_orphaned_temporaries(self.own / MANIFEST_NAME)  # the shard's run is its writer
        write_manifest(self.own, self.manifest)

    def record(self, entries: Sequence[SceneEntry]) -> None:
        self.manifest.scenes.extend(entries)
        write_manifest(self.own, self.manifest)

    def finish(self) -> None:
        """Merge the shard manifests into `out/manifest.json` (a sharded run)."""
        if self.shard[1] == 1:
            return
        from momworld.data.sumo.generate import GenerateError, merge_shards

        try:
            merge_shards(self.out)
        except GenerateError as exc:
            raise self.error(str(exc)) from None


def run_jobs(jobs: Sequence[tuple], job: Callable, workers: int, on_result: Callable,
             error: type[DataError], describe: Callable[[tuple], str], executor=None,
             setup: Setup | None = None) -> None:
    """`job(*args)` for every args tuple of `jobs` on the executor (`momworld.executor`; local:
    `workers` forked processes, in this one for one worker or one job); `on_result(result)` in
    this process as each finishes. `setup` prepares a worker (default: forked, nothing more). A
    worker that dies is one line naming its job (`describe(args)`); finished jobs stay
    recorded."""
    executor = ExecutorSpec.of(executor)
    if executor.in_process(workers if len(jobs) > 1 else 1):
        for args in jobs:
            on_result(job(*args))
        return
    try:
        with run_tasks(job, list(jobs), workers, executor,
                       setup or Setup(context="fork")) as results:
            for _, result in results:
                on_result(result)
    except WorkerLost as exc:
        raise error(f"{exc} while converting {describe(jobs[exc.index])}; finished scenes "
                    "are kept: re-run the same command") from None


@contextmanager
def staged_output(out: Path, error: type[DataError]) -> Iterator[Path]:
    """A staging folder beside `out` (which must not exist or be empty), renamed to `out` when
    the block finishes and removed when it fails: an export is never half-written."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise error(f"--out {out}: exists and is not an empty folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        yield staging
        if out.exists():
            out.rmdir()
        os.replace(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
