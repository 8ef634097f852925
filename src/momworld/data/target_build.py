"""Computing the target cache: every training sample x every vocabulary entry.

Per sample: the PDM sub-scores (NC, DAC, TTC, EP, DDC, LK, TLC) of each vocabulary entry
simulated in the sample's scene (`momworld.metrics.pdm`), and the imitation distance
sum_k ||vocab_i[k] - gt[k]||^2 over the waypoints at 0.5 s spacing (PROTOCOLS.md section 4;
the softmax with sigma = 0.5 is applied by the model's loss). Shards are independent: they run
in parallel worker processes, a machine takes every n-th shard (`shard=(i, n)`), and finished
shards are skipped, so an interrupted run resumes. A shard redone because its samples moved
(samples added before it, as `momworld aggregate` adds its scenes) copies the rows of the
samples an earlier shard already holds (`reusable_rows`) and scores only the new ones.

Glossary: S samples, N vocabulary entries, T waypoints.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.config import DataConfig
from momworld.data.errors import DataError
from momworld.data.integrity import restore_verified_state, verified_state
from momworld.data.scene_io import atomic_write_bytes, remove_orphaned_temporaries
from momworld.data.schema import Scene
from momworld.data.target_cache import (
    NO_RECOVERY,
    SAMPLE_FIELDS,
    SCORE_SCALE,
    SPEC_NAME,
    TARGET_CONVENTION,
    CacheSpec,
    TargetCacheError,
    sample_key,
    cache_folder,
    shard_paths,
    write_array,
)
from momworld.data.target_shards import shard_problem, stale_shard_files
from momworld.data.targets import trajectory
from momworld.data.vocab import validate_vocabulary
from momworld.executor import ExecutorSpec, Setup, WorkerLost, run_tasks

__all__ = ["BuildReport", "build_target_cache", "imitation_distance", "pdm_subscores",
           "reusable_rows"]

Scorer = Callable[[Scene, int, np.ndarray, float], np.ndarray]
PDM_HORIZON = 4.0  # seconds of plan the PDM scorer simulates
IMITATION_STEP = 0.5  # seconds between the waypoints the imitation distance uses


def pdm_subscores(scene: Scene, t: int, vocab: np.ndarray, interval: float) -> np.ndarray:
    """(N, 7) PDM sub-scores in `SubScore` order of the (N, T, 3) ego-frame vocabulary
    simulated at log step t of `scene` (waypoints `interval` s apart)."""
    from momworld.metrics.pdm.scene import build_pdm_scene
    from momworld.metrics.pdm.scorer import score_plans

    result = score_plans(build_pdm_scene(scene, t), vocab, interval, convention=TARGET_CONVENTION)
    return np.asarray(result.subscores())


def imitation_distance(vocab: np.ndarray, gt: np.ndarray, interval: float) -> np.ndarray:
    """(N,) sum over the 0.5 s waypoints of the squared distance between each entry's (x, y)
    and the expert's. vocab (N, T, 3), gt (T, 3), waypoints `interval` s apart."""
    stride = max(1, int(round(IMITATION_STEP / interval)))
    idx = np.arange(stride - 1, gt.shape[0], stride)  # (T',) waypoints at 0.5 s, 1.0 s, ...
    diff = vocab[:, idx, :2].astype(np.float64) - gt[None, idx, :2]  # (N, T', 2)
    return (diff ** 2).sum((-1, -2))


