"""Typed training/planning batches: what the planner may see, kept apart from the targets.

Glossary: B batch, H world-model rollout steps, T waypoints, A agent slots, L map polylines,
P points per polyline. Everything is in the ego frame at the planning time t (x forward,
y left, heading counter-clockwise), except the history observation and each future
observation, which are in their own ego frames (what the encoder saw, or would have seen, then).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from enum import IntEnum

import torch

__all__ = [
    "Batch",
    "BatchError",
    "EgoStatusIndex",
    "FutureAgentIndex",
    "FutureEgoIndex",
    "MapAttrIndex",
    "Observation",
    "PlannerInputs",
    "PlanningTargets",
    "SampleMeta",
    "SubScore",
    "TrajIndex",
]


class BatchError(ValueError):
    """A batch field has the wrong shape or holds NaN/inf."""


class TrajIndex(IntEnum):
    X = 0
    Y = 1
    HEADING = 2


class EgoStatusIndex(IntEnum):
    """`Observation.ego_status`: velocity and acceleration in the ego frame, yaw rate."""

    VX = 0
    VY = 1
    AX = 2
    AY = 3
    YAW_RATE = 4


class MapAttrIndex(IntEnum):
    """`Observation.map_attrs`: per-polyline attributes."""

    IS_CONNECTOR = 0
    ON_ROUTE = 1
    LIGHT_GREEN = 2
    LIGHT_YELLOW = 3
    LIGHT_RED = 4
    SPEED_LIMIT = 5  # m/s
    WIDTH = 6  # m


class FutureEgoIndex(IntEnum):
    X = 0
    Y = 1
    HEADING = 2
    SPEED = 3


class SubScore(IntEnum):
    """PDM sub-scores predicted per candidate (PROTOCOLS.md section 4)."""

    NC = 0
    DAC = 1
    TTC = 2
    EP = 3
    DDC = 4
    LK = 5
    TLC = 6


class FutureAgentIndex(IntEnum):
    X = 0
    Y = 1
    HEADING = 2
    VX = 3
    VY = 4


def _to(obj, device):
    kwargs = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, torch.Tensor):
            v = v.to(device)
        elif v is not None and hasattr(v, "to") and hasattr(v, "__dataclass_fields__"):
            v = v.to(device)
        kwargs[f.name] = v
    return replace(obj, **kwargs)


def _finite(name: str, t: torch.Tensor) -> None:
    if t.is_floating_point() and not bool(torch.isfinite(t).all()):
        raise BatchError(f"{name}: contains NaN or inf")


def _shape(name: str, t: torch.Tensor, expected: tuple) -> None:
    if tuple(t.shape) != tuple(expected):
        raise BatchError(f"{name}: expected shape {tuple(expected)}, got {tuple(t.shape)}")


@dataclass
class Observation:
    """What the encoder sees at one frame. Leading dims `*S` are (B,) or (B, H).

    agents:     (*S, A, 7) x, y, heading, vx, vy, length, width (`AgentIndex` order).
    agent_types:(*S, A) int64 `AgentType`.
    agent_mask: (*S, A) bool, slot holds an agent (slots are nearest first).
    map_points: (*S, L, P, 2) polyline points (lane/connector centrelines), resampled.
    map_attrs:  (*S, L, 7) see `MapAttrIndex`.
    map_mask:   (*S, L) bool.
    ego_status: (*S, 5) see `EgoStatusIndex`.
    command:    (*S,) int64 `Command` (route-based navigation command).
    """

    agents: torch.Tensor
    agent_types: torch.Tensor
    agent_mask: torch.Tensor
    map_points: torch.Tensor
    map_attrs: torch.Tensor
    map_mask: torch.Tensor
    ego_status: torch.Tensor
    command: torch.Tensor

    @property
    def lead_shape(self) -> tuple[int, ...]:
        return tuple(self.command.shape)

    def validate(self, name: str = "observation") -> None:
        s = self.lead_shape
        a = self.agents.shape[len(s)]
        lines, points = self.map_points.shape[len(s)], self.map_points.shape[len(s) + 1]
        _shape(f"{name}.agents", self.agents, (*s, a, 7))
        _shape(f"{name}.agent_types", self.agent_types, (*s, a))
        _shape(f"{name}.agent_mask", self.agent_mask, (*s, a))
        _shape(f"{name}.map_points", self.map_points, (*s, lines, points, 2))
        _shape(f"{name}.map_attrs", self.map_attrs, (*s, lines, len(MapAttrIndex)))
        _shape(f"{name}.map_mask", self.map_mask, (*s, lines))
        _shape(f"{name}.ego_status", self.ego_status, (*s, len(EgoStatusIndex)))
        for f in fields(self):
            _finite(f"{name}.{f.name}", getattr(self, f.name))

    def flatten(self) -> Observation:
        """(B, H, ...) -> (B*H, ...)."""
        n = len(self.lead_shape)
        return Observation(**{f.name: getattr(self, f.name).flatten(0, n - 1) for f in fields(self)})

    def to(self, device) -> Observation:
        return _to(self, device)


@dataclass
class PlannerInputs:
    """Everything the planner may see at time t.

    current:       Observation at t, leading dims (B,).
    history:       Observation at t - history_interval (one planning interval earlier), (B,),
                   in the ego frame of that earlier step (as the encoder saw it then).
    history_valid: (B,) float in {0, 1}: v_t (paper Eq. app_temporal_fallback); 0 at a scene's
                   first frame, a missing predecessor or a broken frame interval. Where 0, the
                   history tensors are a copy of `current`.
    """

    current: Observation
    history: Observation
    history_valid: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.history_valid.shape[0])

    def validate(self) -> None:
        self.current.validate("inputs.current")
        self.history.validate("inputs.history")
        _shape("inputs.history_valid", self.history_valid, (self.batch_size,))

    def to(self, device) -> PlannerInputs:
        return _to(self, device)


@dataclass
class PlanningTargets:
    """Ground truth, used only by losses and metrics.

    trajectory:          (B, T, 3) expert future at the preset's waypoints (x, y, heading).
    future_observations: Observation with leading dims (B, H), each in its own ego frame.
    future_ego:          (B, H, 4) ego x, y, heading, speed at each rollout step (frame t).
    future_agents:       (B, H, A, 5) slot agents' x, y, heading, vx, vy (frame t).
    future_presence:     (B, H, A) float, slot agent exists at that step.
    eval_boxes:          (B, T, E, 5) x, y, heading, length, width of every GT agent at each
                         waypoint time (frame t), for the open-loop collision metric.
    eval_boxes_mask:     (B, T, E) bool.
    candidate_scores:    (B, N, 7) float or None: cached PDM sub-score targets of every
                         vocabulary entry in `SubScore` order (NC, DAC, TTC, EP, DDC, LK, TLC),
                         present when the data folder has a target cache for the vocabulary.
    candidate_scores_valid: (B,) bool or None (all valid): False where a sample's scores are
                         not its own (a perturbed ego start); the sub-score loss skips it.
    trajectory_valid:    (B,) bool or None (all valid): False where the trajectory is no
                         example to imitate (an unlabelled closed-loop sample); the imitation
                         and MoFlow losses skip it.
    """

    trajectory: torch.Tensor
    future_observations: Observation
    future_ego: torch.Tensor
    future_agents: torch.Tensor
    future_presence: torch.Tensor
    eval_boxes: torch.Tensor
    eval_boxes_mask: torch.Tensor
    candidate_scores: torch.Tensor | None = None
    candidate_scores_valid: torch.Tensor | None = None
    trajectory_valid: torch.Tensor | None = None

    def validate(self) -> None:
        b, t = self.trajectory.shape[:2]
        _shape("targets.trajectory", self.trajectory, (b, t, 3))
        self.future_observations.validate("targets.future_observations")
        h = self.future_ego.shape[1]
        _shape("targets.future_ego", self.future_ego, (b, h, len(FutureEgoIndex)))
        a = self.future_agents.shape[2]
        _shape("targets.future_agents", self.future_agents, (b, h, a, len(FutureAgentIndex)))
        _shape("targets.future_presence", self.future_presence, (b, h, a))
        e = self.eval_boxes.shape[2]
        _shape("targets.eval_boxes", self.eval_boxes, (b, t, e, 5))
        _shape("targets.eval_boxes_mask", self.eval_boxes_mask, (b, t, e))
        for f in ("trajectory", "future_ego", "future_agents", "future_presence", "eval_boxes"):
            _finite(f"targets.{f}", getattr(self, f))
        if self.candidate_scores is not None:
            if self.candidate_scores.shape[0] != b or self.candidate_scores.shape[-1] != len(SubScore):
                raise BatchError(f"targets.candidate_scores: expected (B, N, {len(SubScore)}), "
                                 f"got {tuple(self.candidate_scores.shape)}")
            _finite("targets.candidate_scores", self.candidate_scores)
        if self.candidate_scores_valid is not None:
            if self.candidate_scores is None:
                raise BatchError("targets.candidate_scores_valid without candidate_scores")
            _shape("targets.candidate_scores_valid", self.candidate_scores_valid, (b,))
        if self.trajectory_valid is not None:
            _shape("targets.trajectory_valid", self.trajectory_valid, (b,))

    def to(self, device) -> PlanningTargets:
        return _to(self, device)


@dataclass
class SampleMeta:
    """Where each sample comes from (not model input).

    scene_index: (B,) int64 index of the scene in the dataset's manifest.
    time_index:  (B,) int64 log step t of the planning time.
    ego_pose:    (B, 3) float64 global ego pose at t (to move plans between frames).
    scene_ids:   B strings.
    """

    scene_index: torch.Tensor
    time_index: torch.Tensor
    ego_pose: torch.Tensor
    scene_ids: list[str] = field(default_factory=list)

    def to(self, device) -> SampleMeta:
        return self  # metadata stays on the CPU


@dataclass
class Batch:
    inputs: PlannerInputs
    targets: PlanningTargets | None  # None: planner inputs only (`collate_inputs`)
    meta: SampleMeta

    @property
    def batch_size(self) -> int:
        return self.inputs.batch_size

    def validate(self) -> None:
        self.inputs.validate()
        if self.targets is not None:
            self.targets.validate()

    def require_targets(self, what: str) -> PlanningTargets:
        """The targets, or a `BatchError` saying that `what` cannot run on a batch without
        them (target-free samples: planner inputs only)."""
        if self.targets is None:
            raise BatchError(f"{what} needs targets, and this batch has none (target-free "
                             "samples, no logged future: they can only be planned)")
        return self.targets

    def to(self, device) -> Batch:
        return Batch(self.inputs.to(device),
                     None if self.targets is None else self.targets.to(device), self.meta)
