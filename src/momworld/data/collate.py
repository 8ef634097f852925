"""One sample in numpy (inputs, targets and meta kept apart) and `collate` into a `Batch`.

Glossary: B batch, H rollout steps, T waypoints, A agent slots, E evaluation boxes,
N vocabulary candidates.

A target-free sample (`targets` None: a frame whose future is not logged, see
`MomWorldDataset(targets="optional")`) can only be planned: `collate` refuses it, so no
training step or open-loop score ever sees one; `collate_inputs` batches the planner inputs of
any samples (`Batch.targets` None).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from momworld.data.batch import Batch, Observation, PlannerInputs, PlanningTargets, SampleMeta
from momworld.data.errors import DatasetError
from momworld.data.features import ObservationArrays

__all__ = ["Sample", "SampleInputs", "SampleMetaArrays", "SampleTargets", "TargetFreeError",
           "collate", "collate_inputs", "stack_observations"]


class TargetFreeError(DatasetError):
    """Target-free samples (no logged future) reached training or scoring."""


@dataclass
class SampleInputs:
    """What the planner may see: observations at t and t - history_interval, v_t in {0, 1}."""

    current: ObservationArrays
    history: ObservationArrays
    history_valid: float


@dataclass
class SampleTargets:
    """Ground truth of one sample (shapes without the batch dim, see `PlanningTargets`).

    trajectory (T, 3); future_observations (leading dim H); future_ego (H, 4);
    future_agents (H, A, 5); future_presence (H, A); eval_boxes (T, E, 5);
    eval_boxes_mask (T, E); candidate_scores (N, 7) or None; candidate_scores_valid False
    when the scores do not belong to this sample (a perturbed ego start,
    `momworld.data.augment`): the sub-score loss leaves it out. trajectory_valid False when
    the ego's logged future is no example to imitate (a closed-loop sample without a label,
    `momworld.sim.aggregate`): the imitation and MoFlow losses leave it out.
    """

    trajectory: np.ndarray
    future_observations: ObservationArrays
    future_ego: np.ndarray
    future_agents: np.ndarray
    future_presence: np.ndarray
    eval_boxes: np.ndarray
    eval_boxes_mask: np.ndarray
    candidate_scores: np.ndarray | None = None
    candidate_scores_valid: bool = True
    trajectory_valid: bool = True


@dataclass
class SampleMetaArrays:
    """scene_index, time_index (log step t), ego_pose (3,) global x, y, heading at t."""

    scene_index: int
    time_index: int
    ego_pose: np.ndarray
    scene_id: str


@dataclass
class Sample:
    inputs: SampleInputs
    targets: SampleTargets | None  # None: target-free (planner inputs only)
    meta: SampleMetaArrays


def _tensor(arrays: list[np.ndarray]) -> torch.Tensor:
    """Stack along a new batch dim: floats -> float32, ints -> int64, bools stay bool. The
    cast happens while stacking (one pass, no float64 batch in between; each element is
    rounded exactly as `astype` rounds it)."""
    kind = np.result_type(*{np.asarray(a).dtype for a in arrays})
    if kind == bool:
        return torch.from_numpy(np.stack(arrays))
    dtype = np.int64 if np.issubdtype(kind, np.integer) else np.float32
    return torch.from_numpy(np.stack(arrays, dtype=dtype, casting="unsafe"))


def stack_observations(obs: list[ObservationArrays]) -> Observation:
    """Observations (each with the same leading dims) stacked along a new first dim."""
    return Observation(**{f.name: _tensor([getattr(o, f.name) for o in obs])
                          for f in fields(ObservationArrays)})


def _candidate_scores(targets: list[SampleTargets]) -> torch.Tensor | None:
    present = [t.candidate_scores is not None for t in targets]
    if not any(present):
        return None
    if not all(present):
        raise ValueError("collate: some samples have candidate_scores and some do not; "
                         "build all samples of a batch with the same target cache")
    return _tensor([t.candidate_scores for t in targets])


def _candidate_scores_valid(targets: list[SampleTargets]) -> torch.Tensor | None:
    """(B,) bool when some sample's scores are not its own, else None (all valid)."""
    valid = [bool(t.candidate_scores_valid) for t in targets]
    return None if all(valid) else torch.tensor(valid, dtype=torch.bool)


def _trajectory_valid(targets: list[SampleTargets]) -> torch.Tensor | None:
    """(B,) bool when some sample's trajectory is no example to imitate, else None (all are)."""
    valid = [bool(t.trajectory_valid) for t in targets]
    return None if all(valid) else torch.tensor(valid, dtype=torch.bool)


def _inputs_and_meta(samples: list[Sample]) -> tuple[PlannerInputs, SampleMeta]:
    inputs = [s.inputs for s in samples]
    meta = [s.meta for s in samples]
    planner_inputs = PlannerInputs(
        current=stack_observations([x.current for x in inputs]),
        history=stack_observations([x.history for x in inputs]),
        history_valid=torch.tensor([float(x.history_valid) for x in inputs],
                                   dtype=torch.float32))
    sample_meta = SampleMeta(
        scene_index=torch.tensor([m.scene_index for m in meta], dtype=torch.int64),
        time_index=torch.tensor([m.time_index for m in meta], dtype=torch.int64),
        ego_pose=torch.from_numpy(np.stack([m.ego_pose for m in meta]).astype(np.float64)),
        scene_ids=[m.scene_id for m in meta])
    return planner_inputs, sample_meta


def collate_inputs(samples: list[Sample]) -> Batch:
    """The planner inputs and meta of `samples` (with or without targets) as a `Batch` whose
    `targets` is None: for planning only."""
    if not samples:
        raise ValueError("collate_inputs: empty list of samples")
    planner_inputs, sample_meta = _inputs_and_meta(samples)
    return Batch(planner_inputs, None, sample_meta)


def collate(samples: list[Sample]) -> Batch:
    """Stack samples into a typed `Batch` (float32 features, float64 `meta.ego_pose`); a
    target-free sample is refused (`TargetFreeError`, naming its scene)."""
    if not samples:
        raise ValueError("collate: empty list of samples")
    free = [s.meta.scene_id for s in samples if s.targets is None]
    if free:
        raise TargetFreeError(
            f"{len(free)} of {len(samples)} samples are target-free (no logged future; scene "
            f"{', '.join(free[:3])}{', ...' if len(free) > 3 else ''}): training and open-loop "
            "scoring need targets; plan them only (collate_inputs, `momworld export "
            "navsim-submission`), or build the dataset with targets='required', which leaves "
            "them out")
    targets = [s.targets for s in samples]
    planner_inputs, sample_meta = _inputs_and_meta(samples)
    planning_targets = PlanningTargets(
        trajectory=_tensor([t.trajectory for t in targets]),
        future_observations=stack_observations([t.future_observations for t in targets]),
        future_ego=_tensor([t.future_ego for t in targets]),
        future_agents=_tensor([t.future_agents for t in targets]),
        future_presence=_tensor([t.future_presence for t in targets]),
        eval_boxes=_tensor([t.eval_boxes for t in targets]),
        eval_boxes_mask=_tensor([t.eval_boxes_mask for t in targets]),
        candidate_scores=_candidate_scores(targets),
        candidate_scores_valid=_candidate_scores_valid(targets),
        trajectory_valid=_trajectory_valid(targets))
    return Batch(planner_inputs, planning_targets, sample_meta)
