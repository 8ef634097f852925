"""Infraction checks on scripted drives along the synthetic straight road."""

from __future__ import annotations

import numpy as np
import pytest

from drive_factories import agent, constant_speed, drive_log, stop_at
from momworld.data.schema import AgentType
from momworld.sim.drive_log import Termination
from momworld.sim.infractions import (EventKind, InfractionConfig, collision_events,
                                      detect_infractions, off_road_events, off_route_distance,
                                      off_route_events, red_light_events, speeding_stats,
                                      ttc_violations, wrong_way_events)


def kinds(events):
    return [e.kind for e in events]


def test_clean_drive_has_no_infraction():
    log = drive_log(constant_speed(10.0, 30.0))
    assert detect_infractions(log) == []
    assert not ttc_violations(log).any()


def test_always_stopped_is_blocked_after_the_window():
    log = drive_log(constant_speed(0.0, 70.0), termination=Termination.BLOCKED)
    events = detect_infractions(log)
    assert kinds(events) == [EventKind.BLOCKED]
    assert events[0].time == pytest.approx(60.0)


def test_blocked_termination_without_a_window_still_records_it():
    log = drive_log(constant_speed(0.0, 10.0), termination=Termination.BLOCKED, reason="stuck")
    events = detect_infractions(log)
    assert kinds(events) == [EventKind.BLOCKED] and events[0].step == log.scene.num_steps - 1


def test_steering_off_the_road():
    xy = constant_speed(8.0, 10.0)
    xy[:, 1] = np.clip((xy[:, 0] - 20.0) * 0.5, 0.0, None)  # veers left of lane 0
    events = off_road_events(drive_log(xy))
    assert kinds(events) == [EventKind.OFF_ROAD]
    # the first step with a corner beyond the lane edge (y = 1.75) plus the tolerance
    log = drive_log(xy)
    corner_y = xy[:, 1] + 0.95 + 2.3 * np.sin(log.scene.ego.states[:, 2])
    assert events[0].step >= int(np.argmax(corner_y > 1.75 + 0.3)) - 3
    assert events[0].step <= int(np.argmax(corner_y > 1.75 + 0.3)) + 1


def test_off_road_termination_is_recorded_once():
    log = drive_log(constant_speed(8.0, 5.0), termination=Termination.OFF_ROAD)
    assert kinds(off_road_events(log)) == [EventKind.OFF_ROAD]


def test_rear_ended_while_stopped_is_not_at_fault():
    ego = constant_speed(0.0, 10.0, x0=50.0)
    other = constant_speed(8.0, 10.0, x0=20.0)  # catches up from behind
    events = collision_events(drive_log(ego, [agent(other)]))
    assert len(events) == 1
    assert events[0].kind == EventKind.COLLISION_VEHICLE and not events[0].at_fault
    assert events[0].detail == "stopped ego"


def test_hit_from_behind_while_moving_is_not_at_fault():
    ego = constant_speed(3.0, 10.0, x0=50.0)
    other = constant_speed(9.0, 10.0, x0=30.0)
    (event,) = collision_events(drive_log(ego, [agent(other)]))
    assert not event.at_fault and event.detail == "hit from behind"


def test_rear_ending_a_stopped_car_is_at_fault_and_counted_once():
    ego = constant_speed(10.0, 10.0)
    parked = constant_speed(0.0, 10.0, x0=60.0)
    events = collision_events(drive_log(ego, [agent(parked)]))
    assert len(events) == 1  # overlapping for many steps, one collision
    e = events[0]
    assert e.at_fault and e.detail == "stopped agent" and e.other == "agent0"
    # first contact: ego front (x + 2.3) reaches the parked car's rear (60 - 2.25)
    assert e.step == int(np.ceil((60.0 - 2.25 - 2.3) / 1.0 - 1e-9))


def test_front_hit_on_a_slower_car_is_at_fault():
    ego = constant_speed(10.0, 10.0)
    slow = constant_speed(2.0, 10.0, x0=40.0)
    (event,) = collision_events(drive_log(ego, [agent(slow)]))
    assert event.at_fault and event.detail == "front"


def test_lateral_contact_fault_depends_on_straddling():
    ego = constant_speed(6.0, 6.0, x0=10.0)
    side = constant_speed(6.0, 6.0, x0=10.0, y=-3.5)
    side[:, 1] = np.linspace(-3.5, -1.2, len(side))  # drifts into the ego from the right
    (event,) = collision_events(drive_log(ego, [agent(side)]))
    assert event.detail == "lateral" and not event.at_fault
    ego_straddling = constant_speed(6.0, 6.0, x0=10.0, y=-1.9)
    side2 = constant_speed(6.0, 6.0, x0=10.0, y=-5.5)
    side2[:, 1] = np.linspace(-5.5, -3.4, len(side2))
    (event,) = collision_events(drive_log(ego_straddling, [agent(side2)]))
    assert event.at_fault and "straddling" in event.detail


