"""How a planner and the loop got on in one drive: does the ego get what the plan asks for, does
the plan move the ego off a standstill, does the planner get its history.

Per planner call k at step s_k (from `DriveLog.planner_times`):
- planned speed: the plan's straight-line distance from the ego to its pose 1 s ahead, per
  second (`extra["plan_distance_1s"]`, recorded by the loop at each call);
- driven speed: the ego's straight-line distance from step s_k to step s_k + 1 s, per second
  (calls within 1 s of the drive's end have none);
- standing: the ego's speed at s_k below `STANDING_SPEED`; such a call "moves" when its planned
  speed is above `MOVING_SPEED`;
- history valid: v_t of the call (`extra["history_valid"]`, model planners only).

Glossary: K planner calls, S steps.
"""

from __future__ import annotations

import numpy as np

from momworld.data.schema import EgoIndex
from momworld.sim.drive_log import DriveLog

__all__ = ["MOVING_SPEED", "STANDING_SPEED", "loop_health", "plan_distance"]

STANDING_SPEED = 0.5  # m/s: the ego stands
MOVING_SPEED = 0.5  # m/s over the plan's first second: the plan moves it


def plan_distance(plan: np.ndarray, interval: float, seconds: float = 1.0) -> float:
    """Metres from the ego (origin of the plan's frame) to the plan's pose `seconds` ahead,
    linearly interpolated between waypoints (plan (T, 3), waypoints every `interval` s from
    `interval`); NaN when the plan is shorter than `seconds`."""
    plan = np.asarray(plan, np.float64)
    times = interval * np.arange(1, len(plan) + 1)  # (T,)
    if len(plan) == 0 or times[-1] + 1e-9 < seconds:
        return float("nan")
    xy = np.concatenate([np.zeros((1, 2)), plan[:, :2]])  # (T + 1, 2) from t = 0
    t = np.concatenate([[0.0], times])
    return float(np.hypot(np.interp(seconds, t, xy[:, 0]), np.interp(seconds, t, xy[:, 1])))


def _mean(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else None


def loop_health(log: DriveLog) -> dict:
    """The drive's loop figures (see the module docstring), every number named; None where a
    figure has no calls to average (an expert drive, a drive shorter than 1 s)."""
    states = log.scene.ego.states  # (S, 8)
    dt = log.scene.dt
    steps = np.rint(np.asarray(log.planner_times, np.float64) / dt).astype(np.int64)  # (K,)
    ahead = int(round(1.0 / dt))
    planned = np.asarray(log.extra.get("plan_distance_1s", np.full(len(steps), np.nan)),
                         np.float64)[: len(steps)]
    driven = np.full(len(steps), np.nan)
    inside = steps + ahead < len(states)
    xy = states[:, : EgoIndex.Y + 1]
    driven[inside] = np.hypot(*(xy[steps[inside] + ahead] - xy[steps[inside]]).T)
    speed = np.hypot(states[:, EgoIndex.VX], states[:, EgoIndex.VY])[np.minimum(
        steps, len(states) - 1)] if len(steps) else np.zeros(0)
    standing = speed < STANDING_SPEED
    valid = log.extra.get("history_valid")
    both = np.isfinite(planned) & np.isfinite(driven)
    return {
        "calls": int(len(steps)),
        "history_valid_share": None if valid is None or len(valid) == 0
        else float(np.mean(np.asarray(valid, np.float64))),
        "plan_speed_1s_mean": _mean(planned),
        "driven_speed_1s_mean": _mean(driven),
        "speed_error_1s_mean": _mean(np.abs(planned[both] - driven[both])),
        "standing_calls": int(standing.sum()),
        "standing_calls_plan_moves": _mean((planned[standing] > MOVING_SPEED).astype(float)
                                           if standing.any() else np.zeros(0)),
    }
