"""The ego controller of closed-loop driving: a plan is followed by the LQR tracker on the
kinematic bicycle model of `metrics.pdm.tracker`, the same one the PDM scorer simulates plans
with (one tracker for scoring and for driving).

A plan (T, 3) of box-centre poses in the ego frame at the planning step, at `interval` seconds,
is interpolated to 10 Hz and tracked from the ego's current speed, acceleration and yaw rate;
the tracked states of the next steps (until the next planner call) are the ego's poses, turned
back into the global frame. With `compensation` rounds (`compensate_plans`), the tracker is
handed a reference shifted against the lateral error it would make on the plan, so that the
ego drives the planned path rather than lagging it through every change of curvature.
"""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import pose_to_global
from momworld.metrics.pdm.scene import EgoStart
from momworld.metrics.pdm.tracker import TrackerConfig, compensate_plans, track_plans
from momworld.sim.simulation import EgoState

__all__ = ["EgoController"]


class EgoController:
    """Plan -> ego states at 0.1 s steps (see the module docstring).

    horizon: at most this many seconds of the plan are tracked (4 s, as the PDM scorer); the
    reference is cut after the steps driven plus the tracker's look-ahead. compensation:
    rounds of `compensate_plans` over the horizon from the ego's state (0: none)."""

    def __init__(self, config: TrackerConfig = TrackerConfig(), horizon: float = 4.0,
                 compensation: int = 0) -> None:
        if compensation < 0:
            raise ValueError(f"compensation: expected >= 0 rounds, got {compensation}")
        self.config, self.horizon, self.compensation = config, horizon, compensation

    def follow(self, plan: np.ndarray, interval: float, ego: EgoState, steps: int
               ) -> list[EgoState]:
        """The ego's states after 1..steps steps of tracking `plan` (T, 3) (ego frame at
        `ego`, waypoints every `interval` s from `interval`). Raises ValueError for a plan
        that is not finite or not (T, 3)."""
        plan = np.asarray(plan, np.float64)
        if plan.ndim != 2 or plan.shape[1] != 3 or plan.shape[0] < 1:
            raise ValueError(f"plan: expected (T, 3), got {plan.shape}")
        if not np.isfinite(plan).all():
            raise ValueError("plan: contains NaN or inf")
        dt = self.config.dt
        # the steps to drive plus the tracker's look-ahead: the states after them are never
        # used, and the tracker's loop is the controller's cost
        reference = min(int(round(min(self.horizon, plan.shape[0] * interval) / dt)),
                        steps + self.config.tracking_horizon + 1)
        reference = max(reference, steps + 1)
        start = EgoStart(float(ego.speed), float(ego.accel), float(ego.yaw_rate))
        if self.compensation:
            # over the whole horizon, not only the steps driven: the state the ego is left in
            # then suits the rest of the path (into a turn: 0.20 m vs 0.24 m off the path)
            whole = int(round(min(self.horizon, plan.shape[0] * interval) / dt))
            plan = compensate_plans(plan[None], interval, whole, start, self.config,
                                    self.compensation)[0]
        # only the steps driven are simulated (the same states: a step never reads a later one)
        out = track_plans(plan[None], interval, reference, start, self.config, keep=steps)
        poses = pose_to_global(out.poses[0, 1: steps + 1], ego.pose)  # (steps, 3)
        return [EgoState(float(p[0]), float(p[1]), float(p[2]), float(out.speed[0, k]),
                         float(out.accel[0, k]), float(out.yaw_rate[0, k]))
                for k, p in zip(range(1, steps + 1), poses)]
