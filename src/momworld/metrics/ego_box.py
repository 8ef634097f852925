"""The nuScenes-style open-loop ego box and a vectorised oriented-box overlap test.

PROTOCOLS.md section 1: the ego box is 4.084 m along its yaw and 1.85 m across, centred 0.5 m
ahead of the planned waypoint; the yaw of each waypoint comes from central differences over the
trajectory with the current position (the origin of the ego frame) prepended, the last waypoint
from a backward difference; a trajectory whose first and last waypoints are less than 0.5 m
apart is given the yaw of driving straight ahead (0 in the ego frame).

Two yaw rules (`YAW_RULES`) differ only where a difference is exactly zero (a trajectory that
stops: two waypoints on the same spot):
- "forward" (momworld): atan2 in the ego frame (x forward, y left), so a zero difference gives
  yaw 0, straight ahead;
- "lidar" (SparseDrive `planning_eval.py` `get_yaw`, MomAD `planning_eval_roboAD_6s.py`): atan2
  in the nuScenes LiDAR frame (x right = -y_ego, y forward = x_ego), so a zero difference gives
  yaw 0 there: the box points to the RIGHT (-pi/2 in the ego frame), its 0.5 m shift too. IEEE
  signed zeros follow their arithmetic: a difference of (-0, +0) in LiDAR axes gives pi there
  (the box points left). Everywhere else the two rules agree.

Glossary: B samples, T waypoints, E evaluation boxes.
"""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import box_corners

__all__ = [
    "EGO_CENTER_SHIFT",
    "EGO_LENGTH",
    "EGO_WIDTH",
    "STRAIGHT_AHEAD_DISTANCE",
    "YAW_RULES",
    "boxes_overlap",
    "ego_box_corners",
    "point_in_any_box",
    "waypoint_yaw",
]

EGO_LENGTH = 4.084
EGO_WIDTH = 1.85
EGO_CENTER_SHIFT = 0.5
STRAIGHT_AHEAD_DISTANCE = 0.5
YAW_RULES = ("forward", "lidar")


def waypoint_yaw(xy: np.ndarray, rule: str = "forward") -> np.ndarray:
    """Yaw of each waypoint in the ego frame, (..., T, 2) -> (..., T), by the rule above
    ("forward" or "lidar", see the module docstring)."""
    if rule not in YAW_RULES:
        raise ValueError(f"unknown yaw rule {rule!r}; use one of {YAW_RULES}")
    xy = np.asarray(xy, dtype=np.float64)
    if rule == "lidar":  # (x_lidar, y_lidar) = (-y_ego, x_ego); -(-y) restores y bit for bit
        xy = np.stack([-xy[..., 1], xy[..., 0]], axis=-1)
    origin = np.zeros_like(xy[..., :1, :])
    path = np.concatenate([origin, xy], axis=-2)  # (..., T + 1, 2)
    delta = np.empty_like(xy)
    delta[..., :-1, :] = path[..., 2:, :] - path[..., :-2, :]  # central, waypoints 1..T-1
    delta[..., -1, :] = path[..., -1, :] - path[..., -2, :]  # backward, last waypoint
    yaw = np.arctan2(delta[..., 1], delta[..., 0])
    span = np.linalg.norm(xy[..., -1, :] - xy[..., 0, :], axis=-1)  # (...,)
    if rule == "lidar":
        yaw = yaw - np.pi / 2  # LiDAR yaw -> ego yaw; straight ahead is pi/2 there
    return np.where((span < STRAIGHT_AHEAD_DISTANCE)[..., None], 0.0, yaw)


def ego_box_corners(xy: np.ndarray, yaw_rule: str = "forward") -> np.ndarray:
    """Corners (..., T, 4, 2) of the open-loop ego box at each waypoint of (..., T, 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    yaw = waypoint_yaw(xy, yaw_rule)
    cx = xy[..., 0] + EGO_CENTER_SHIFT * np.cos(yaw)
    cy = xy[..., 1] + EGO_CENTER_SHIFT * np.sin(yaw)
    return box_corners(cx, cy, yaw, EGO_LENGTH, EGO_WIDTH)


def _edge_axes(corners: np.ndarray) -> np.ndarray:
    """Unit normals (..., 2, 2) of a rectangle's two edge directions, corners (..., 4, 2)."""
    edges = np.stack([corners[..., 1, :] - corners[..., 0, :],
                      corners[..., 2, :] - corners[..., 1, :]], axis=-2)  # (..., 2, 2)
    norm = np.linalg.norm(edges, axis=-1, keepdims=True)
    return edges / np.maximum(norm, 1e-12)


def boxes_overlap(a: np.ndarray, b: np.ndarray, tolerance: float = 1e-9) -> np.ndarray:
    """Whether rectangles intersect (touching counts), by the separating-axis theorem.

    a, b: corners (..., 4, 2) broadcastable against each other (e.g. (B, T, 1, 4, 2) against
    (B, T, E, 4, 2)). Two rectangles are apart only if their projections on one of the four
    edge directions are separated by a gap larger than `tolerance` metres, so boxes that share
    an edge or a corner count as touching. Returns the broadcast leading shape, bool.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    shape = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    axes = np.concatenate([np.broadcast_to(_edge_axes(a), (*shape, 2, 2)),
                           np.broadcast_to(_edge_axes(b), (*shape, 2, 2))], axis=-2)  # (..., 4, 2)
    proj_a = np.einsum("...cd,...kd->...kc", a, axes)  # (..., 4 axes, 4 corners)
    proj_b = np.einsum("...cd,...kd->...kc", b, axes)
    gap = np.maximum(proj_b.min(-1) - proj_a.max(-1), proj_a.min(-1) - proj_b.max(-1))
    return ~(gap > tolerance).any(-1)


def point_in_any_box(xy: np.ndarray, boxes: np.ndarray, boxes_mask: np.ndarray) -> np.ndarray:
    """Whether each point lies in (or on the edge of) any valid box: the centre-point test.

    xy: (B, K, 2) points; boxes: (B, K, E, 5) x, y, heading, length, width; boxes_mask:
    (B, K, E) bool. Returns (B, K) bool.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    offset = np.asarray(xy, dtype=np.float64)[:, :, None] - boxes[..., :2]  # (B, K, E, 2)
    c, s = np.cos(boxes[..., 2]), np.sin(boxes[..., 2])
    along = c * offset[..., 0] + s * offset[..., 1]  # (B, K, E) in each box's frame
    across = -s * offset[..., 0] + c * offset[..., 1]
    inside = ((np.abs(along) <= boxes[..., 3] / 2 + 1e-9)
              & (np.abs(across) <= boxes[..., 4] / 2 + 1e-9))
    return (inside & np.asarray(boxes_mask, bool)).any(-1)
