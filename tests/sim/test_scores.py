"""Bench2Drive and nuPlan closed-loop scores of scripted drives, and bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from drive_factories import agent, constant_speed, drive_log, stop_at
from momworld.metrics.closed_loop import (Infraction, ability_scores, comfort, driving_score,
                                          efficiency, infractions_per_km, route_completion,
                                          success_rate)
from momworld.sim.drive_log import Termination
from momworld.sim.scores import (MAX_OVERSPEED, bootstrap, bootstrap_ratio, score_drive,
                                 summarise)


def test_clean_drive_scores_100():
    s = score_drive(drive_log(constant_speed(10.0, 30.0)))
    assert s.completion == pytest.approx(100.0) and s.driving_score == pytest.approx(100.0)
    assert s.success and s.infractions == {} and s.penalty == 1.0
    assert s.nuplan.score == pytest.approx(100.0)
    assert s.driven_km == pytest.approx(0.299)


def test_always_stopping_planner_scores_zero():
    log = drive_log(constant_speed(0.0, 70.0), route_length=300.0,
                    termination=Termination.BLOCKED)
    s = score_drive(log)
    assert s.completion == 0.0 and s.driving_score == 0.0 and not s.success
    assert s.infractions == {Infraction.SCENARIO_TIMEOUT.value: 1}
    assert s.penalty == pytest.approx(0.7)
    assert s.nuplan.making_progress == 0.0 and s.nuplan.score == 0.0


def test_red_light_runner_is_penalised_by_bench2drive_only():
    s = score_drive(drive_log(constant_speed(10.0, 30.0), red=True))
    assert s.infractions == {Infraction.RED_LIGHT.value: 1}
    assert s.driving_score == pytest.approx(70.0) and not s.success
    assert s.nuplan.score == pytest.approx(100.0)  # nuPlan's CLS has no red-light term


def test_at_fault_rear_end_against_being_rear_ended():
    parked = agent(constant_speed(0.0, 10.0, x0=60.0))
    at_fault = score_drive(drive_log(constant_speed(10.0, 10.0), [parked], route_length=100.0,
                                     termination=Termination.TIME_LIMIT))
    assert at_fault.completion == pytest.approx(99.0)
    assert at_fault.driving_score == pytest.approx(99.0 * 0.6)
    assert at_fault.nuplan.no_at_fault_collisions == 0.0 and at_fault.nuplan.score == 0.0

    ego = stop_at(50.0, 10.0, 20.0)  # stops at x = 50 and is hit from behind
    t = np.arange(len(ego)) * 0.1
    follower = np.stack([np.minimum(-20.0 + 6.0 * t, 47.0), np.zeros_like(t)], -1)
    hit = score_drive(drive_log(ego, [agent(follower)], route_length=100.0,
                                termination=Termination.TIME_LIMIT))
    (event,) = [e for e in hit.events if e["kind"] == "collision_vehicle"]
    assert not event["at_fault"]
    assert hit.infractions == {} and hit.driving_score == pytest.approx(hit.completion)
    assert hit.nuplan.no_at_fault_collisions == 1.0


def test_off_road_costs_the_layout_penalty_and_the_drivable_multiplier():
    xy = constant_speed(8.0, 10.0)
    xy[:, 1] = np.clip((xy[:, 0] - 20.0) * 0.5, 0.0, None)
    s = score_drive(drive_log(xy, route_length=200.0, termination=Termination.OFF_ROAD))
    assert s.infractions == {Infraction.COLLISION_LAYOUT.value: 1}
    assert s.driving_score == pytest.approx((s.completion - s.off_route) * 0.65)
    assert s.nuplan.drivable_area_compliance == 0.0 and s.nuplan.score == 0.0


def test_speed_limit_compliance_by_hand():
    s = score_drive(drive_log(constant_speed(16.0, 10.0)))  # 1 m/s over the 15 m/s limit
    loss = 1.0 * 10.0 / (MAX_OVERSPEED * 9.9)  # excess integrated over 100 steps / (2.23 x 9.9 s)
    assert s.nuplan.speed_limit == pytest.approx(1.0 - loss)
    assert s.nuplan.score == pytest.approx(100.0 * (5 + 5 + 4 * (1.0 - loss) + 2) / 16)
    assert s.driving_score == pytest.approx(100.0)  # Bench2Drive does not score speeding


@pytest.mark.parametrize("speed, expected", [(5.0, 0.5), (8.0, 0.0), (1.5, 1.0)])
def test_driving_direction_compliance(speed, expected):
    # metres backwards within 1 s (11 steps of 0.1 s): 5.5 -> 0.5, 8.8 -> 0, 1.65 -> 1
    s = score_drive(drive_log(constant_speed(-speed, 2.0, x0=100.0), route_length=50.0))
    assert s.nuplan.driving_direction_compliance == expected


def test_efficiency_against_nearby_traffic():
    ego = constant_speed(5.0, 6.0)
    other = agent(constant_speed(10.0, 6.0, y=-3.5))
    s = score_drive(drive_log(ego, [other]))
    assert s.to_dict()["efficiency"] == pytest.approx(50.0)


def test_hard_braking_is_uncomfortable():
    s = score_drive(drive_log(stop_at(60.0, 14.0, 12.0, decel=8.0), route_length=60.0))
    assert s.nuplan.comfort == 0.0 and s.to_dict()["comfort"] < 100.0
    smooth = score_drive(drive_log(stop_at(60.0, 10.0, 12.0, decel=1.5), route_length=60.0))
    assert smooth.nuplan.comfort == 1.0


def _mixed_scores():
    parked = agent(constant_speed(0.0, 10.0, x0=60.0))
    logs = [drive_log(constant_speed(10.0, 30.0)),
            drive_log(constant_speed(10.0, 30.0), red=True),
            drive_log(constant_speed(10.0, 10.0), [parked], route_length=100.0,
                      termination=Termination.TIME_LIMIT),
            drive_log(constant_speed(0.0, 70.0), route_length=300.0,
                      termination=Termination.BLOCKED)]
    tags = [("junction_straight",), ("traffic_light", "junction_straight"), (), ("give_way",)]
    return [score_drive(log, t) for log, t in zip(logs, tags)]


def test_summary_matches_the_closed_loop_functions():
    scores = _mixed_scores()
    recs = [s.record for s in scores]
    summary = summarise(scores, samples=200, seed=3)
    assert summary["driving_score"].mean == pytest.approx(driving_score(recs))
    assert summary["driving_score"].mean == pytest.approx((100 + 70 + 99 * 0.6 + 0) / 4)
    assert summary["route_completion"].mean == pytest.approx(route_completion(recs))
    assert summary["success_rate"].mean == pytest.approx(success_rate(recs)) == 25.0
    assert summary["comfort"].mean == pytest.approx(comfort(recs))
    assert np.isnan(efficiency(recs)) and np.isnan(summary["efficiency"].mean)
    per_km = infractions_per_km(recs)
    assert summary["per_km.red_light"].mean == pytest.approx(per_km[Infraction.RED_LIGHT])
    assert summary["infractions_per_km"].mean == pytest.approx(sum(per_km.values()))
    abilities = ability_scores(recs)
    assert summary["ability.junction_straight"].mean == abilities["junction_straight"] == 50.0
    assert summary["ability.give_way"].mean == 0.0
    assert summary["b2d.traffic_signs"].mean == 0.0 and summary["b2d.traffic_signs"].n == 1
    assert summary["b2d.give_way"].n == 1 and "b2d.merging" not in summary
    assert summary["nuplan_score"].mean == pytest.approx(np.mean([s.nuplan.score for s in scores]))
    for est in summary.values():
        if np.isfinite(est.mean):
            assert est.lo - 1e-9 <= est.mean <= est.hi + 1e-9
        assert est.n <= 4


def test_bootstrap_is_seeded_and_covers_the_mean():
    rng = np.random.default_rng(0)
    values = rng.normal(50.0, 10.0, 40)
    a = bootstrap_ratio(values, np.ones(40), samples=500, seed=1)
    assert a == bootstrap_ratio(values, np.ones(40), samples=500, seed=1)
    assert a != bootstrap_ratio(values, np.ones(40), samples=500, seed=2)
    assert a.lo < values.mean() < a.hi and a.mean == pytest.approx(values.mean())
    # the interval is about +-1.96 standard errors wide
    half = 1.96 * values.std(ddof=1) / np.sqrt(40)
    assert (a.hi - a.lo) / 2 == pytest.approx(half, rel=0.2)
    generic = bootstrap(list(values), np.mean, samples=500, seed=1)
    assert generic.lo == pytest.approx(a.lo) and generic.hi == pytest.approx(a.hi)
    single = bootstrap_ratio(np.array([3.0]), np.ones(1))
    assert single.lo == single.hi == single.mean == 3.0 and single.n == 1


def test_scores_are_deterministic_and_serialisable():
    import json

    first = [s.to_dict() for s in _mixed_scores()]
    second = [s.to_dict() for s in _mixed_scores()]
    assert json.dumps(first, allow_nan=False) == json.dumps(second, allow_nan=False)
    a = {k: v.to_dict() for k, v in summarise(_mixed_scores(), samples=100).items()}
    b = {k: v.to_dict() for k, v in summarise(_mixed_scores(), samples=100).items()}
    assert json.dumps(a, allow_nan=False) == json.dumps(b, allow_nan=False)
    assert a["efficiency"]["mean"] is None  # no moving traffic: no efficiency, not NaN


def test_summary_tables_state_the_setting():
    from rich.console import Console

    from momworld.sim.scores import Estimate
    from momworld.sim.tables import (TableContext, ability_markdown, format_estimate,
                                     summary_markdown, summary_rich_table)

    summaries = {"expert": summarise(_mixed_scores(), samples=100),
                 "constant-velocity": summarise(_mixed_scores()[2:], samples=100)}
    ctx = TableContext("sumo-routes-v1", "reactive", 2.0, 4)
    md = summary_markdown(summaries, ctx)
    assert "route set sumo-routes-v1" in md and "traffic reactive" in md
    assert "planning 2 Hz" in md and "4 routes" in md and "CLS-R" in md
    ds = summaries["expert"]["driving_score"]
    assert f"| expert | {ds.mean:.1f} [{ds.lo:.1f}, {ds.hi:.1f}] |" in md
    assert "CLS-NR" in summary_markdown(summaries, TableContext("x", "replay", 10, 4))
    assert md.count("\n| ") == 3  # header + two planners
    abilities = ability_markdown(summaries, ctx)
    assert "junction_straight (n=2)" in abilities and "give_way (n=1)" in abilities
    assert "B2D traffic_signs (n=1)" in abilities
    console = Console(record=True, width=200)
    console.print(summary_rich_table(summaries, ctx))
    text = console.export_text()
    assert "constant-velocity" in text and "sumo-routes-v1" in text
    assert format_estimate(Estimate(float("nan"), float("nan"), float("nan"), 3)) == "-"
    assert format_estimate(Estimate(5.0, 5.0, 5.0, 1)) == "5.0"


def test_wrong_way_metres_reduce_completion_only_beyond_the_tolerance():
    fwd = constant_speed(10.0, 5.0)  # 0..49 m
    back = constant_speed(-5.0, 2.0, x0=fwd[-1, 0] - 0.5)[1:]  # then 9.5 m backwards
    s = score_drive(drive_log(np.r_[fwd, back], route_length=100.0))
    assert s.off_route == pytest.approx(100.0 * 9.5 / 100.0, abs=0.6)
    assert s.driving_score == pytest.approx(s.completion - s.off_route)
    short = constant_speed(-5.0, 0.3, x0=fwd[-1, 0] - 0.5)[1:]  # 1 m: tolerated
    assert score_drive(drive_log(np.r_[fwd, short], route_length=100.0)).off_route == 0.0


def test_reaching_the_destination_is_full_completion():
    log = drive_log(constant_speed(10.0, 30.0), route_length=310.0)  # progress 299 m of 310
    assert log.completion < 100.0
    s = score_drive(log)
    assert s.completion == 100.0 and s.success
    timed_out = score_drive(drive_log(constant_speed(10.0, 30.0), route_length=310.0,
                                      termination=Termination.TIME_LIMIT))
    assert timed_out.completion == pytest.approx(log.completion) and not timed_out.success


def test_paired_gap_and_traffic_table():
    from dataclasses import replace

    from momworld.sim.scores import paired_gap
    from momworld.sim.tables import traffic_gap_markdown

    reactive = _mixed_scores()
    replay = [replace(s, driving_score=s.driving_score - 10.0 * k, route_id=s.route_id)
              for k, s in enumerate(reactive)]
    ids = [f"r{k}" for k in range(len(reactive))]
    reactive = [replace(s, route_id=i) for s, i in zip(reactive, ids)]
    replay = [replace(s, route_id=i) for s, i in zip(replay, ids)]
    gap = paired_gap(reactive, replay[1:], "driving_score", samples=200)
    assert gap.n == 3 and gap.mean == pytest.approx((10 + 20 + 30) / 3)
    assert paired_gap(reactive, replay, "nuplan_score").mean == 0.0
    md = traffic_gap_markdown({"expert": reactive}, {"expert": replay}, "sumo-routes-v1", 2.0,
                              samples=100)
    assert "Reactive vs replayed traffic" in md and "| expert |" in md and "| 4 |" in md
    assert "15.0 [" in md  # DS gap: mean of 0, 10, 20, 30


def test_closed_loop_comfort_filters_as_nuplan():
    """nuPlan's closed-loop extraction: a step of 3 m/s^2 in acceleration is 3 m/s^3 of
    filtered longitudinal jerk (window 15), inside the 4.13 bound; a constant jerk of
    2 m/s^3 reads as 2; a straight drive has no lateral terms."""
    from momworld.sim.scores import nuplan_comfort_profiles

    dt = 0.1
    accel = np.r_[np.full(50, 1.0), np.full(50, -2.0)]
    speed = 10.0 + np.r_[0.0, np.cumsum(accel[:-1]) * dt]
    p = nuplan_comfort_profiles(np.zeros_like(speed), speed, dt)
    assert np.abs(p.lon_jerk).max() == pytest.approx(3.0, abs=0.05)
    assert np.abs(p.lat_accel).max() == 0.0 and np.abs(p.yaw_rate).max() == 0.0
    ramp = 2.0 * np.arange(60) * dt - 3.0  # acceleration from -3 m/s^2 at 2 m/s^3
    speed = 10.0 + np.r_[0.0, np.cumsum(ramp[:-1]) * dt]
    p = nuplan_comfort_profiles(np.zeros_like(speed), speed, dt)
    np.testing.assert_allclose(p.lon_jerk[15:-15], 2.0, atol=1e-6)
    # an even window of 8 centres between two samples, as in nuPlan (scipy's filter)
    np.testing.assert_allclose(p.lon_accel[15:-15], (ramp[14:-16] + ramp[15:-15]) / 2, atol=1e-6)


def test_a_drive_records_which_comfort_bound_it_leaves():
    hard = drive_log(stop_at(60.0, 15.0, 10.0, decel=6.0))  # brakes at 6 m/s^2 (bound -4.05)
    outside = score_drive(hard).comfort_outside
    assert outside["lon_accel"] > 0.0 and outside["yaw_rate"] == 0.0
    assert score_drive(hard).to_dict()["comfort_outside"] == outside
    assert score_drive(drive_log(constant_speed(10.0, 10.0))).comfort_outside["lon_accel"] == 0.0