@dataclass
class BuildReport:
    folder: Path
    samples: int  # computed by this run
    shards_done: int
    shards_skipped: int
    seconds: float
    candidates: int
    shards_stale: int = 0  # finished before, but of changed scenes or damaged: recomputed
    reused: int = 0  # samples of the shards done whose rows were found in earlier shards

    @property
    def samples_per_second(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        rate = self.samples_per_second
        stale = f", {self.shards_stale} stale or damaged, recomputed" if self.shards_stale \
            else ""
        if self.reused:
            stale += f"; {self.reused} of their samples' rows reused from earlier shards"
        return (f"targets: {self.samples} samples in {self.shards_done} shards "
                f"({self.shards_skipped} already finished, skipped{stale}), {self.candidates} "
                f"candidates each, {self.seconds:.1f} s: {rate:.2f} samples/s, "
                f"{rate * self.candidates:.0f} candidates/s -> {self.folder}")


_WORKER: dict = {}


def _init_worker(folder: Path, config: DataConfig, split: str, vocab: np.ndarray,
                 scorer: Scorer, verified: dict) -> None:
    """A worker process: its dataset is made on its first shard, so that a damaged scene file
    fails that shard's future with a clean error instead of breaking the pool."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)  # one BLAS thread per worker process: the workers are the parallelism
    restore_verified_state(verified)  # the parent has hashed the scene files already
    _WORKER.update(dataset=None, open=(folder, config, split), vocab=vocab, scorer=scorer)


def _worker_dataset():
    if _WORKER["dataset"] is None:
        from momworld.data.dataset import MomWorldDataset

        _WORKER["dataset"] = MomWorldDataset(*_WORKER["open"])
    return _WORKER["dataset"]


def _compute_shard(out: Path, spec: CacheSpec, shard: int, known: dict | None = None
                   ) -> tuple[int, int, float]:
    """Compute and write one shard (in a worker, or in-process); returns (shard, samples
    computed, s). known: row -> (scores (N, 7) uint8, imitation (N,) float16) of samples whose
    rows an earlier shard holds (`reusable_rows`): copied, not computed. Temporaries of the
    shard's files that an earlier, killed attempt left are removed first, and its done marker
    before its arrays are replaced (a marker never describes arrays it was not written with)."""
    paths = shard_paths(out, shard)
    remove_orphaned_temporaries(*paths.values())
    paths["done"].unlink(missing_ok=True)
    known = known or {}
    dataset, vocab, scorer = _worker_dataset(), _WORKER["vocab"], _WORKER["scorer"]
    start, stop = spec.shard_range(shard)
    tick = time.perf_counter()
    interval = dataset.config.waypoint_interval
    scores = np.zeros((stop - start, len(vocab), 7), np.uint8)  # (S_k, N, 7)
    imitation = np.zeros((stop - start, len(vocab)), np.float16)  # (S_k, N)
    for row, index in enumerate(range(start, stop)):
        if row in known:
            scores[row], imitation[row] = known[row]
            continue
        scene_index, t = dataset.sample_key(index)
        scene = dataset.scene(scene_index)
        if spec.recovery is not None:  # the sample's fixed perturbed start
            scene = _recovery_scene(scene, t, index, spec.recovery)
            if scene is None:
                scores[row], imitation[row] = NO_RECOVERY, 65000.0
                continue
        sub = np.asarray(scorer(scene, t, vocab, interval), np.float64)
        if sub.shape != (len(vocab), 7) or not np.isfinite(sub).all():
            raise TargetCacheError(f"scorer returned {sub.shape} (finite: "
                                   f"{bool(np.isfinite(sub).all())}) for sample {index}, "
                                   f"expected ({len(vocab)}, 7) finite values")
        scores[row] = np.rint(np.clip(sub, 0.0, 1.0) * SCORE_SCALE)
        gt = trajectory(scene, t, dataset.waypoint_steps(index))
        imitation[row] = np.minimum(imitation_distance(vocab, gt, interval), 65000.0)
    write_array(paths["scores"], scores)
    write_array(paths["imitation"], imitation)
    seconds = time.perf_counter() - tick
    marker = {"start": start, "stop": stop,  # no timing: the cache's bytes depend on its inputs
              "samples_sha256": spec.shard_keys[shard]}
    if spec.recovery is None:  # recovery starts depend on the sample's index: not reusable
        marker["samples"] = [sample_key(dataset, i).decode() for i in range(start, stop)]
        marker["rows_sha256"] = _rows_digest(scores, imitation)
    atomic_write_bytes(paths["done"], json.dumps(marker).encode())
    return shard, stop - start - len(known), seconds


def _rows_digest(scores: np.ndarray, imitation: np.ndarray) -> str:
    h = hashlib.sha256(np.ascontiguousarray(scores).tobytes())
    h.update(np.ascontiguousarray(imitation).tobytes())
    return h.hexdigest()


def reusable_rows(folder: Path, num_candidates: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Sample key (`scene sha256:log step`) -> (scores (N, 7) uint8, imitation (N,) float16) of
    every finished shard in cache folder `folder` whose marker lists its samples and whose
    arrays are intact and match the marker's digest. A sample's row depends only on its scene
    file, its step and the cache's context (vocabulary, data config: one folder each), so when
    samples are added to a data folder (e.g. by `momworld aggregate`) and every shard after the
    first insertion holds other samples, their rows are found here instead of computed again."""
    from momworld.data.target_shards import SHARD_ARRAYS, array_problem

    rows: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for done in sorted(folder.glob("shard-*.done.json")):
        try:
            marker = json.loads(done.read_text())
            keys = list(marker["samples"])
            index = int(done.name.split(".")[0].removeprefix("shard-"))
        except (OSError, ValueError, KeyError, TypeError):
            continue  # a marker of an older format, or unreadable: nothing to reuse
        paths = shard_paths(folder, index)
        arrays = []
        for part, (dtype, tail) in SHARD_ARRAYS.items():
            if array_problem(paths[part], (len(keys), num_candidates, *tail), dtype) is None:
                arrays.append(np.load(paths[part], allow_pickle=False))
        if len(arrays) != 2 or _rows_digest(*arrays) != marker.get("rows_sha256"):
            continue
        for row, key in enumerate(keys):
            rows[key] = (arrays[0][row], arrays[1][row])
    return rows


def _recovery_scene(scene: Scene, t: int, index: int, recovery: dict) -> Scene | None:
    """`scene` with sample `index`'s fixed recovery start at log step t (`recovery_draw`), or
    None where the perturbation does not apply (`perturbed_scene`)."""
    from momworld.data.augment import perturbed_scene, recovery_draw

    lateral, heading, longitudinal = recovery_draw(
        recovery["seed"], index, recovery["lateral"], recovery["heading_deg"],
        recovery.get("longitudinal", 0.0))
    return perturbed_scene(scene, t, lateral, heading, recovery["return_time"],
                           recovery["min_speed"], longitudinal)


def _prepare(dataset, vocab: np.ndarray, shard_size: int, recovery: dict | None = None
             ) -> tuple[Path, CacheSpec]:
    """The cache folder and its description, (re)written when the samples changed (a cache of
    an older format is rebuilt); the shards that no longer exist are removed."""
    vocab = validate_vocabulary(vocab, dataset.config.num_waypoints)
    out = cache_folder(dataset.folder, vocab, recovery)
    spec = CacheSpec.for_dataset(dataset, vocab, shard_size, recovery)
    old = None
    if (out / SPEC_NAME).is_file():
        try:
            old = CacheSpec.read(out)
        except TargetCacheError:  # another format: every shard's key is checked anyway
            old = None
    if old is not None:
        diff = [k for k in old.differences(spec) if k not in SAMPLE_FIELDS]
        if diff:
            raise TargetCacheError(
                f"{out}: an existing cache for this vocabulary was built with other "
                f"{', '.join(diff)}; remove that folder to rebuild, or use its settings")
    if old != spec:
        for path in stale_shard_files(out, spec.num_shards):
            path.unlink()
        atomic_write_bytes(out / SPEC_NAME, spec.to_json().encode())
    return out, spec


def _run_shards(dataset, vocab: np.ndarray, scorer: Scorer, out: Path, spec: CacheSpec,
                todo: list[int], workers: int, executor: ExecutorSpec,
                known: dict | None = None) -> Iterator[int]:
    """Compute the shards `todo`, in-process or on the executor's `workers` workers; yields
    each one's count of samples computed as it finishes. known: shard -> its rows found in
    earlier shards (`_known_rows`). On an error the shards not yet started are cancelled."""
    known = known or {}
    if executor.in_process(workers if len(todo) > 1 else 1):
        _WORKER.update(dataset=dataset, vocab=vocab, scorer=scorer)
        for k in todo:
            yield _compute_shard(out, spec, k, known.get(k))[1]
        return
    init = (dataset.folder, dataset.config, dataset.split, vocab, scorer, verified_state())
    setup = Setup(context="spawn", initializer=_init_worker, initargs=init)
    try:
        with run_tasks(_compute_shard, [(out, spec, k, known.get(k)) for k in todo], workers,
                       executor, setup) as results:
            for _, (_, samples, _) in results:
                yield samples
    except WorkerLost as exc:
        raise TargetCacheError(f"{exc} while computing shard {todo[exc.index]}; finished "
                               "shards are kept: rerun `momworld targets` to finish") from None


def build_target_cache(dataset, vocab: np.ndarray, workers: int = 1,
                       shard: tuple[int, int] = (0, 1), shard_size: int = 32,
                       scorer: Scorer = pdm_subscores,
                       progress: Callable[[int, int], None] | None = None,
                       executor: ExecutorSpec | str | None = None,
                       recovery: dict | None = None) -> BuildReport:
    """Fill `DATA/targets/<vocab hash>/` for the samples of `dataset` (a `MomWorldDataset`).

    shard (i, n): this run takes the cache shards k with k % n == i. Finished shards are
    skipped. `progress(samples_done_now, samples_this_run)` is called after each shard.
    executor: 'local' (default), 'ray', 'auto' or an `ExecutorSpec` (`momworld.executor`).
    recovery: score each sample's fixed perturbed start instead (`recovery_spec`; the cache
    `DATA/targets/<vocab hash>-recovery-<hash>/`).
    """
    executor = ExecutorSpec.of(executor)
    part, parts = shard
    if not (parts >= 1 and 0 <= part < parts):
        raise TargetCacheError(f"shard {part}/{parts}: expected i/n with 0 <= i < n")
    covered = vocab.shape[1] * dataset.config.waypoint_interval
    if scorer is pdm_subscores and covered < PDM_HORIZON - 1e-9:
        raise TargetCacheError(f"the vocabulary's {vocab.shape[1]} waypoints at "
                               f"{dataset.config.waypoint_interval} s cover {covered:g} s; PDM "
                               f"scoring needs {PDM_HORIZON:g} s (use a 4 s or longer preset)")
    folder = cache_folder(dataset.folder, validate_vocabulary(vocab), recovery)
    # rows of the shards there now, read before `_prepare` removes the shards past the end
    rows = reusable_rows(folder, len(vocab)) if recovery is None and folder.is_dir() else {}
    out, spec = _prepare(dataset, vocab, shard_size, recovery)
    mine = [k for k in range(spec.num_shards) if k % parts == part]
    problems = {k: shard_problem(out, spec, k) for k in mine}
    todo = [k for k in mine if problems[k] is not None]
    if recovery is None:
        _list_samples(dataset, out, spec, [k for k in mine if problems[k] is None])
    stale = sum(problems[k] != "unfinished" for k in todo)
    known = {k: _known_rows(dataset, spec, k, rows) for k in todo} if rows else {}
    reused = sum(len(v) for v in known.values())
    total = sum(spec.shard_range(k)[1] - spec.shard_range(k)[0] for k in todo) - reused
    tick, computed = time.perf_counter(), 0
    try:
        for samples in _run_shards(dataset, vocab, scorer, out, spec, todo, workers,
                                   executor, known):
            computed += samples
            if progress:
                progress(computed, total)
    except DataError as exc:  # a scene file damaged or changed during the run
        if isinstance(exc, TargetCacheError):
            raise
        raise TargetCacheError(f"{exc} (finished shards are kept: rerun `momworld targets` "
                               "after the repair to finish)") from exc
    return BuildReport(out, computed, len(todo), len(mine) - len(todo),
                       time.perf_counter() - tick, len(vocab), stale, reused)


def _list_samples(dataset, out: Path, spec: CacheSpec, shards: list[int]) -> None:
    """Add the sample list and rows digest to the markers of finished, valid shards written
    before markers held them, so that a later change of the samples can reuse their rows."""
    for k in shards:
        paths = shard_paths(out, k)
        marker = json.loads(paths["done"].read_text())
        if "samples" in marker:
            continue
        start, stop = spec.shard_range(k)
        marker["samples"] = [sample_key(dataset, i).decode() for i in range(start, stop)]
        marker["rows_sha256"] = _rows_digest(np.load(paths["scores"]),
                                             np.load(paths["imitation"]))
        atomic_write_bytes(paths["done"], json.dumps(marker).encode())


def _known_rows(dataset, spec: CacheSpec, shard: int, rows: dict) -> dict:
    """row -> reusable (scores, imitation) of shard `shard`'s samples found in `rows`."""
    start, stop = spec.shard_range(shard)
    found = {}
    for row, index in enumerate(range(start, stop)):
        hit = rows.get(sample_key(dataset, index).decode())
        if hit is not None:
            found[row] = hit
    return found
