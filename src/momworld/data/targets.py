"""Ground truth of a sample (kept apart from the planner's features): the expert trajectory,
future ego and slot-agent states, and every agent box the metrics need. All in the ego frame at
the planning step t.

Glossary: T waypoints, H rollout steps, A agent slots, E evaluation boxes.
"""

from __future__ import annotations

import numpy as np

from momworld.data.batch import FutureAgentIndex, FutureEgoIndex
from momworld.data.geometry import pose_to_local, rotate, wrap_angle
from momworld.data.schema import AgentIndex, EgoIndex, Scene

__all__ = ["eval_boxes", "future_agents", "future_ego", "heading_change", "is_turning",
           "trajectory"]


def _pose(scene: Scene, step: int) -> np.ndarray:
    return scene.ego.states[step, : EgoIndex.HEADING + 1]


def trajectory(scene: Scene, step: int, waypoint_index: np.ndarray) -> np.ndarray:
    """(T, 3) expert x, y, heading at log steps `waypoint_index` (T,), frame of `step`."""
    poses = scene.ego.states[waypoint_index, : EgoIndex.HEADING + 1]
    return pose_to_local(poses, _pose(scene, step))


def future_ego(scene: Scene, step: int, rollout_index: np.ndarray) -> np.ndarray:
    """(H, 4) `FutureEgoIndex`: x, y, heading (frame of `step`) and speed at `rollout_index`."""
    out = np.zeros((len(rollout_index), len(FutureEgoIndex)))
    out[:, : FutureEgoIndex.HEADING + 1] = trajectory(scene, step, rollout_index)
    out[:, FutureEgoIndex.SPEED] = scene.ego.speed[rollout_index]
    return out


def future_agents(scene: Scene, step: int, rollout_index: np.ndarray,
                  slot_column: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The current slots' agents, tracked by agent column, at `rollout_index` (H,).

    slot_column (A,) int64 column in `scene.agents` (-1: empty slot).
    -> states (H, A, 5) `FutureAgentIndex` in the frame of `step`, presence (H, A) float.
    """
    origin = _pose(scene, step)
    column = np.maximum(slot_column, 0)
    filled = slot_column >= 0
    if scene.agents.num_agents == 0:
        h, a = len(rollout_index), len(slot_column)
        return np.zeros((h, a, len(FutureAgentIndex))), np.zeros((h, a))
    st = scene.agents.states[rollout_index][:, column]  # (H, A, 7)
    present = scene.agents.valid[rollout_index][:, column] & filled[None]  # (H, A)
    out = np.zeros((*present.shape, len(FutureAgentIndex)))
    out[..., : FutureAgentIndex.HEADING + 1] = pose_to_local(
        st[..., : AgentIndex.HEADING + 1], origin)
    out[..., FutureAgentIndex.VX: FutureAgentIndex.VY + 1] = rotate(
        st[..., AgentIndex.VX: AgentIndex.VY + 1], -origin[2])
    return np.where(present[..., None], out, 0.0), present.astype(np.float64)


def eval_boxes(scene: Scene, step: int, waypoint_index: np.ndarray,
               max_boxes: int) -> tuple[np.ndarray, np.ndarray]:
    """Every GT agent box at each waypoint step, for the open-loop collision metric.

    At each waypoint the `max_boxes` agents nearest to the expert's own position at that step
    are kept (whatever their class or range), nearest first.
    -> boxes (T, E, 5) x, y, heading, length, width in the frame of `step`, mask (T, E) bool.
    """
    t = len(waypoint_index)
    boxes = np.zeros((t, max_boxes, 5))
    mask = np.zeros((t, max_boxes), bool)
    if scene.agents.num_agents == 0:
        return boxes, mask
    origin = _pose(scene, step)
    st = scene.agents.states[waypoint_index]  # (T, A_all, 7)
    valid = scene.agents.valid[waypoint_index]
    local = pose_to_local(st[..., : AgentIndex.HEADING + 1], origin)  # (T, A_all, 3)
    ego_xy = trajectory(scene, step, waypoint_index)[:, None, :2]  # (T, 1, 2)
    gap = local[..., :2] - ego_xy
    key = np.where(valid, np.hypot(gap[..., 0], gap[..., 1]), np.inf)
    order = np.argsort(key, axis=1, kind="stable")[:, :max_boxes]  # (T, E')
    keep = np.take_along_axis(key, order, axis=1) < np.inf
    n = order.shape[1]
    picked = np.concatenate([local, st[..., AgentIndex.LENGTH:]], axis=-1)  # (T, A_all, 5)
    picked = np.take_along_axis(picked, order[..., None], axis=1)
    boxes[:, :n] = np.where(keep[..., None], picked, 0.0)
    mask[:, :n] = keep
    return boxes, mask


def heading_change(scene: Scene, step: int, waypoint_index: np.ndarray) -> float:
    """Largest absolute ego heading change (rad) from `step` over the waypoints."""
    heading = scene.ego.heading
    return float(np.abs(wrap_angle(heading[waypoint_index] - heading[step])).max(initial=0.0))


def is_turning(trajectory_local, threshold_deg: float = 30.0):
    """Turning subset from expert trajectories in the ego frame at t: (..., T, 3) numpy array or
    torch tensor -> (...) bool, largest |heading| over the waypoints > threshold."""
    heading = trajectory_local[..., 2]
    return abs(heading).amax(-1) > np.deg2rad(threshold_deg) if hasattr(heading, "amax") \
        else np.abs(heading).max(-1) > np.deg2rad(threshold_deg)
