"""Ego vehicle model and oriented-box overlap tests (separating axis theorem) in numpy.

Ego poses here are box-centre poses (the scorer's convention, see `tracker.py`): the Pacifica box
is centred on the pose, its front edge `length / 2` ahead of it.

Corners (..., 4, 2) follow `momworld.data.geometry.box_corners` (front-left, front-right,
rear-right, rear-left). Touching counts as overlapping (closed sets), as for shapely's
`intersects`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


__all__ = ["PACIFICA", "EgoVehicle", "box_overlap", "box_overlap_cs", "ego_centre",
           "ego_corners", "ego_half_extents", "front_edge"]


@dataclass(frozen=True)
class EgoVehicle:
    """Ego vehicle (PROTOCOLS.md section 2): box size, rear-axle offsets and wheelbase."""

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
    """Box centres (..., 2) of box-centre poses (..., 3)."""
    return poses[..., :2]


def ego_corners(poses: np.ndarray, vehicle: EgoVehicle = PACIFICA,
                cos_sin: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Box corners (..., 4, 2) from box-centre poses (..., 3), in `box_corners` order: corner
    i is (x + c dx_i - s dy_i, y + s dx_i + c dy_i) with (dx, dy) = (+-l/2, +-w/2). The four
    products c l/2, s w/2, s l/2, c w/2 are formed once (a product with -l/2 is the negated
    product with l/2, and adding a negated value is subtracting it: the same floats).
    cos_sin: cos and sin of the headings (...) when known."""
    hl, hw = vehicle.length / 2.0, vehicle.width / 2.0
    c, s = cos_sin if cos_sin is not None else (np.cos(poses[..., 2]), np.sin(poses[..., 2]))
    x, y = poses[..., 0], poses[..., 1]
    cl, sw, sl, cw = c * hl, s * hw, s * hl, c * hw
    front_x, rear_x, front_y, rear_y = x + cl, x - cl, y + sl, y - sl
    out = np.empty(poses.shape[:-1] + (4, 2))
    out[..., 0, 0], out[..., 0, 1] = front_x - sw, front_y + cw  # front left
    out[..., 1, 0], out[..., 1, 1] = front_x + sw, front_y - cw  # front right
    out[..., 2, 0], out[..., 2, 1] = rear_x + sw, rear_y - cw  # rear right
    out[..., 3, 0], out[..., 3, 1] = rear_x - sw, rear_y + cw  # rear left
    return out


def box_overlap(centre_a: np.ndarray, heading_a: np.ndarray, half_a: np.ndarray,
                centre_b: np.ndarray, heading_b: np.ndarray, half_b: np.ndarray) -> np.ndarray:
    """Separating-axis test of oriented rectangles, (M,) bool (touching counts as overlap).

    centre (M, 2), heading (M,), half (M, 2) = half length, half width (broadcastable). A zero
    half extent makes a segment (the test stays exact: the rectangle axes plus the segment's
    normal are among the four axes). On axis u, the boxes are separated when
    |d . u| > sum over both boxes of |half_l (e_l . u)| + |half_w (e_w . u)|.
    """
    d = centre_b - centre_a
    return box_overlap_cs(d[..., 0], d[..., 1], np.cos(heading_a), np.sin(heading_a), half_a,
                          np.cos(heading_b), np.sin(heading_b), half_b)


def box_overlap_cs(dx: np.ndarray, dy: np.ndarray, ca: np.ndarray, sa: np.ndarray,
                   half_a: np.ndarray, cb: np.ndarray, sb: np.ndarray, half_b: np.ndarray
                   ) -> np.ndarray:
    """`box_overlap` from the centre offset b - a (dx, dy (M,)) and the headings' cosines and
    sines (ca, sa, cb, sb (M,)), when those are known already (the same floats)."""
    half_a, half_b = np.asarray(half_a, float), np.asarray(half_b, float)
    la, wa, lb, wb = half_a[..., 0], half_a[..., 1], half_b[..., 0], half_b[..., 1]
    cos_ab = ca * cb + sa * sb  # e_la . e_lb = e_wa . e_wb
    sin_ab = ca * sb - sa * cb  # e_la . e_wb' etc. (up to sign, absolute values only)
    ac, as_ = np.abs(cos_ab), np.abs(sin_ab)
    overlap = np.abs(dx * ca + dy * sa) <= la + lb * ac + wb * as_
    overlap &= np.abs(-dx * sa + dy * ca) <= wa + lb * as_ + wb * ac
    overlap &= np.abs(dx * cb + dy * sb) <= lb + la * ac + wa * as_
    overlap &= np.abs(-dx * sb + dy * cb) <= wb + la * as_ + wa * ac
    return overlap


def ego_half_extents(vehicle: EgoVehicle = PACIFICA) -> np.ndarray:
    """(2,) half length and half width of the ego box."""
    return np.array([vehicle.length / 2.0, vehicle.width / 2.0])


def front_edge(poses: np.ndarray, vehicle: EgoVehicle = PACIFICA
               ) -> tuple[np.ndarray, np.ndarray]:
    """The ego's front edge as a degenerate box: centre (..., 2) and half extents (2,)."""
    c = poses[..., :2] + vehicle.length / 2.0 * np.stack([np.cos(poses[..., 2]),
                                                          np.sin(poses[..., 2])], -1)
    return c, np.array([0.0, vehicle.width / 2.0])
