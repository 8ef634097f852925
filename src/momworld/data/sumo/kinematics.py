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

Everything here is causal: the pose and motion at step t read steps <= t only, so a log cut
at t gives the same values at t (what a planner may see then, in training and in closed loop
alike). The path is smoothed (rounding off lane-polyline corners) as it is known at t: ahead
of the front it is continued along the arc that its last metres show, and velocity,
acceleration and yaw rate are backward differences.
"""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import wrap_angle

__all__ = ["JUMP_METRES", "backward_derivative", "causal_smooth", "ego_motion",
           "trailing_pose", "trailing_pose_runs"]

# a step longer than this is a teleport or a gap: the path restarts there
JUMP_METRES = 5.0
# the driven path is smoothed along its length with a Gaussian of this width (m) first
SMOOTH_METRES = 1.5
_SPACING = 0.25  # sampling interval (m) of the smoothing kernel
_CURVE_METRES = 2.0  # arc (m) of each of the two chords that give the path's curvature


def _driven(front: np.ndarray, arc: np.ndarray, back: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Points (..., 2) of the driven path at arc lengths g (...,) <= the last arc; before its
    start the path goes on backwards along `back`."""
    pts = np.stack([np.interp(g, arc, front[:, k]) for k in (0, 1)], -1)
    return pts + np.minimum(g, 0.0)[..., None] * back


def _ahead(front: np.ndarray, arc: np.ndarray, back: np.ndarray,
           u: np.ndarray) -> np.ndarray:
    """Each step's guess (T, K, 2) of its path u (T, K) >= 0 metres ahead, from the driven
    path alone: an arc of the curvature and heading that the last 2 * `_CURVE_METRES` show
    (the chords A->M and M->F of equal arc turn by kappa * a on a circle)."""
    a = _CURVE_METRES
    f = front  # (T, 2)
    m = _driven(front, arc, back, arc - a)
    p = _driven(front, arc, back, arc - 2.0 * a)
    theta1 = np.arctan2(*(m - p).T[::-1])
    theta2 = np.arctan2(*(f - m).T[::-1])
    kappa = wrap_angle(theta2 - theta1) / a  # (T,)
    theta0 = theta2 + 0.5 * kappa * a  # heading at F
    half = 0.5 * kappa[:, None] * u  # (T, K)
    chord = u * np.sinc(half / np.pi)
    direction = theta0[:, None] + half
    return f[:, None] + chord[..., None] * np.stack([np.cos(direction), np.sin(direction)], -1)


def causal_smooth(front: np.ndarray, arc: np.ndarray, first_heading: float, query: np.ndarray,
                  sigma: float = SMOOTH_METRES) -> np.ndarray:
    """The driven path (T, 2) at arc lengths arc (T,) (non-decreasing), smoothed by a Gaussian
    of width sigma in arc length (which rounds off the corners of SUMO's lane polylines), as
    known at each step: at step t, at arc length query[t] (T,), using only steps <= t. Ahead of
    the front the path goes on as `_ahead` guesses; before the start, backwards along
    first_heading. Returns (T, 2)."""
    back = np.array([np.cos(first_heading), np.sin(first_heading)])
    offsets = np.arange(-4.0 * sigma, 4.0 * sigma + _SPACING / 2, _SPACING)  # (K,)
    weights = np.exp(-0.5 * (offsets / sigma) ** 2)
    weights /= weights.sum()
    g = query[:, None] + offsets[None]  # (T, K)
    known = g <= arc[:, None]
    pts = _driven(front, arc, back, np.minimum(g, arc[:, None]))  # (T, K, 2)
    if not known.all():
        ahead = _ahead(front, arc, back, np.maximum(g - arc[:, None], 0.0))
        pts = np.where(known[..., None], pts, ahead)
    return (pts * weights[None, :, None]).sum(1)


def trailing_pose(front_xy: np.ndarray, length: float,
                  first_heading: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) on one continuous path, causally: the pose at step t uses steps <= t only.

    front_xy: (T, 2) front-bumper positions; length: body length L (m); first_heading:
    heading (rad) at step 0, used to extend the path backwards. The front and the rear point
    are taken on the path smoothed as known at each step (`causal_smooth`). Returns centre
    (T, 2) and heading (T,) wrapped to [-pi, pi).
    """
    front = np.asarray(front_xy, np.float64)
    step = np.linalg.norm(np.diff(front, axis=0), axis=1)  # (T-1,)
    arc = np.concatenate([[0.0], np.cumsum(step)])  # (T,)
    tip = causal_smooth(front, arc, first_heading, arc)
    rear = causal_smooth(front, arc, first_heading, arc - length)
    chord = tip - rear
    heading = np.arctan2(chord[:, 1], chord[:, 0])
    degenerate = np.linalg.norm(chord, axis=1) < 1e-6  # zero length: keep SUMO's first heading
    heading[degenerate] = first_heading
    axis = np.stack([np.cos(heading), np.sin(heading)], -1)  # (T, 2)
    return tip - 0.5 * length * axis, wrap_angle(heading)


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


def backward_derivative(values: np.ndarray, dt: float) -> np.ndarray:
    """Causal time derivative (T, ...) of samples (T, ...) at spacing dt: the second-order
    backward difference (3 x_t - 4 x_{t-1} + x_{t-2}) / (2 dt), the first-order one at step 1,
    0 at step 0. Exact for quadratics; it never reads a later step."""
    out = np.zeros_like(values, dtype=np.float64)
    if len(values) > 1:
        out[1] = (values[1] - values[0]) / dt
    if len(values) > 2:
        out[2:] = (3.0 * values[2:] - 4.0 * values[1:-1] + values[:-2]) / (2.0 * dt)
    return out


def ego_motion(centre: np.ndarray, heading: np.ndarray, speed: np.ndarray,
               dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity (T, 2), acceleration (T, 2) and yaw rate (T,) of a logged box from its past
    only (a planner may see them at step t): `backward_derivative` of its centre, of that
    velocity, and of its (unwrapped) heading. Step 0 moves at `speed` (T,) along its heading
    with no acceleration or turning (so does a one-step log)."""
    vel = backward_derivative(centre, dt)  # (T, 2)
    vel[0] = speed[0] * np.array([np.cos(heading[0]), np.sin(heading[0])])
    acc = backward_derivative(vel, dt)  # (T, 2)
    if len(vel) > 1:
        acc[1] = (vel[1] - vel[0]) / dt
    yaw_rate = backward_derivative(np.unwrap(heading), dt)
    return vel, acc, yaw_rate
