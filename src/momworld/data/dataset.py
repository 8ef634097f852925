"""`MomWorldDataset`: MomWorld training samples from a generated data folder.

Each sample at planning step t holds, in the ego frame at t, the planner's inputs (the frame at
t and the history frame one planning interval earlier, with the temporal-validity flag v_t of
Eq. app_temporal_fallback), the targets (expert trajectory, future observations for the
future-query targets, future ego and slot-agent states, GT boxes for the metrics) and where it
came from. Samples are ordered scene by scene; scenes are loaded lazily into a small cache that
each DataLoader worker holds for itself. Every scene file is checked against the manifest's
sha256 (`momworld.data.integrity`) when the dataset is made, before any work, and again when it
is loaded if it changed on disk since. A scene whose metadata names its planning step
(`metadata.extra["sample_step"]`, a NAVSIM token's frame) yields that one sample, or none when
the config's future does not fit after it (said once, on one warning line).

Target-free samples (`targets="optional"`): a scene pinned to a planning step whose future is
not logged (navhard's stage-two scenes: history and current frame only) then yields a sample
that carries the planner's inputs (current and history observations with the map and the ego
status, and its meta) and `targets=None`, so a planner can plan it (`momworld export
navsim-submission`). Training and open-loop scoring never use them: `collate` refuses them
(`collate_inputs` batches inputs only), and `evaluate_planners` skips and counts them. The
default (`targets="required"`) leaves such scenes out, as before.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from torch.utils.data import Dataset

from momworld.data.collate import Sample, SampleInputs, SampleMetaArrays, SampleTargets
from momworld.data.completeness import repair_hint, warn_if_partial
from momworld.data.config import DataConfig
from momworld.data.features import encode_observations
from momworld.data.integrity import verified_bytes, verify_scene_file
from momworld.data.manifest import SceneEntry, read_manifest
from momworld.data.map_features import MapArrays, build_map_arrays
from momworld.data.sampling import (
    STEP_TIMES_KEY,
    DatasetError,
    history_valid,
    interval_steps,
    pinned_time,
    planning_times,
    read_scene_header,
    scene_local_order,
    split_networks,
)
from momworld.data.scene_io import scene_from_bytes
from momworld.data.schema import EgoIndex, Scene
from momworld.data.targets import eval_boxes, future_agents, future_ego, heading_change, trajectory

__all__ = ["MomWorldDataset", "Split", "TargetMode"]

Split = Literal["train", "val", "all", "heldout"]
# `metadata.extra[LABEL_KEY]` of a closed-loop sample (`momworld.sim.aggregate`); UNLABELLED: its
# ego future is what the planner did, no example to imitate (only its sub-scores train)
LABEL_KEY, UNLABELLED = "label", "none"
TargetMode = Literal["required", "optional"]
log = logging.getLogger("momworld.data")
_WARNED: set[tuple[str, int]] = set()  # (folder, dropped scenes) already said


@dataclass
class _Steps:
    """A config's intervals in log steps for one scene time step dt."""

    dt: float
    history: int
    sample: int
    waypoint: int
    rollout: int
    future: int

    @classmethod
    def of(cls, config: DataConfig, dt: float) -> _Steps:
        waypoint = interval_steps(config.waypoint_interval, dt, "waypoint_interval")
        rollout = interval_steps(config.rollout_interval, dt, "rollout_interval")
        return cls(dt, interval_steps(config.history_interval, dt, "history_interval"),
                   interval_steps(config.sample_interval, dt, "sample_interval"),
                   waypoint, rollout,
                   max(waypoint * config.num_waypoints, rollout * config.rollout_steps))


@dataclass
class _LoadedScene:
    scene: Scene
    map_arrays: MapArrays
    step_times: np.ndarray | None


