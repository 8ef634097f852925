"""Sub-metrics other than the collision ones, each returning a `MetricValue` (values and a
validity mask, N candidates). PROTOCOLS.md sections 2 and 3.

NC and TTC are in `collision.py`; all are re-exported here.
"""

from __future__ import annotations

import numpy as np

from momworld.metrics.pdm.collision import no_collision, time_to_collision
from momworld.metrics.pdm.comfort import comfort_ok, comfort_profiles, consistency_ok
from momworld.metrics.pdm.comfort_navsim import (NavsimStates, concat_states, navsim_comfort_ok,
                                                 navsim_extended_comfort_ok, navsim_history)
from momworld.metrics.pdm.conventions import Convention
from momworld.metrics.pdm.context import MetricValue, ScoringContext
from momworld.metrics.pdm.mapquery import (in_area, near_centreline, route_progress,
                                           touches_red_connector)
from momworld.metrics.pdm.scene import PREVIOUS_PLAN_SECONDS, SIM_DT
from momworld.metrics.pdm.tracker import Rollout

__all__ = ["DDC_WINDOW_STEPS", "LK_STEPS", "comfort", "drivable_area_compliance",
           "driving_direction_compliance", "ego_progress", "ego_progress_score",
           "extended_comfort", "history_comfort", "lane_keeping", "no_collision",
           "time_to_collision", "traffic_light_compliance"]

DDC_WINDOW_STEPS = 10  # 1 s
DDC_BOUNDS = (2.0, 6.0)
LK_TOLERANCE = 0.5
LK_STEPS = 20  # 2 s
EP_MIN_NORMALISER = 5.0


def _all_valid(n: int) -> np.ndarray:
    return np.ones(n, bool)


def drivable_area_compliance(ctx: ScoringContext) -> MetricValue:
    """DAC in {0, 1}: 0 if at any step a corner of the ego box is off every drivable polygon."""
    return MetricValue(ctx.on_drivable.all(-1).astype(float), _all_valid(ctx.num_candidates))


def comfort(ctx: ScoringContext) -> MetricValue:
    """C in {0, 1} over the simulated states. navsim: navsim v1.1's `ego_is_comfortable`
    (`comfort_navsim`); momworld: smoothed speed derivatives, lateral acceleration = speed x
    yaw rate."""
    r = ctx.states
    if ctx.convention is Convention.NAVSIM:
        ok = navsim_comfort_ok(NavsimStates.from_rollout(r), SIM_DT, "v1.1")
    else:
        ok = comfort_ok(comfort_profiles(r.poses[..., 2], r.speed, SIM_DT))
    return MetricValue(ok.astype(float), _all_valid(ctx.num_candidates))


def _navsim_history_comfort(ctx: ScoringContext) -> MetricValue:
    n = ctx.num_candidates
    if ctx.scene.past_keyframes is None:
        return MetricValue(np.ones(n), np.zeros(n, bool))
    states = concat_states(navsim_history(ctx.scene.past_keyframes),
                           NavsimStates.from_rollout(ctx.states))
    return MetricValue(navsim_comfort_ok(states, SIM_DT, "v2").astype(float), _all_valid(n))


def history_comfort(ctx: ScoringContext) -> MetricValue:
    """HC in {0, 1}: comfort over the logged past 1.5 s followed by the simulated plan. navsim:
    navsim main's padded `ego_is_comfortable` (14 past states, `comfort_navsim`), invalid (1)
    without 1.5 s of log; momworld: the 10 Hz past and `comfort_profiles`, invalid (value 1)
    where the log has fewer than 2 past states."""
    if ctx.convention is Convention.NAVSIM:
        return _navsim_history_comfort(ctx)
    r, past = ctx.states, ctx.scene.past_states  # past (P, 4), the last is the current state
    n = ctx.num_candidates
    if past.shape[0] < 2:
        return MetricValue(np.ones(n), np.zeros(n, bool))
    heading = np.concatenate([np.repeat(past[None, :-1, 2], n, 0), r.poses[..., 2]], 1)
    speed = np.concatenate([np.repeat(past[None, :-1, 3], n, 0), r.speed], 1)
    ok = comfort_ok(comfort_profiles(heading, speed, SIM_DT))
    return MetricValue(ok.astype(float), _all_valid(n))


