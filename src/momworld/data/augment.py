"""Left-right mirroring of a training sample together with its map (`data.augment.mirror`).

A sample is mirrored about the x axis of its ego frame: every y coordinate, heading, lateral
velocity / acceleration and the yaw rate change sign, lane polylines keep their direction of
travel and their attributes (speed limit, width, route flag, light state: each light stays on
its own polyline), the route commands LEFT and RIGHT swap. Every observation of a sample is in
the ego frame of its own step, and mirroring each about its own x axis is the same as mirroring
the whole world about a line and re-encoding it, so the history, the future observations and
the targets stay consistent with each other. The world the mirrored sample shows drives on the
LEFT (the ego keeps its lane, which now lies left of the oncoming traffic): the augmentation
teaches left-hand traffic as well, which is the price of doubling the geometry the planner sees.

The cached candidate sub-scores (`targets/`) belong to the vocabulary entries in the unmirrored
scene: candidate k of the mirrored sample takes the scores of the entry nearest to k's mirror
image (`mirror_index`; exact for a mirror-symmetric vocabulary, `mirror_residual` says how far
from it a vocabulary is).

Glossary: N vocabulary entries, T waypoints.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from momworld.data.batch import EgoStatusIndex, FutureAgentIndex, FutureEgoIndex, TrajIndex
from momworld.data.collate import Sample, SampleInputs, SampleMetaArrays, SampleTargets
from momworld.data.features import ObservationArrays
from momworld.data.schema import AgentIndex, Command

__all__ = ["mirror_index", "mirror_observation", "mirror_residual", "mirror_sample"]

_SWAP_COMMAND = np.array([int(Command.RIGHT), int(Command.STRAIGHT), int(Command.LEFT),
                          int(Command.UNKNOWN)], np.int64)
assert [int(c) for c in Command] == [0, 1, 2, 3]


def _negate(array: np.ndarray, columns) -> np.ndarray:
    out = array.copy()
    out[..., list(columns)] = -out[..., list(columns)]
    return out


def mirror_observation(obs: ObservationArrays) -> ObservationArrays:
    """One observation (any leading dims) mirrored about its ego frame's x axis."""
    return ObservationArrays(
        agents=_negate(obs.agents, (AgentIndex.Y, AgentIndex.HEADING, AgentIndex.VY)),
        agent_types=obs.agent_types.copy(),
        agent_mask=obs.agent_mask.copy(),
        map_points=_negate(obs.map_points, (1,)),
        map_attrs=obs.map_attrs.copy(),
        map_mask=obs.map_mask.copy(),
        ego_status=_negate(obs.ego_status, (EgoStatusIndex.VY, EgoStatusIndex.AY,
                                            EgoStatusIndex.YAW_RATE)),
        command=_SWAP_COMMAND[obs.command])


def mirror_index(vocab: np.ndarray) -> np.ndarray:
    """(N,) int64: for each entry k of an (N, T, 3) vocabulary the entry nearest (mean
    waypoint distance) to k's mirror image (x, -y, -heading)."""
    xy = np.asarray(vocab, np.float64)[..., :2]
    mirrored = xy * np.array([1.0, -1.0])
    d = np.linalg.norm(mirrored[:, None] - xy[None], axis=-1).mean(-1)  # (N, N)
    return np.argmin(d, axis=1).astype(np.int64)


def mirror_residual(vocab: np.ndarray, index: np.ndarray | None = None) -> float:
    """Mean over entries of the mean waypoint distance (m) between an entry's mirror image and
    the entry `mirror_index` substitutes for it (0 for a mirror-symmetric vocabulary)."""
    xy = np.asarray(vocab, np.float64)[..., :2]
    index = mirror_index(vocab) if index is None else index
    return float(np.linalg.norm(xy * np.array([1.0, -1.0]) - xy[index], axis=-1).mean())


def mirror_sample(sample: Sample, index: np.ndarray | None = None) -> Sample:
    """A sample mirrored left-right with its map (module docstring). `index`: the vocabulary's
    `mirror_index`, needed when the sample carries candidate sub-scores."""
    t = sample.targets
    scores = t.candidate_scores
    if scores is not None:
        if index is None:
            raise ValueError("mirror_sample: the sample has candidate sub-scores; pass the "
                             "vocabulary's mirror_index")
        scores = scores[index]
    targets = SampleTargets(
        trajectory=_negate(t.trajectory, (TrajIndex.Y, TrajIndex.HEADING)),
        future_observations=mirror_observation(t.future_observations),
        future_ego=_negate(t.future_ego, (FutureEgoIndex.Y, FutureEgoIndex.HEADING)),
        future_agents=_negate(t.future_agents, (FutureAgentIndex.Y, FutureAgentIndex.HEADING,
                                                FutureAgentIndex.VY)),
        future_presence=t.future_presence.copy(),
        eval_boxes=_negate(t.eval_boxes, (1, 2)),  # x, y, heading, length, width
        eval_boxes_mask=t.eval_boxes_mask.copy(),
        candidate_scores=scores)
    inputs = SampleInputs(mirror_observation(sample.inputs.current),
                          mirror_observation(sample.inputs.history), sample.inputs.history_valid)
    meta: SampleMetaArrays = replace(sample.meta, ego_pose=_negate(sample.meta.ego_pose, (1, 2)))
    return Sample(inputs, targets, meta)
