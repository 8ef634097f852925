"""On-disk cache of per-candidate training targets (PROTOCOLS.md section 4), and its reader.

Layout, beside the data: `DATA/targets/<vocabulary sha256[:12]>/`
- `cache.json`: format version, the full vocabulary sha256 and shape, the sample-defining data
  config, the split, the number of samples and a sha256 of their keys (scene file hash, log
  step), the shard size, and one key per shard (`momworld.data.target_shards`).
- per shard k (samples [k * shard_size, (k + 1) * shard_size) of the split, in dataset order):
  `shard-KKKKK.scores.npy` (S_k, N, 7) uint8 sub-scores in `SubScore` order, value x 254
  (so 0, 0.5 and 1 are exact; EP to 1/254); `shard-KKKKK.imitation.npy` (S_k, N) float16
  imitation distances sum_k ||vocab_i[k] - gt[k]||^2 (m^2) over the 0.5 s waypoints;
  `shard-KKKKK.done.json`, written last, holding the shard's key: a shard without it, with
  another key (its scenes changed) or with a damaged array is recomputed by `momworld targets`
  and refused by the reader.
Every file is written to a temporary name and renamed.

A recovery cache (`momworld targets --recovery`, folder `<vocabulary sha256[:12]>-recovery-<hash
of the perturbation>`) holds the same arrays for each sample's fixed perturbed start
(`momworld.data.augment.recovery_draw`, the ranges of `data.augment`): the sub-scores of every
entry simulated from the moved ego, the imitation distance to the future that returns to the
logged one. A sample whose start cannot be perturbed (the ego too slow during the return) has
every score byte set to `NO_RECOVERY`.

Glossary: S samples, N vocabulary entries, T waypoints.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from momworld.data.errors import DataError
from momworld.data.scene_io import atomic_write_bytes
from momworld.data.target_shards import shard_paths, shard_problem
from momworld.data.vocab import validate_vocabulary, vocabulary_digest

__all__ = [
    "CACHE_FORMAT_VERSION",
    "SCORE_SCALE",
    "CacheSpec",
    "TargetCache",
    "TargetCacheError",
    "NO_RECOVERY",
    "cache_folder",
    "finished_shards",
    "recovery_spec",
    "sample_key",
    "sample_keys_digest",
    "shard_paths",
    "write_array",
]

# The PDM scoring convention of the cached sub-scores: part of every shard key, so a cache
# computed under another convention is recomputed, never mixed in.
TARGET_CONVENTION = "navsim"
# the route centreline the progress sub-score is measured on: lane changes drawn across
# (`data.route.route_polyline`); before, the line jumped back to the start of the next lane
ROUTE_LINE = "lane-change-across"
CACHE_FORMAT_VERSION = 2  # 2: a key per shard
SCORE_SCALE = 254
NO_RECOVERY = 255  # every score byte of a recovery-cache sample whose start is not perturbed
SPEC_NAME = "cache.json"
_CONFIG_FIELDS = ("num_waypoints", "waypoint_interval", "rollout_steps", "rollout_interval",
                  "sample_interval", "val_fraction")
# fields that follow the data folder's samples: when only these change, `momworld targets`
# keeps the shards whose keys still match and recomputes the others
SAMPLE_FIELDS = ("num_samples", "samples_sha256", "shard_keys")


class TargetCacheError(DataError):
    """A target cache is missing, unfinished, or does not match the vocabulary or samples."""


def recovery_spec(augment, seed: int = 0) -> dict:
    """The perturbation a recovery cache is built for: `data.augment`'s ranges and the seed of
    `recovery_draw` (the longitudinal range only when set, so the caches built before it
    existed keep their folder)."""
    spec = {"seed": int(seed), "lateral": float(augment.perturb_lateral),
            "heading_deg": float(augment.perturb_heading),
            "return_time": float(augment.perturb_return),
            "min_speed": float(augment.perturb_min_speed)}
    if augment.perturb_longitudinal > 0:
        spec["longitudinal"] = float(augment.perturb_longitudinal)
    return spec


def cache_folder(data_folder: str | Path, vocab: np.ndarray, recovery: dict | None = None
                 ) -> Path:
    """`DATA/targets/<vocabulary sha256[:12]>`, with `-recovery-<hash>` for a recovery cache."""
    name = vocabulary_digest(vocab)[:12]
    if recovery is not None:
        digest = hashlib.sha256(json.dumps(recovery, sort_keys=True).encode()).hexdigest()
        name += f"-recovery-{digest[:8]}"
    return Path(data_folder) / "targets" / name


def sample_key(dataset, index: int) -> bytes:
    """What a sample's cached row depends on, beside the cache's context: its scene file's
    sha256 and its log step."""
    scene_index, t = dataset.sample_key(index)
    return f"{dataset.entries[scene_index].sha256}:{t};".encode()


def sample_keys_digest(dataset) -> str:
    """sha256 over the samples' (scene file sha256, log step), in dataset order."""
    h = hashlib.sha256()
    for i in range(len(dataset)):
        h.update(sample_key(dataset, i))
    return h.hexdigest()