def test_collision_kinds_by_agent_type():
    ego = constant_speed(10.0, 10.0)
    ped = agent(constant_speed(0.0, 10.0, x0=30.0), AgentType.PEDESTRIAN, 0.6, 0.6)
    cone = agent(constant_speed(0.0, 10.0, x0=60.0), AgentType.STATIC, 0.5, 0.5)
    bike = agent(constant_speed(1.0, 10.0, x0=80.0), AgentType.BICYCLE, 1.8, 0.6)
    events = collision_events(drive_log(ego, [ped, cone, bike]))
    assert kinds(events) == [EventKind.COLLISION_PEDESTRIAN, EventKind.COLLISION_LAYOUT,
                             EventKind.COLLISION_VEHICLE]
    assert [e.other_type for e in events] == ["pedestrian", "static", "bicycle"]


def test_running_a_red_light():
    log = drive_log(constant_speed(10.0, 20.0), red=True)
    events = red_light_events(log)
    assert kinds(events) == [EventKind.RED_LIGHT] and events[0].other == "j_0"
    # the front (x + 2.3) less the 0.3 m margin crosses the stop line at x = 150
    assert events[0].step == 148


def test_stopping_at_the_red_light_is_clean():
    log = drive_log(stop_at(147.5, 10.0, 30.0), red=True)
    assert red_light_events(log) == []
    assert detect_infractions(log) == []


def test_green_light_is_clean_and_lights_of_other_lanes_do_not_count():
    assert red_light_events(drive_log(constant_speed(10.0, 20.0))) == []
    log = drive_log(constant_speed(10.0, 20.0), red=True)
    log.scene.light_states[:, 0] = 0  # only the connector of lane 1 stays red
    assert red_light_events(log) == []


def test_wrong_way():
    back = constant_speed(-5.0, 2.0, x0=100.0)  # 10 m against lane 0
    events = wrong_way_events(drive_log(back, route_length=10.0))
    assert kinds(events) == [EventKind.WRONG_WAY]
    short = constant_speed(-5.0, 0.3, x0=100.0)  # 1.5 m: under the 2 m tolerance
    assert wrong_way_events(drive_log(short, route_length=10.0)) == []


def test_off_route_in_the_other_lane():
    xy = constant_speed(8.0, 10.0)
    xy[:, 1] = -3.5 * np.clip((xy[:, 0] - 20.0) / 20.0, 0.0, 1.0)  # into lane 1 (off route)
    log = drive_log(xy)
    events = off_route_events(log)
    assert kinds(events) == [EventKind.OFF_ROUTE]
    first = int(np.argmax(xy[:, 1] < -1.75))  # the centre leaves lane 0
    assert events[0].step == first
    driven = np.linalg.norm(np.diff(xy[first:], axis=0), axis=1).sum()
    assert off_route_distance(log) == pytest.approx(driven, abs=1e-6)
    assert off_road_events(log) == []
    brief = InfractionConfig(off_route_seconds=100.0)
    assert off_route_events(log, cfg=brief) == []


def test_speeding():
    log = drive_log(constant_speed(20.0, 5.0))  # 5 m/s over the 15 m/s limit throughout
    events = [e for e in detect_infractions(log) if e.kind == EventKind.SPEEDING]
    assert len(events) == 1
    stats = speeding_stats(log)
    assert stats["time_over_percent"] == pytest.approx(100.0)
    assert stats["max_excess"] == pytest.approx(5.0, abs=1e-6)
    assert speeding_stats(drive_log(constant_speed(10.0, 5.0)))["time_over_percent"] == 0.0


def test_ttc_before_hitting_a_parked_car():
    ego = constant_speed(10.0, 10.0)
    parked = constant_speed(0.0, 10.0, x0=60.0)
    ttc = ttc_violations(drive_log(ego, [agent(parked)]))
    # within 0.9 s of contact (step 53) the projected boxes overlap; never earlier than that
    assert ttc[47:53].all() and not ttc[:44].any()


def test_events_are_deterministic_and_serialisable():
    ego = constant_speed(10.0, 20.0)
    log = drive_log(ego, [agent(constant_speed(0.0, 20.0, x0=60.0))], red=True)
    first, second = detect_infractions(log), detect_infractions(log)
    assert first == second
    assert all(isinstance(e.to_dict()["kind"], str) for e in first)