def extended_comfort(ctx: ScoringContext, previous: Rollout | None) -> MetricValue:
    """EC in {0, 1}: this plan against the previous plan (made 0.5 s earlier, simulated from the
    logged state then; N or 1 candidates) over their overlapping states. The quantities compared
    (acceleration, jerk, yaw rate, yaw acceleration) do not depend on the frame. Invalid (1) when
    no previous plan is given. navsim: navsim main's two-frame extended comfort (overlap cut
    before filtering, |a| magnitudes, yaw acceleration of order 2); momworld: all states
    filtered, then shifted, signed accelerations."""
    n = ctx.num_candidates
    if previous is None:
        return MetricValue(np.ones(n), np.zeros(n, bool))
    r, shift = ctx.states, int(round(PREVIOUS_PLAN_SECONDS / SIM_DT))
    if ctx.convention is Convention.NAVSIM:
        ok = navsim_extended_comfort_ok(NavsimStates.from_rollout(r),
                                        NavsimStates.from_rollout(previous), shift, SIM_DT)
        return MetricValue(np.broadcast_to(ok, (n,)).astype(float), _all_valid(n))
    now = comfort_profiles(r.poses[..., 2], r.speed, SIM_DT)
    before = comfort_profiles(previous.poses[..., 2], previous.speed, SIM_DT)
    ok = consistency_ok(now, before, shift)
    return MetricValue(np.broadcast_to(ok, (n,)).astype(float), _all_valid(n))


def driving_direction_compliance(ctx: ScoringContext) -> MetricValue:
    """DDC in {0, 0.5, 1}: the displacement driven while the ego centre is in no on-route lane
    and outside junctions, summed over 1 s sliding windows; max < 2 m -> 1, < 6 m -> 0.5."""
    centre = ctx.centre
    off_route = ~in_area(ctx.scene.route_area, centre) & ~ctx.in_junction  # (N, S)
    step = np.linalg.norm(np.diff(centre, axis=1), axis=-1) * off_route[:, 1:]  # (N, S-1)
    csum = np.concatenate([np.zeros((step.shape[0], 1)), np.cumsum(step, 1)], 1)
    w = min(DDC_WINDOW_STEPS, step.shape[1])
    worst = (csum[:, w:] - csum[:, :-w]).max(1)
    values = np.where(worst < DDC_BOUNDS[0], 1.0, np.where(worst < DDC_BOUNDS[1], 0.5, 0.0))
    return MetricValue(values, _all_valid(ctx.num_candidates))


def lane_keeping(ctx: ScoringContext) -> MetricValue:
    """LK in {0, 1}: 0 if the ego centre is more than 0.5 m from every lane centreline for 20
    consecutive steps; steps in junctions are skipped without resetting the count."""
    n, s = ctx.centre.shape[:2]
    outside = np.ascontiguousarray(~ctx.in_junction.T)  # (S, N), step-major rows
    steps = ctx.step_major
    far = np.zeros(s * n, bool)
    at = np.flatnonzero(outside)
    points = np.stack([steps.x.ravel().take(at), steps.y.ravel().take(at)], -1)  # (M, 2)
    far[at] = ~near_centreline(ctx.scene, points, LK_TOLERANCE)
    far = far.reshape(s, n)
    # run length of `far` over the non-junction steps: a junction step keeps the count
    count = np.zeros(n, np.int64)
    worst = np.zeros(n, np.int64)
    for k in range(s):
        count = np.where(outside[k], np.where(far[k], count + 1, 0), count)
        np.maximum(worst, count, out=worst)
    return MetricValue((worst < LK_STEPS).astype(float), _all_valid(n))


def traffic_light_compliance(ctx: ScoringContext) -> MetricValue:
    """TLC in {0, 1}: 0 if the ego box touches an on-route connector while its light is red."""
    hit = touches_red_connector(ctx.scene, ctx.corners)
    return MetricValue((~hit).astype(float), _all_valid(ctx.num_candidates))


def ego_progress(ctx: ScoringContext) -> np.ndarray:
    """Raw progress (N,) m: projection of the last minus the first box-centre position on the
    route centreline, floored at 0."""
    xy = ctx.rollout.poses[..., :2]
    return route_progress(ctx.scene, xy[:, 0], xy[:, -1])


def ego_progress_score(progress: np.ndarray, multiplicative: np.ndarray,
                       reference: float = 0.0, v1: bool = False) -> MetricValue:
    """EP (N,) from raw progress (N,) and the product of the multiplicative metrics (N,).

    normaliser = max(progress x multiplicative over the plans, `reference`), where `reference`
    is PDM-Closed's progress x multiplicative. normaliser > 5 m: EP = progress / normaliser
    clipped to [0, 1]; else EP = 1 (v1: 0 where the multiplicative product is 0).
    """
    weighted = progress * multiplicative
    normaliser = max(float(weighted.max(initial=0.0)), float(reference))
    if normaliser > EP_MIN_NORMALISER:
        values = np.clip(progress / normaliser, 0.0, 1.0)
    elif v1:
        values = (multiplicative > 0).astype(float)
    else:
        values = np.ones_like(progress, dtype=float)
    return MetricValue(values, np.ones(progress.shape, bool))
