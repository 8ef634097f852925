"""Box poses and motion of SUMO vehicles that agree with each other.

SUMO moves a vehicle's front bumper along its lanes (plus the lateral offset of a lane change)
and reports an angle from its back to its front, both taken on the lane polylines. That angle
jumps where a lane begins mid-turn, where a lane change starts, and at polyline corners, and
a box centre placed behind the front with it jumps with it (several m/s of spurious sideways
velocity once differentiated).

Here the body axis is rebuilt from the path the front has driven: the rear point B_t is where
the front was one body length of path earlier, the heading is the direction from B_t to the
front F_t, and the box centre lies half a length behind the front along it:

    B_t = F(s_t - L),   h_t = atan2(F_t - B_t),   c_t = F_t - (L / 2) (cos h_t, sin h_t)   (1)

with s the driven arc length. On a circular arc the centre then moves along the heading (no
sideslip); on straight road it equals SUMO's pose. Before the path is one length long, the
path is extended backwards along SUMO's first reported heading.
"""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import wrap_angle

__all__ = ["JUMP_METRES", "ego_motion", "trailing_pose", "trailing_pose_runs"]

# a step longer than this is a teleport or a gap: the path restarts there
JUMP_METRES = 5.0
# the driven path is smoothed along its length with a Gaussian of this width (m) first
SMOOTH_METRES = 1.5
_SPACING = 0.25  # resampling interval (m) of the smoothing


def smooth_path(points: np.ndarray, arc: np.ndarray, first_heading: float,
                sigma: float = SMOOTH_METRES) -> np.ndarray:
    """A path (T, 2) at arc lengths arc (T,) (non-decreasing), smoothed by a Gaussian of
    width sigma in arc length, which rounds off the corners of SUMO's lane polylines (each a
    jump of heading). Beyond its ends the path goes on straight: backwards along
    first_heading, forwards along its last step. Returns (T, 2)."""
    if sigma <= 0 or arc[-1] <= 0:
        return points.copy()
    pad = 4.0 * sigma
    grid = np.arange(-pad, arc[-1] + pad + _SPACING, _SPACING)  # (G,)
    inside = np.clip(grid, 0.0, arc[-1])
    resampled = np.stack([np.interp(inside, arc, points[:, k]) for k in (0, 1)], -1)  # (G, 2)
    back = np.array([np.cos(first_heading), np.sin(first_heading)])
    last = points[-1] - points[np.searchsorted(arc, arc[-1] - 1e-6) - 1]
    ahead = last / max(np.linalg.norm(last), 1e-9)
    resampled += (np.minimum(grid, 0.0)[:, None] * back
                  + np.maximum(grid - arc[-1], 0.0)[:, None] * ahead)
    offsets = np.arange(-pad, pad + _SPACING / 2, _SPACING)
    weights = np.exp(-0.5 * (offsets / sigma) ** 2)
    weights /= weights.sum()
    smoothed = np.stack([np.convolve(resampled[:, k], weights, mode="same") for k in (0, 1)], -1)
    return np.stack([np.interp(arc, grid, smoothed[:, k]) for k in (0, 1)], -1)  # (T, 2)


def trailing_pose(front_xy: np.ndarray, length: float,
                  first_heading: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) on one continuous path.

    front_xy: (T, 2) front-bumper positions; length: body length L (m); first_heading:
    heading (rad) at step 0, used to extend the path backwards. Returns centre (T, 2) and
    heading (T,) wrapped to [-pi, pi).
    """
    front = np.asarray(front_xy, np.float64)
    step = np.linalg.norm(np.diff(front, axis=0), axis=1)  # (T-1,)
    arc = np.concatenate([[0.0], np.cumsum(step)])  # (T,)
    front = smooth_path(front, arc, first_heading)
    behind = arc - length
    rear = np.empty_like(front)
    on_path = behind >= 0.0
    rear[on_path, 0] = np.interp(behind[on_path], arc, front[:, 0])
    rear[on_path, 1] = np.interp(behind[on_path], arc, front[:, 1])
    back_dir = np.array([np.cos(first_heading), np.sin(first_heading)])
    rear[~on_path] = front[0] + behind[~on_path, None] * back_dir  # (k, 2)
    chord = front - rear
    heading = np.arctan2(chord[:, 1], chord[:, 0])
    degenerate = np.linalg.norm(chord, axis=1) < 1e-6  # zero length: keep SUMO's first heading
    heading[degenerate] = first_heading
    axis = np.stack([np.cos(heading), np.sin(heading)], -1)  # (T, 2)
    return front - 0.5 * length * axis, wrap_angle(heading)


def trailing_pose_runs(front_xy: np.ndarray, length: float, sumo_heading: np.ndarray,
                       run_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) on rows made of several paths (one agent's valid runs, in time order).

    front_xy: (R, 2); sumo_heading: (R,) SUMO's headings (rad); run_start: (R,) bool, True
    where a new run begins (first row, after a gap). A step longer than `JUMP_METRES` also
    starts a new run. Returns centre (R, 2) and heading (R,).
    """
    front = np.asarray(front_xy, np.float64)
    starts = np.asarray(run_start, bool).copy()
    if len(front):
        starts[0] = True
        starts[1:] |= np.linalg.norm(np.diff(front, axis=0), axis=1) > JUMP_METRES
    bounds = np.append(np.flatnonzero(starts), len(front))
    centre, heading = np.empty_like(front), np.empty(len(front))
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        centre[lo:hi], heading[lo:hi] = trailing_pose(front[lo:hi], length, sumo_heading[lo])
    return centre, heading


def ego_motion(centre: np.ndarray, heading: np.ndarray, speed: np.ndarray,
               dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity (T, 2), acceleration (T, 2) and yaw rate (T,) of a logged box, as central
    finite differences of its centre and (unwrapped) heading; a one-step log moves at
    `speed` (T,) along its heading."""
    if len(centre) < 2:
        vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)
        return vel, np.zeros_like(vel), np.zeros(len(centre))
    vel = np.gradient(centre, dt, axis=0)  # (T, 2)
    acc = np.gradient(vel, dt, axis=0)  # (T, 2)
    yaw_rate = np.gradient(np.unwrap(heading), dt)
    return vel, acc, yaw_rate
