"""SE(2) helpers in numpy: frames, heading wrap, oriented boxes.

A pose is (..., 3) = (x, y, heading). "Local" means the frame of a reference pose: x forward
along its heading, y to its left.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "box_corners",
    "pose_to_global",
    "pose_to_local",
    "rotate",
    "to_global",
    "to_local",
    "vector_to_local",
    "wrap_angle",
]


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap radians to (-pi, pi]."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def rotate(xy: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Rotate (..., 2) vectors counter-clockwise by `angle` (broadcast over the leading dims)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def to_local(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Global points (..., 2) into the frame of `origin` (3,) = (x, y, heading)."""
    return rotate(xy - origin[:2], -origin[2])


def to_global(xy: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Points (..., 2) in the frame of `origin` (3,) back to the global frame."""
    return rotate(xy, origin[2]) + origin[:2]


def vector_to_local(v: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Free vectors (velocities, accelerations) (..., 2): rotation only."""
    return rotate(v, -origin[2])


def pose_to_local(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Global poses (..., 3) into the frame of `origin` (3,)."""
    xy = to_local(poses[..., :2], origin)
    return np.concatenate([xy, wrap_angle(poses[..., 2:3] - origin[2])], axis=-1)


def pose_to_global(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Poses (..., 3) in the frame of `origin` (3,) back to the global frame."""
    xy = to_global(poses[..., :2], origin)
    return np.concatenate([xy, wrap_angle(poses[..., 2:3] + origin[2])], axis=-1)


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length, width) -> np.ndarray:
    """Corners (..., 4, 2) of oriented boxes centred at (x, y): front-left, front-right,
    rear-right, rear-left."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = np.asarray(length) / 2.0, np.asarray(width) / 2.0
    dx = np.stack([hl, hl, -hl, -hl], axis=-1) * np.ones_like(np.asarray(x))[..., None]
    dy = np.stack([hw, -hw, -hw, hw], axis=-1) * np.ones_like(np.asarray(x))[..., None]
    cx = x[..., None] + c[..., None] * dx - s[..., None] * dy
    cy = y[..., None] + s[..., None] * dx + c[..., None] * dy
    return np.stack([cx, cy], axis=-1)