class MomWorldDataset(Dataset):
    """Samples of a data folder (`momworld generate` output) for one split.

    folder: holds manifest.json and the scene files. split: "train" or "val" (by network,
    `DataConfig.val_fraction`; validation maps are never in training), "heldout" (the
    networks of the kinds in `DataConfig.heldout_kinds`, in neither train nor val) or "all".
    vocab: (N, T, 3) trajectory vocabulary, or None. candidate_scores: sample index -> (N, 7)
    cached sub-score targets (`SubScore` order) of the vocabulary, or None.
    recovery_scores: the recovery target cache (`TargetCache(..., recovery=...)`: the same
    targets for each sample's fixed perturbed start), read by `recovery`; or None.
    cache_size: scenes kept loaded (per DataLoader worker).
    memoize: built samples kept in memory (per worker), for training over several epochs;
    0 builds every sample each time it is asked for.
    targets: "required" (training, evaluation: every sample has its future targets; scenes
    whose future is not logged yield none) or "optional" (planning only: such a scene pinned
    to a planning step yields a target-free sample, `targets=None`; see the module docstring).
    """

    def __init__(self, folder: str | Path, config: DataConfig, split: Split = "all",
                 vocab: np.ndarray | None = None,
                 candidate_scores: Callable[[int], np.ndarray] | None = None,
                 cache_size: int = 16, memoize: int = 0,
                 targets: TargetMode = "required", recovery_scores: Any = None) -> None:
        if targets not in ("required", "optional"):
            raise DatasetError(f"targets must be 'required' or 'optional', got {targets!r}")
        self.targets = targets
        if split not in ("train", "val", "all", "heldout"):
            raise DatasetError(f"split must be 'train', 'val', 'heldout' or 'all', got "
                               f"{split!r}")
        self.folder = Path(folder)
        self.config = config
        self.split = split
        self.vocab = vocab
        self._candidate_scores = candidate_scores
        self._recovery_scores = recovery_scores
        self._cache_size = max(1, cache_size)
        self._cache: OrderedDict[int, _LoadedScene] = OrderedDict()
        self._memo_size = max(0, memoize)
        self._memo: dict[int, Sample] = {}
        manifest = read_manifest(self.folder)
        self.manifest = manifest
        self.completeness = warn_if_partial(self.folder, manifest)  # one line if partial
        self._repair = repair_hint(self.folder, manifest)  # named by a damaged file's error
        # held-out kinds leave both splits; the others keep the split they have without them
        # (so the training split's target cache serves it, `NetworkSubset`)
        kinds = set(config.heldout_kinds)
        self.heldout_networks = [n for n in sorted(set(manifest.networks))
                                 if n.split("-")[0] in kinds]
        train_nets, val_nets = split_networks(manifest.networks, config.val_fraction)
        self.train_networks = [n for n in train_nets if n not in self.heldout_networks]
        self.val_networks = [n for n in val_nets if n not in self.heldout_networks]
        if kinds and split in ("train", "val") and not getattr(self, f"{split}_networks"):
            raise DatasetError(f"{self.folder}: data.heldout_kinds={','.join(sorted(kinds))} "
                               f"leaves no {split} network (the {split} split by network is "
                               f"{', '.join(train_nets if split == 'train' else val_nets)}); "
                               "generate more networks of the other kinds")
        own_split = bool(manifest.scenes) and all(e.split for e in manifest.scenes)
        if split == "val" and not self.val_networks and not own_split:
            raise DatasetError(
                f"{self.folder}: {len(manifest.networks)} network(s) "
                f"({', '.join(manifest.networks) or 'none'}), no validation split by network "
                "is possible; generate scenes on at least 2 networks, set data.val_fraction "
                "> 0, or use split='all'")
        keep = {"train": set(self.train_networks), "val": set(self.val_networks),
                "heldout": set(self.heldout_networks), "all": set(manifest.networks)}[split]
        self.entries: list[SceneEntry] = [e for e in manifest.scenes if e.network in keep]
        if split == "heldout" and not self.heldout_networks:
            raise DatasetError(f"{self.folder}: no network of the held-out kinds "
                               f"({', '.join(sorted(kinds)) or 'none: set data.heldout_kinds'})"
                               f"; its networks: {', '.join(sorted(set(manifest.networks)))}")
        if own_split and split != "heldout":  # the source's official split (nuScenes)
            self.entries = [e for e in manifest.scenes if split in ("all", e.split)]
        self._samples = self._enumerate()  # (n, 2) scene index, step t

    def _enumerate(self) -> np.ndarray:
        """(n, 2) int64 (scene index, step t) of every sample; fills `self._steps` and
        `self._target_free` ((n,) bool: samples without future targets)."""
        self._steps: list[_Steps] = []
        samples, dropped, no_future = [np.zeros((0, 2), np.int64)], 0, 0
        free: list[np.ndarray] = [np.zeros(0, bool)]
        for scene_index, entry in enumerate(self.entries):
            verify_scene_file(self.folder / entry.file, entry.sha256, self._repair)
            dt, times, pinned = read_scene_header(self.folder / entry.file)
            steps = _Steps.of(self.config, dt)
            self._steps.append(steps)
            if pinned is None:
                t = planning_times(entry.frames, steps.sample, steps.future, dt, times)
            else:  # the scene is for one planning step (a NAVSIM token's frame)
                t = pinned_time(pinned, entry.frames, steps.future, dt, times)
                if not len(t) and 0 <= pinned < entry.frames:
                    no_future += pinned == entry.frames - 1  # nothing logged after it
                    if self.targets == "optional":  # planned, never scored
                        t = np.array([pinned], np.int64)
                        free.append(np.ones(1, bool))
                        samples.append(np.array([[scene_index, pinned]], np.int64))
                        continue
                dropped += not len(t)
            samples.append(np.stack([np.full_like(t, scene_index), t], axis=1))
            free.append(np.zeros(len(t), bool))
        self._target_free = np.concatenate(free)
        key = (str(self.folder.resolve()), dropped)
        if dropped and key not in _WARNED:
            _WARNED.add(key)
            stage_two = (f" ({no_future} of them log no future at all, e.g. navhard's stage-two "
                         "scenes: `momworld export navsim-submission` plans them)"
                         if no_future else "")
            log.warning("warning: %s: %d of %d scenes name a planning step whose %.1f s future "
                        "leaves the log%s; they yield no sample (shorten data.num_waypoints / "
                        "data.rollout_steps to score them)", self.folder, dropped,
                        len(self.entries), self.config.future_seconds, stage_two)
        return np.concatenate(samples)

    # -- indexing ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._samples)

    def thinned(self, count: int) -> MomWorldDataset:
        """This dataset with at most `count` of its samples, evenly spaced in its order (the
        same samples every time): a cheaper evaluation of the same split."""
        import copy

        out = copy.copy(self)
        if count < len(self):
            keep = np.linspace(0, len(self) - 1, max(count, 1)).round().astype(np.int64)
            out._samples = self._samples[np.unique(keep)]
            out._target_free = self._target_free[np.unique(keep)]
            out._cache, out._memo = OrderedDict(), {}
        return out

    # -- target-free samples ----------------------------------------------------------------
    @property
    def num_target_free(self) -> int:
        """Samples without future targets (only with `targets="optional"`)."""
        return int(self._target_free.sum())

    def target_free(self, index: int) -> bool:
        """True when sample `index` carries planner inputs only (`targets` is None)."""
        return bool(self._target_free[index])

    def with_targets(self) -> MomWorldDataset:
        """This dataset without its target-free samples (the ones that can be scored)."""
        import copy

        out = copy.copy(self)
        keep = ~self._target_free
        out._samples, out._target_free = self._samples[keep], self._target_free[keep]
        out._cache, out._memo = OrderedDict(), {}
        return out

    def _need_future(self, index: int, what: str) -> None:
        if self._target_free[index]:
            si, t = self.sample_key(index)
            raise DatasetError(f"sample {index} (scene {self.entries[si].scene_id}, step {t}) is "
                               f"target-free (no logged future): it has no {what}")

    def sample_key(self, index: int) -> tuple[int, int]:
        """(scene_index, log step t) of sample `index`."""
        scene_index, step = self._samples[index]
        return int(scene_index), int(step)

    def scene_dt(self, scene_index: int) -> float:
        """Log step (s) of scene `scene_index`, read from its header (the scene is not loaded)."""
        return self._steps[scene_index].dt

    def scene(self, scene_index: int) -> Scene:
        """The raw scene behind `sample_key(i)[0]` (cached)."""
        return self._load(scene_index).scene

    @property
    def networks(self) -> list[str]:
        return sorted({e.network for e in self.entries})

    def waypoint_steps(self, index: int) -> np.ndarray:
        """(T,) log steps of sample `index`'s waypoints."""
        scene_index, t = self.sample_key(index)
        steps = self._steps[scene_index]
        return t + steps.waypoint * np.arange(1, self.config.num_waypoints + 1)

    def shuffled_order(self, seed: int, block_scenes: int | None = None) -> np.ndarray:
        """(len,) int64 shuffled sample order that loads each scene once per pass (scenes in
        shuffled blocks of `block_scenes`, default the cache size; samples mixed per block).
        Use it for a sampler when the split has many more scenes than the cache holds."""
        return scene_local_order(self._samples[:, 0], seed, block_scenes or self._cache_size)

    def heading_change(self, index: int) -> float:
        """Largest absolute ego heading change (rad) over the sample's waypoints."""
        self._need_future(index, "future heading")
        scene_index, t = self.sample_key(index)
        return heading_change(self.scene(scene_index), t, self.waypoint_steps(index))

    def turning(self, index: int, threshold_deg: float = 30.0) -> bool:
        """Sample belongs to the turning subset: heading change over the horizon > threshold."""
        return self.heading_change(index) > np.deg2rad(threshold_deg)

    # -- loading ----------------------------------------------------------------------------
    def _load(self, scene_index: int) -> _LoadedScene:
        hit = self._cache.get(scene_index)
        if hit is not None:
            self._cache.move_to_end(scene_index)
            return hit
        entry = self.entries[scene_index]
        path = self.folder / entry.file
        scene = scene_from_bytes(verified_bytes(path, entry.sha256, self._repair), path)
        if scene.num_steps != entry.frames:
            raise DatasetError(f"{self.folder / entry.file}: {scene.num_steps} frames, the "
                               f"manifest says {entry.frames}; regenerate the data folder")
        times = scene.metadata.extra.get(STEP_TIMES_KEY)
        if times is not None:
            times = np.asarray(times, np.float64)
            if times.shape != (scene.num_steps,):
                raise DatasetError(f"{self.folder / entry.file}: metadata.extra."
                                   f"{STEP_TIMES_KEY} has {times.size} entries, the scene "
                                   f"{scene.num_steps} frames")
        loaded = _LoadedScene(scene, build_map_arrays(scene), times)
        self._cache[scene_index] = loaded
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return loaded

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_cache"] = OrderedDict()  # workers start with an empty cache of their own
        state["_memo"] = {}
        return state

    # -- samples ----------------------------------------------------------------------------
    def __getitem__(self, index: int) -> Sample:
        if not -len(self) <= index < len(self):
            raise IndexError(f"sample {index} out of range ({len(self)} samples)")
        index = int(index) % len(self)
        sample = self._memo.get(index)
        if sample is None:
            sample = self._build(index)
            if len(self._memo) < self._memo_size:
                self._memo[index] = sample
        return sample

    def perturbed(self, index: int, lateral: float, heading: float, return_time: float,
                  min_speed: float, longitudinal: float = 0.0) -> Sample | None:
        """Sample `index` built, by the same code as `dataset[index]`, from its scene with the
        ego at t moved `lateral` m to the left and `longitudinal` m ahead and turned `heading`
        rad, the future returning
        to the logged one over `return_time` s (`momworld.data.augment.perturbed_scene`); its
        candidate sub-scores are marked invalid. None (nothing perturbed) for a target-free
        sample or where the perturbation does not apply (ego below `min_speed` m/s)."""
        from momworld.data.augment import perturbed_scene

        index = int(index) % len(self)
        if self._target_free[index]:
            return None
        scene_index, t = self.sample_key(index)
        loaded = self._load(scene_index)
        moved = perturbed_scene(loaded.scene, t, lateral, heading, return_time, min_speed,
                                longitudinal)
        if moved is None:
            return None
        sample = self._build(index, moved)
        if sample.targets.candidate_scores is not None:  # they belong to the logged start
            sample.targets.candidate_scores = np.zeros_like(sample.targets.candidate_scores)
            sample.targets.candidate_scores_valid = False
        return sample

    def recovery(self, index: int) -> Sample | None:
        """Sample `index` from its fixed recovery start (`momworld.data.augment.recovery_draw`
        with the recovery cache's ranges), with that start's cached sub-scores: `perturbed` at
        the cache's draw, scored. None where the cache has no start for it (the ego too slow
        to steer back) or for a target-free sample. Needs `recovery_scores`."""
        from momworld.data.augment import recovery_draw

        cache = self._recovery_scores
        if cache is None:
            raise DatasetError("recovery(): this dataset has no recovery target cache "
                               "(recovery_scores)")
        index = int(index) % len(self)
        if self._target_free[index] or not cache.available(index):
            return None
        spec = cache.spec.recovery
        lateral, heading, longitudinal = recovery_draw(
            spec["seed"], index, spec["lateral"], spec["heading_deg"],
            spec.get("longitudinal", 0.0))
        sample = self.perturbed(index, lateral, heading, spec["return_time"], spec["min_speed"],
                                longitudinal)
        if sample is None:  # the cache and the scene disagree: never train on a mismatch
            raise DatasetError(f"sample {index}: the recovery cache {cache.folder} scored a "
                               "perturbed start that the scene does not allow; rebuild it")
        if sample.targets.candidate_scores is not None:
            sample.targets.candidate_scores = np.asarray(cache(index), np.float64)
            sample.targets.candidate_scores_valid = True
        return sample

    def _build(self, index: int, scene: Scene | None = None) -> Sample:
        """Sample `index`, from its logged scene or from `scene` (the same scene with the ego
        moved: `perturbed`; map, agents and lights are the logged ones)."""
        scene_index, t = self.sample_key(index)
        loaded = self._load(scene_index)
        scene = loaded.scene if scene is None else scene
        steps, cfg = self._steps[scene_index], self.config
        valid = history_valid(t, steps.history, steps.dt, loaded.step_times)
        meta = SampleMetaArrays(scene_index, t, scene.ego.states[t, : EgoIndex.HEADING + 1].copy(),
                                scene.metadata.scene_id)
        if self._target_free[index]:  # planner inputs only: the frame at t and its history
            obs, _ = encode_observations(scene, loaded.map_arrays,
                                         np.array([t, t - steps.history if valid else t]), cfg)
            return Sample(SampleInputs(obs[0], obs[1], float(valid)), None, meta)
        rollout = t + steps.rollout * np.arange(1, cfg.rollout_steps + 1)  # (H,)
        waypoints = t + steps.waypoint * np.arange(1, cfg.num_waypoints + 1)  # (T,)
        # one vectorised pass over [t, history, rollout steps]; where v_t = 0 the history
        # frame is the current one (Eq. app_temporal_fallback)
        frames = np.concatenate([[t, t - steps.history if valid else t], rollout])
        obs, slots = encode_observations(scene, loaded.map_arrays, frames, cfg)
        agents, presence = future_agents(scene, t, rollout, slots.column[0])
        boxes, box_mask = eval_boxes(scene, t, waypoints, cfg.max_eval_boxes)
        targets = SampleTargets(
            trajectory=trajectory(scene, t, waypoints),
            future_observations=obs[2:],
            future_ego=future_ego(scene, t, rollout),
            future_agents=agents,
            future_presence=presence,
            eval_boxes=boxes,
            eval_boxes_mask=box_mask,
            candidate_scores=self._scores(index),
            # a closed-loop sample without a label: its future is the planner's own
            trajectory_valid=loaded.scene.metadata.extra.get(LABEL_KEY) != UNLABELLED)
        return Sample(SampleInputs(obs[0], obs[1], float(valid)), targets, meta)

    def _scores(self, index: int) -> np.ndarray | None:
        if self._candidate_scores is None:
            return None
        scores = np.asarray(self._candidate_scores(index), np.float64)
        n = None if self.vocab is None else len(self.vocab)
        if scores.ndim != 2 or scores.shape[1] != 7 or (n is not None and scores.shape[0] != n):
            raise DatasetError(f"candidate_scores({index}): expected ({n or 'N'}, 7), got "
                               f"{scores.shape}; rebuild the target cache for this vocabulary")
        return scores