def shard_keys(dataset, shard_size: int, context: str) -> tuple[str, ...]:
    """Per shard: sha256 over `context` (vocabulary and data config) and its samples' keys."""
    keys = []
    for start in range(0, len(dataset), shard_size):
        h = hashlib.sha256(context.encode())
        for i in range(start, min(start + shard_size, len(dataset))):
            h.update(sample_key(dataset, i))
        keys.append(h.hexdigest())
    return tuple(keys)


@dataclass(frozen=True)
class CacheSpec:
    """The contents of `cache.json` (see the module docstring)."""

    vocab_sha256: str
    vocab_shape: tuple[int, int, int]
    data_config: dict
    split: str
    num_samples: int
    samples_sha256: str
    shard_size: int
    shard_keys: tuple[str, ...] = ()
    format_version: int = CACHE_FORMAT_VERSION
    recovery: dict | None = None  # the perturbed starts (`recovery_spec`); None: logged ones

    @property
    def num_shards(self) -> int:
        return -(-self.num_samples // self.shard_size)

    def shard_range(self, shard: int) -> tuple[int, int]:
        start = shard * self.shard_size
        return start, min(start + self.shard_size, self.num_samples)

    @classmethod
    def for_dataset(cls, dataset, vocab: np.ndarray, shard_size: int,
                    recovery: dict | None = None) -> CacheSpec:
        if shard_size < 1:
            raise TargetCacheError(f"shard size must be >= 1, got {shard_size}")
        cfg = {name: getattr(dataset.config, name) for name in _CONFIG_FIELDS}
        digest = vocabulary_digest(vocab)
        parts = [digest, cfg, dataset.split, TARGET_CONVENTION, ROUTE_LINE]
        if recovery is not None:
            parts.append(recovery)
        context = json.dumps(parts, sort_keys=True)
        return cls(digest, tuple(int(x) for x in vocab.shape), cfg, dataset.split, len(dataset),
                   sample_keys_digest(dataset), shard_size,
                   shard_keys(dataset, shard_size, context), recovery=recovery)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True) + "\n"

    @classmethod
    def read(cls, folder: Path) -> CacheSpec:
        path = folder / SPEC_NAME
        try:
            raw = json.loads(path.read_text())
            if raw.get("format_version") != CACHE_FORMAT_VERSION:
                raise TargetCacheError(f"{path}: format version {raw.get('format_version')}, "
                                       f"this momworld reads {CACHE_FORMAT_VERSION}; rerun "
                                       "`momworld targets` to rebuild it")
            raw["vocab_shape"] = tuple(raw["vocab_shape"])
            raw["shard_keys"] = tuple(raw["shard_keys"])
            spec = cls(**raw)
        except (OSError, json.JSONDecodeError, TypeError, KeyError, AttributeError) as exc:
            raise TargetCacheError(f"{path}: unreadable target cache description ({exc}); "
                                   "rerun `momworld targets` to rebuild it") from exc
        if len(spec.shard_keys) != spec.num_shards:
            raise TargetCacheError(f"{path}: {len(spec.shard_keys)} shard keys for "
                                   f"{spec.num_shards} shards; rerun `momworld targets` to "
                                   "rebuild it")
        return spec

    def differences(self, other: CacheSpec) -> list[str]:
        """Names of the fields where two specs disagree."""
        return [k for k, v in asdict(self).items() if asdict(other)[k] != v]


def finished_shards(folder: Path, spec: CacheSpec) -> set[int]:
    """Shards that are finished, computed for the current samples, and intact."""
    return {k for k in range(spec.num_shards) if shard_problem(folder, spec, k) is None}