def test_standing_still_with_position_noise_is_not_wrong_way():
    from momworld.sim.scores import score_drive

    xy = constant_speed(0.0, 20.0, x0=50.0)
    xy[:, 0] += 0.004 * np.sin(np.arange(len(xy)))  # jitter of a parked car: ~0.04 m/s
    log = drive_log(np.r_[constant_speed(10.0, 5.0), xy], route_length=50.0)
    assert wrong_way_events(log, cfg=InfractionConfig(wrong_way_distance=0.0)) == []
    s = score_drive(log)
    assert s.off_route == 0.0 and s.driving_score == pytest.approx(100.0)


def _with_sibling(log, outgoing: str, end_y: float, red: bool):
    """Add connector `jx` from in_0 (x 150 -> 170, y 0 -> end_y) into `outgoing` at junction J0,
    its own light red or green; the other connectors keep theirs."""
    from momworld.data.schema import LaneConnector, TurnDirection

    xs = np.linspace(150.0, 170.0, 11)
    c = np.stack([xs, np.linspace(0.0, end_y, 11)], -1)
    sib = LaneConnector("jx", c, c + [0, 1.75], c - [0, 1.75], 3.5, 15.0, "j",
                        incoming="in_0", outgoing=outgoing, turn=TurnDirection.RIGHT,
                        junction_id="J0")
    log.scene.map.connectors.append(sib)
    col = np.full((log.scene.num_steps, 1), 2 if red else 0, np.int64)
    log.scene.light_states = np.concatenate([log.scene.light_states, col], 1)
    return log


def test_grazing_the_red_sibling_of_a_green_connector_is_clean():
    log = _with_sibling(drive_log(constant_speed(10.0, 25.0)), "out_1", -3.5, red=True)
    assert red_light_events(log) == []  # drove through j_0 (green) into out_0, not into out_1


def test_one_red_light_per_junction_entry():
    log = _with_sibling(drive_log(constant_speed(10.0, 25.0), red=True), "out_0", 0.0, red=True)
    events = red_light_events(log)
    assert len(events) == 1 and events[0].other in ("j_0", "jx")


def test_first_contacts_match_a_shapely_reference_on_random_drives():
    import shapely

    from momworld.data.geometry import box_corners
    from momworld.sim.collisions import first_contacts
    from momworld.sim.log_geometry import drive_geometry

    rng = np.random.default_rng(7)
    for trial in range(5):
        ego = constant_speed(rng.uniform(3.0, 12.0), 6.0)
        ego[:, 1] = rng.uniform(-1.0, 1.0) * np.sin(np.linspace(0, 3, len(ego)))
        agents = []
        for _ in range(8):
            xy = constant_speed(rng.uniform(-6.0, 6.0), 6.0, x0=rng.uniform(5.0, 70.0),
                                y=rng.uniform(-4.0, 4.0))
            agents.append(agent(xy, length=rng.uniform(0.5, 5.0), width=rng.uniform(0.5, 2.0)))
        log = drive_log(ego, agents)
        geo = drive_geometry(log.scene)
        steps, ids = first_contacts(log, geo)
        fast = dict(zip(ids.tolist(), steps.tolist()))
        st = log.scene.agents.states
        ego_poly = shapely.polygons(geo.corners)  # (S,)
        slow = {}
        for a in range(st.shape[1]):
            boxes = shapely.polygons(box_corners(st[:, a, 0], st[:, a, 1], st[:, a, 2],
                                                 st[:, a, 5], st[:, a, 6]))
            hit = np.flatnonzero(shapely.intersects(ego_poly, boxes))
            if hit.size:
                slow[a] = int(hit[0])
        assert fast == slow, trial


def test_connector_speed_is_limited_by_its_lanes_not_its_turn_speed():
    log = drive_log(constant_speed(14.0, 20.0))  # through the junction at 14 m/s
    for c in log.scene.map.connectors:
        c.speed_limit = 6.0  # SUMO's internal-lane (turn geometry) speed
    assert speeding_stats(log)["time_over_percent"] == 0.0  # the lanes allow 15 m/s
    for lane in log.scene.map.lanes:
        lane.speed_limit = 10.0
    assert speeding_stats(log)["max_excess"] == pytest.approx(4.0, abs=1e-6)


def test_speeding_events_ignore_noise_at_the_limit_and_join_close_stretches():
    from momworld.sim.infractions import speeding_events

    t = np.arange(100) * 0.1
    wobble = 15.0 + 0.05 * np.sin(7.0 * t)  # hovers at the 15 m/s limit
    xy = np.stack([np.cumsum(wobble) * 0.1, np.zeros_like(t)], -1)
    log = drive_log(xy)
    assert speeding_events(log) == [] and speeding_stats(log)["time_over_percent"] > 0
    fast = 15.0 + 2.0 * (np.sin(2.0 * np.pi * t / 1.2) > -0.5)  # over, with 0.4 s dips
    xy = np.stack([np.cumsum(fast) * 0.1, np.zeros_like(t)], -1)
    assert len(speeding_events(drive_log(xy))) == 1
