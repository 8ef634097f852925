"""Ego vehicle model and oriented-box overlap tests (separating axis theorem) in numpy.

Boxes are given by their corners (..., 4, 2) in the order of `momworld.data.geometry.box_corners`:
front-left, front-right, rear-right, rear-left. Touching counts as overlapping (closed sets), as
for shapely's `intersects`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momworld.data.geometry import box_corners

__all__ = ["PACIFICA", "EgoVehicle", "convex_overlap", "ego_corners", "ego_centre",
           "segment_box_overlap", "box_overlap"]


@dataclass(frozen=True)
class EgoVehicle:
    """Ego box about its rear axle (PROTOCOLS.md section 2)."""

    width: float = 2.297
    length: float = 5.176
    front: float = 4.049  # rear axle to front bumper
    rear: float = 1.127  # rear axle to rear bumper
    wheelbase: float = 3.089

    @property
    def centre_offset(self) -> float:
        """Distance from the rear axle forward to the box centre."""
        return (self.front - self.rear) / 2.0

    @property
    def half_diagonal(self) -> float:
        return float(np.hypot(self.length / 2.0, self.width / 2.0))


PACIFICA = EgoVehicle()


def ego_centre(poses: np.ndarray, vehicle: EgoVehicle = PACIFICA) -> np.ndarray:
    """Box centres (..., 2) from rear-axle poses (..., 3)."""
    off = vehicle.centre_offset
    return poses[..., :2] + off * np.stack([np.cos(poses[..., 2]), np.sin(poses[..., 2])], -1)


def ego_corners(poses: np.ndarray, vehicle: EgoVehicle = PACIFICA) -> np.ndarray:
    """Box corners (..., 4, 2) from rear-axle poses (..., 3)."""
    c = ego_centre(poses, vehicle)
    return box_corners(c[..., 0], c[..., 1], poses[..., 2], vehicle.length, vehicle.width)


def convex_overlap(poly_a: np.ndarray, poly_b: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """True where the convex point sets (..., Ka, 2) and (..., Kb, 2) overlap along all
    candidate separating axes (..., K, 2) (closed intervals: touching overlaps)."""
    proj_a = np.einsum("...kd,...jd->...kj", axes, poly_a)  # (..., K, Ka)
    proj_b = np.einsum("...kd,...jd->...kj", axes, poly_b)  # (..., K, Kb)
    separated = (proj_a.max(-1) < proj_b.min(-1)) | (proj_b.max(-1) < proj_a.min(-1))
    return ~separated.any(-1)


def _box_axes(corners: np.ndarray) -> np.ndarray:
    """The two edge directions (..., 2, 2) of rectangles (their normals are the same pair)."""
    return np.stack([corners[..., 1, :] - corners[..., 0, :],
                     corners[..., 2, :] - corners[..., 1, :]], -2)


def box_overlap(corners_a: np.ndarray, corners_b: np.ndarray) -> np.ndarray:
    """Rectangles (..., 4, 2) against rectangles (..., 4, 2) -> (...) bool."""
    axes = np.concatenate([_box_axes(corners_a), _box_axes(corners_b)], -2)  # (..., 4, 2)
    return convex_overlap(corners_a, corners_b, axes)


def segment_box_overlap(seg: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Segments (..., 2, 2) against rectangles (..., 4, 2) -> (...) bool."""
    d = seg[..., 1, :] - seg[..., 0, :]
    normal = np.stack([-d[..., 1], d[..., 0]], -1)[..., None, :]  # (..., 1, 2)
    axes = np.concatenate([normal, _box_axes(corners)], -2)  # (..., 3, 2)
    return convex_overlap(seg, corners, axes)
