"""Planner-visible features of a frame: what the encoder sees (paper Sec. 3, scene input).

`encode_observations` turns K log steps of one scene into K observations, each in the ego frame
of its own step: the nearest agents (slots nearest first, padded and masked), the map polylines
within a radius with their attributes and light states, the ego status and the route command.
Everything is vectorised over the K frames; nothing reads a step other than the one encoded.

Glossary: K frames, A agent slots, L polylines, P points per polyline.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from momworld.data.batch import EgoStatusIndex
from momworld.data.config import DataConfig
from momworld.data.geometry import rotate, wrap_angle
from momworld.data.map_features import MapArrays, select_polylines
from momworld.data.schema import AgentIndex, EgoIndex, Scene

__all__ = ["AgentSlots", "ObservationArrays", "encode_observations", "nearest_agent_slots"]


@dataclass
class ObservationArrays:
    """numpy twin of `momworld.data.batch.Observation`, leading dims `*S` ((), (K,) or (H,)).

    agents (*S, A, 7) float64 `AgentIndex` order in the frame's ego frame; agent_types (*S, A)
    int64; agent_mask (*S, A) bool; map_points (*S, L, P, 2); map_attrs (*S, L, 7);
    map_mask (*S, L) bool; ego_status (*S, 5); command (*S,) int64.
    """

    agents: np.ndarray
    agent_types: np.ndarray
    agent_mask: np.ndarray
    map_points: np.ndarray
    map_attrs: np.ndarray
    map_mask: np.ndarray
    ego_status: np.ndarray
    command: np.ndarray

    def __getitem__(self, item) -> ObservationArrays:
        """Index the leading dimension: `obs[0]`, `obs[1:]`."""
        return ObservationArrays(**{f.name: getattr(self, f.name)[item] for f in fields(self)})


@dataclass
class AgentSlots:
    """Agent slots per frame: features (K, A, 7) in that frame's ego frame, types (K, A),
    mask (K, A), column (K, A) int64 agent column in `scene.agents` (-1 for an empty slot)."""

    features: np.ndarray
    types: np.ndarray
    mask: np.ndarray
    column: np.ndarray


def nearest_agent_slots(scene: Scene, poses: np.ndarray, time_index: np.ndarray,
                        radius: float, num_slots: int) -> AgentSlots:
    """The `num_slots` nearest valid agents within `radius` of each pose (K, 3), nearest first,
    at log steps `time_index` (K,); ties keep the scene's column order."""
    k = len(poses)
    states = scene.agents.states[time_index]  # (K, A_all, 7)
    valid = scene.agents.valid[time_index]  # (K, A_all)
    # a padding column guarantees at least num_slots columns to gather from
    pad = max(num_slots - states.shape[1], 1)
    states = np.concatenate([states, np.zeros((k, pad, states.shape[2]))], axis=1)
    valid = np.concatenate([valid, np.zeros((k, pad), bool)], axis=1)
    types = np.concatenate([scene.agents.types, np.zeros(pad, np.int64)])
    xy = rotate(states[..., :2] - poses[:, None, :2], -poses[:, 2, None])  # (K, A_all, 2)
    dist = np.hypot(xy[..., 0], xy[..., 1])
    key = np.where(valid & (dist <= radius), dist, np.inf)
    order = np.argsort(key, axis=1, kind="stable")[:, :num_slots]  # (K, A)
    mask = np.take_along_axis(key, order, axis=1) < np.inf
    picked = np.take_along_axis(states, order[..., None], axis=1)  # (K, A, 7)
    feats = np.zeros((k, num_slots, len(AgentIndex)))
    feats[..., :2] = np.take_along_axis(xy, order[..., None], axis=1)
    feats[..., AgentIndex.HEADING] = wrap_angle(picked[..., AgentIndex.HEADING]
                                                - poses[:, 2, None])
    vel = rotate(picked[..., AgentIndex.VX: AgentIndex.VY + 1], -poses[:, 2, None])
    feats[..., AgentIndex.VX: AgentIndex.VY + 1] = vel
    feats[..., AgentIndex.LENGTH:] = picked[..., AgentIndex.LENGTH:]
    feats = np.where(mask[..., None], feats, 0.0)
    column = np.where(mask, order, -1)
    return AgentSlots(feats, np.where(mask, types[order], 0), mask, column)


def ego_status(scene: Scene, time_index: np.ndarray) -> np.ndarray:
    """(K, 5) `EgoStatusIndex`: velocity and acceleration rotated into each step's ego frame."""
    st = scene.ego.states[time_index]  # (K, 8)
    heading = st[:, EgoIndex.HEADING]
    out = np.zeros((len(time_index), len(EgoStatusIndex)))
    out[:, EgoStatusIndex.VX: EgoStatusIndex.VY + 1] = rotate(
        st[:, EgoIndex.VX: EgoIndex.VY + 1], -heading)
    out[:, EgoStatusIndex.AX: EgoStatusIndex.AY + 1] = rotate(
        st[:, EgoIndex.AX: EgoIndex.AY + 1], -heading)
    out[:, EgoStatusIndex.YAW_RATE] = st[:, EgoIndex.YAW_RATE]
    return out


def encode_observations(scene: Scene, map_arrays: MapArrays, time_index: np.ndarray,
                        config: DataConfig) -> tuple[ObservationArrays, AgentSlots]:
    """Observations at log steps `time_index` (K,), each in its own ego frame.

    Returns the observations (leading dim K) and the agent slots (for tracking slot agents
    into the future by column).
    """
    time_index = np.asarray(time_index, np.int64)
    poses = scene.ego.states[time_index, : EgoIndex.HEADING + 1]  # (K, 3)
    slots = nearest_agent_slots(scene, poses, time_index, config.agent_radius,
                                config.max_agents)
    lines = select_polylines(map_arrays, scene.light_states, poses, time_index,
                             config.map_radius, config.max_polylines,
                             config.points_per_polyline)
    obs = ObservationArrays(
        agents=slots.features,
        agent_types=slots.types.astype(np.int64),
        agent_mask=slots.mask,
        map_points=lines.points,
        map_attrs=lines.attrs,
        map_mask=lines.mask,
        ego_status=ego_status(scene, time_index),
        command=scene.commands[time_index].astype(np.int64),
    )
    return obs, slots
