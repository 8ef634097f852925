"""The nuScenes-style open-loop ego box and a vectorised oriented-box overlap test.

PROTOCOLS.md section 1: the ego box is 4.084 m along its yaw and 1.85 m across, centred 0.5 m
ahead of the planned waypoint; the yaw of each waypoint comes from central differences over the
trajectory with the current position (the origin of the ego frame) prepended, the last waypoint
from a backward difference; a trajectory whose first and last waypoints are less than 0.5 m
apart is given the yaw of driving straight ahead (0 in the ego frame).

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
    "boxes_overlap",
    "ego_box_corners",
    "waypoint_yaw",
]

EGO_LENGTH = 4.084
EGO_WIDTH = 1.85
EGO_CENTER_SHIFT = 0.5
STRAIGHT_AHEAD_DISTANCE = 0.5


def waypoint_yaw(xy: np.ndarray) -> np.ndarray:
    """Yaw of each waypoint, (..., T, 2) -> (..., T), by the rule above."""
    xy = np.asarray(xy, dtype=np.float64)
    origin = np.zeros_like(xy[..., :1, :])
    path = np.concatenate([origin, xy], axis=-2)  # (..., T + 1, 2)
    delta = np.empty_like(xy)
    delta[..., :-1, :] = path[..., 2:, :] - path[..., :-2, :]  # central, waypoints 1..T-1
    delta[..., -1, :] = path[..., -1, :] - path[..., -2, :]  # backward, last waypoint
    yaw = np.arctan2(delta[..., 1], delta[..., 0])
    span = np.linalg.norm(xy[..., -1, :] - xy[..., 0, :], axis=-1)  # (...,)
    return np.where((span < STRAIGHT_AHEAD_DISTANCE)[..., None], 0.0, yaw)


def ego_box_corners(xy: np.ndarray) -> np.ndarray:
    """Corners (..., T, 4, 2) of the open-loop ego box at each waypoint of (..., T, 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    yaw = waypoint_yaw(xy)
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