def write_array(path: Path, array: np.ndarray) -> None:
    """Atomic plain `.npy` write."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


class TargetCache:
    """Reader: `cache(sample_index) -> (N, 7) float32` sub-score targets (`SubScore` order), the
    `candidate_scores` hook of `MomWorldDataset`; `imitation_distance(i) -> (N,)` float32.

    folder: the data folder (the cache is found under `targets/` by the vocabulary's hash) or a
    cache folder itself. With `dataset`, its samples must be the ones the cache was built for.
    recovery: read the recovery cache of these perturbed starts (`recovery_spec`) instead.
    """

    def __init__(self, folder: str | Path, vocab: np.ndarray, dataset=None,
                 recovery: dict | None = None) -> None:
        vocab = validate_vocabulary(vocab)
        folder = Path(folder)
        self.folder = folder if (folder / SPEC_NAME).is_file() else \
            cache_folder(folder, vocab, recovery)
        digest = vocabulary_digest(vocab)
        if not (self.folder / SPEC_NAME).is_file():
            others = sorted(p.name for p in (folder / "targets").glob("*") if p.is_dir()) \
                if (folder / "targets").is_dir() else []
            kind = "recovery target cache for these perturbed starts" if recovery else \
                "target cache"
            flag = " --recovery" if recovery else ""
            raise TargetCacheError(
                f"{folder}: no {kind} for this vocabulary ({digest[:12]}; caches here: "
                f"{', '.join(others) or 'none'}); build it with `momworld targets {folder} "
                f"--vocab VOCAB.npy{flag}`")
        self.spec = CacheSpec.read(self.folder)
        if self.spec.vocab_sha256 != digest:
            raise TargetCacheError(f"{self.folder}: built for vocabulary "
                                   f"{self.spec.vocab_sha256[:12]}, not {digest[:12]} "
                                   f"(shape {tuple(vocab.shape)}); rebuild the target cache")
        if self.spec.recovery != recovery:
            raise TargetCacheError(f"{self.folder}: built for perturbed starts "
                                   f"{self.spec.recovery}, not {recovery}")
        self._check_shards()
        if dataset is not None:
            self.check_dataset(dataset)
        self._arrays: dict[tuple[int, str], np.ndarray] = {}

    def _check_shards(self) -> None:
        problems = {k: shard_problem(self.folder, self.spec, k)
                    for k in range(self.spec.num_shards)}
        bad = sorted(k for k, problem in problems.items() if problem is not None)
        if not bad:
            return
        damaged = [k for k in bad if problems[k] != "unfinished"]
        first = f"first: {damaged[0] if damaged else bad[0]}"
        if damaged:
            first += f", {problems[damaged[0]]}"
        raise TargetCacheError(
            f"{self.folder}: unfinished, {len(bad)} of {self.spec.num_shards} shards missing "
            f"or unusable ({first}); rerun `momworld targets` to compute them")

    def check_dataset(self, dataset) -> None:
        """Raise unless `dataset` enumerates exactly the samples the cache was built for."""
        if len(dataset) == self.spec.num_samples and sample_keys_digest(dataset) == \
                self.spec.samples_sha256:
            return
        config = {name: getattr(dataset.config, name) for name in _CONFIG_FIELDS}
        if config == self.spec.data_config and dataset.split == self.spec.split:
            raise TargetCacheError(
                f"{self.folder}: built for {self.spec.num_samples} {self.spec.split} samples of "
                "other scene files (the data folder's scenes changed since); rerun `momworld "
                "targets` to recompute the shards of the changed scenes")
        raise TargetCacheError(
                f"{self.folder}: built for {self.spec.num_samples} {self.spec.split} samples "
                f"of another sample list (data config {self.spec.data_config}); this dataset "
                f"has {len(dataset)} {dataset.split} samples; rebuild with the same --preset")

    def __len__(self) -> int:
        return self.spec.num_samples

    def _row(self, index: int, part: str) -> np.ndarray:
        if not 0 <= index < self.spec.num_samples:
            raise IndexError(f"sample {index} out of range ({self.spec.num_samples} cached)")
        shard, row = divmod(int(index), self.spec.shard_size)
        key = (shard, part)
        if key not in self._arrays:
            path = shard_paths(self.folder, shard)[part]
            try:
                self._arrays[key] = np.load(path, mmap_mode="r")
            except (OSError, ValueError) as exc:  # changed on disk since the cache was opened
                raise TargetCacheError(f"{path}: unreadable target shard ({exc}); rerun "
                                       "`momworld targets` to recompute it") from exc
        return self._arrays[key][row]

    def __call__(self, index: int) -> np.ndarray:
        return self._row(index, "scores").astype(np.float32) / SCORE_SCALE  # (N, 7)

    def imitation_distance(self, index: int) -> np.ndarray:
        return self._row(index, "imitation").astype(np.float32)  # (N,)

    def available(self, index: int) -> bool:
        """Whether sample `index` has scores (False: a recovery-cache sample whose start is
        not perturbed, `NO_RECOVERY`)."""
        return bool(self._row(index, "scores")[0, 0] != NO_RECOVERY)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_arrays"] = {}  # memory maps are reopened in each worker
        return state
