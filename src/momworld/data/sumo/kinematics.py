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

from dataclasses import dataclass

import numpy as np

from momworld.data.geometry import wrap_angle

__all__ = ["JUMP_METRES", "backward_derivative", "ego_motion", "trailing_pose",
           "trailing_pose_runs"]

# a step longer than this is a teleport or a gap: the path restarts there
JUMP_METRES = 5.0
# the driven path is smoothed along its length with a Gaussian of this width (m) first
SMOOTH_METRES = 1.5
_SPACING = 0.5  # sampling interval (m) of the smoothing kernel
_CURVE_METRES = 2.0  # arc (m) of each of the two chords that give the path's curvature


@dataclass
class _Paths:
    """Rows (R,) of several driven paths (runs) in time order, for vectorised look-ups.

    front (R, 2); arc (R,) metres driven since the row's run began; run (R,) run index;
    back (U, 2) unit vector of each run's first heading (the path goes on backwards along it);
    key (R,) arc made increasing over all runs (arc + run * stride)."""

    front: np.ndarray
    arc: np.ndarray
    run: np.ndarray
    back: np.ndarray

    def __post_init__(self) -> None:
        self.stride = float(self.arc.max(initial=0.0)) + 1.0
        self.key = self.arc + self.run * self.stride

    def driven(self, g: np.ndarray, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Points (R', K, 2) of the runs of `rows` at arc lengths g (R', K), clipped to what
        each row has driven (<= its arc); before the run's start, backwards along `back`."""
        arc, run = self.arc[rows], self.run[rows]
        key = np.clip(g, 0.0, arc[:, None]) + (run * self.stride)[:, None]
        pts = np.stack([np.interp(key, self.key, self.front[:, k]) for k in (0, 1)], -1)
        return pts + np.minimum(g, 0.0)[..., None] * self.back[run][:, None]

    def _turning(self) -> tuple[np.ndarray, np.ndarray]:
        """Heading at each row's front and its curvature (R,), (R,) from the last
        2 * `_CURVE_METRES` of its driven path (chords A->M and M->F of equal arc turn by
        kappa * a on a circle)."""
        if not hasattr(self, "_turn"):
            a = _CURVE_METRES
            back = self.driven(self.arc[:, None] - np.array([a, 2.0 * a]))  # (R, 2, 2): M, A
            theta1 = np.arctan2(*(back[:, 0] - back[:, 1]).T[::-1])
            theta2 = np.arctan2(*(self.front - back[:, 0]).T[::-1])
            kappa = wrap_angle(theta2 - theta1) / a
            self._turn = (theta2 + 0.5 * kappa * a, kappa)
        return self._turn

    def ahead(self, u: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The guess (R', K, 2) of rows' paths u (R', K) >= 0 metres ahead of their fronts,
        from their driven paths alone: the arc of their current heading and curvature."""
        heading, kappa = (x[rows] for x in self._turning())
        half = 0.5 * kappa[:, None] * u  # (R', K)
        chord = u * np.sinc(half / np.pi)
        direction = heading[:, None] + half
        return self.front[rows, None] + chord[..., None] * np.stack([np.cos(direction),
                                                                    np.sin(direction)], -1)

    def smoothed(self, query: np.ndarray, sigma: float = SMOOTH_METRES,
                 rows: np.ndarray | None = None) -> np.ndarray:
        """Each row's path smoothed by a Gaussian of width sigma in arc length (rounding off
        the corners of SUMO's lane polylines) as known at that row, at arc length query (R,):
        only rows <= it are read; ahead of its front the path goes on as `ahead` guesses.
        rows: indices (R',) of the rows to smooth, query then (R',) (None: all rows; a row's
        value does not depend on which other rows are asked for). Returns (R, 2) or (R', 2)."""
        offsets = np.arange(-3.0 * sigma, 3.0 * sigma + _SPACING / 2, _SPACING)  # (K,)
        weights = np.exp(-0.5 * (offsets / sigma) ** 2)
        weights /= weights.sum()
        arc = self.arc if rows is None else self.arc[rows]
        g = query[:, None] + offsets[None]  # (R, K)
        unknown = g > arc[:, None]
        pts = self.driven(g, slice(None) if rows is None else rows)  # (R, K, 2)
        picked, cols = np.flatnonzero(unknown.any(axis=1)), np.flatnonzero(unknown.any(axis=0))
        if len(picked):
            block = np.ix_(picked, cols)
            guess = self.ahead(np.maximum(g[block] - arc[picked, None], 0.0),
                               picked if rows is None else rows[picked])
            pts[block] = np.where(unknown[block][..., None], guess, pts[block])
        return (pts * weights[None, :, None]).sum(1)


def _paths(front: np.ndarray, first_heading: np.ndarray, starts: np.ndarray) -> _Paths:
    """Rows (R, 2) split into runs where `starts` (R,) is True; first_heading (R,) is read at
    each run's first row."""
    run = np.cumsum(starts) - 1  # (R,)
    step = np.zeros(len(front))
    step[1:] = np.linalg.norm(np.diff(front, axis=0), axis=1)
    step[starts] = 0.0
    cum = np.cumsum(step)
    arc = cum - cum[np.flatnonzero(starts)][run]
    h0 = first_heading[starts]
    return _Paths(front, arc, run, np.stack([np.cos(h0), np.sin(h0)], -1))


def _pose(paths: _Paths, length: np.ndarray, first_heading: np.ndarray,
          rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) per row on the paths as known at that row; length (R,), first_heading (U,);
    rows: indices (R',) of the rows wanted (None: all)."""
    pick = slice(None) if rows is None else rows
    arc, length = paths.arc[pick], length[pick]
    tip = paths.smoothed(arc, rows=rows)
    rear = paths.smoothed(arc - length, rows=rows)
    chord = tip - rear
    heading = np.arctan2(chord[:, 1], chord[:, 0])
    degenerate = np.linalg.norm(chord, axis=1) < 1e-6  # zero length: keep SUMO's first heading
    heading[degenerate] = first_heading[paths.run[pick][degenerate]]
    axis = np.stack([np.cos(heading), np.sin(heading)], -1)  # (R, 2)
    return tip - 0.5 * length[:, None] * axis, wrap_angle(heading)


def trailing_pose(front_xy: np.ndarray, length: float, first_heading: float,
                  last: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) on one continuous path, causally: the pose at step t uses steps <= t only.

    front_xy: (T, 2) front-bumper positions; length: body length L (m); first_heading:
    heading (rad) at step 0, used to extend the path backwards. The front and the rear point
    are taken on the path smoothed as known at each step. last: only the poses of the last
    `last` steps (the same values as those steps of the whole answer). Returns centre (T, 2)
    and heading (T,) wrapped to [-pi, pi) (T' = min(last, T) rows with `last`).
    """
    front = np.asarray(front_xy, np.float64)
    starts = np.zeros(len(front), bool)
    starts[:1] = True
    paths = _paths(front, np.full(len(front), float(first_heading)), starts)
    rows = None if last is None else np.arange(max(len(front) - last, 0), len(front))
    return _pose(paths, np.full(len(front), float(length)), np.array([float(first_heading)]),
                 rows)


def trailing_pose_runs(front_xy: np.ndarray, length, sumo_heading: np.ndarray,
                       run_start: np.ndarray, rows: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) on rows made of several paths (the valid runs of one or many agents, each in
    time order), all at once and causally.

    front_xy: (R, 2); length: body length, a number or (R,) per row; sumo_heading: (R,) SUMO's
    headings (rad), read at each run's first row; run_start: (R,) bool, True where a new run
    begins (first row, another agent, after a gap). A step longer than `JUMP_METRES` also
    starts a new run. rows: indices (R',) of the rows whose pose is wanted (None: all); all
    rows still make the paths, and each pose is the one the whole answer has. Returns centre
    (R, 2) and heading (R,), or (R', 2) and (R',).
    """
    front = np.asarray(front_xy, np.float64)
    if not len(front) or (rows is not None and not len(rows)):
        return np.zeros((0, 2)), np.zeros(0)
    starts = np.asarray(run_start, bool).copy()
    starts[0] = True
    starts[1:] |= np.linalg.norm(np.diff(front, axis=0), axis=1) > JUMP_METRES
    sumo_heading = np.asarray(sumo_heading, np.float64)
    paths = _paths(front, sumo_heading, starts)
    lengths = np.broadcast_to(np.asarray(length, np.float64), (len(front),))
    return _pose(paths, lengths, sumo_heading[starts],
                 None if rows is None else np.asarray(rows, np.int64))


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
