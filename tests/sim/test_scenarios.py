"""Scripted adversarial events in SUMO on a tiny two-lane grid: the lead brakes at the stated
deceleration, the cut-in lands in the ego's lane with the stated gap; event files load and
reject bad descriptions."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from momworld.data.sumo.networks import NetworkSpec, build_network
from momworld.sim.scenarios import (EventType, ScenarioError, ScenarioEvent, ScenarioExecutor,
                                    load_scenario_set)
from sumo_world import GRID, simulation, tiny_routes

TWO_LANES = NetworkSpec("grid-3x2-two-lanes", "grid", tuple(
    (k, "2" if k == "default.lanenumber" else v) for k, v in GRID.options))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    net = build_network(TWO_LANES, tmp_path_factory.mktemp("net2"))
    routes = [replace(r, time_limit=90.0) for r in tiny_routes(net, 2, seed=2)]
    return net, routes, simulation(net)


def _drive(world, events, seconds: float, watch):
    """The SUMO expert drives route 0 with the events run by the simulation's step hook;
    watch() after each step."""
    import libsumo

    net, routes, sim = world
    sim.reset(routes[0], planner_driven=False)
    ex = ScenarioExecutor(events)
    sim.step_hooks.append(ex)
    rows = []
    try:
        for _ in range(int(seconds / 0.1)):
            frame = sim.step()
            if frame.done:
                break
            rows.append(watch(libsumo, ex))
    finally:
        sim.step_hooks.remove(ex)
        sim.close()
    return ex, rows


def test_lead_brakes_at_the_stated_deceleration(world):
    event = ScenarioEvent(EventType.LEAD_BRAKE, "time", 4.0, {"decel": 7.0, "gap": 15.0})

    def watch(libsumo, ex):
        vid = ex.runs[0].vehicle
        return libsumo.vehicle.getSpeed(vid) if vid in libsumo.vehicle.getIDList() else np.nan

    ex, speeds = _drive(world, [event], 12.0, watch)
    assert ex.runs[0].state in ("active", "done"), ex.log
    v = np.array(speeds)
    v = v[np.isfinite(v)]
    drops = -np.diff(v)
    braking = drops[drops > 1e-6]
    assert len(braking) >= 3, v
    np.testing.assert_allclose(np.median(braking) / 0.1, 7.0, atol=0.05)
    assert v.min() == 0.0  # it stopped (and drives on after the hold)


def test_cut_in_lands_with_the_stated_gap(world):
    event = ScenarioEvent(EventType.CUT_IN, "time", 6.0, {"time_gap": 1.0})

    def watch(libsumo, ex):
        vid = ex.runs[0].vehicle
        if vid not in libsumo.vehicle.getIDList():
            return None
        return (libsumo.vehicle.getLaneID(vid), libsumo.vehicle.getLaneID("ego"),
                libsumo.vehicle.getLanePosition(vid) - libsumo.vehicle.getLength(vid)
                - libsumo.vehicle.getLanePosition("ego"), libsumo.vehicle.getSpeed("ego"))

    ex, rows = _drive(world, [event], 9.0, watch)
    assert ex.runs[0].state in ("active", "done"), ex.log
    same = [r for r in rows if r is not None and r[0] == r[1]]
    assert same, rows
    _, _, gap, speed = same[0]
    assert speed > 2.0
    assert 0.9 <= gap / speed <= 1.1, (gap, speed)


def test_event_descriptions(tmp_path):
    e = ScenarioEvent.from_dict({"type": "lead_brake", "trigger": {"distance": 50},
                                 "params": {"decel": 6.5}})
    assert e.trigger == "distance" and e.at == 50.0 and e.param("decel") == 6.5
    assert e.param("hold") == 5.0 and ScenarioEvent.from_dict(e.to_dict()) == e
    for bad in ({"type": "meteor"}, {"type": "cut_in", "trigger": {"soon": 1}},
                {"type": "cut_in", "trigger": {"time": 1}, "params": {"speed": 3}}):
        with pytest.raises(ScenarioError):
            ScenarioEvent.from_dict(bad)
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"name": "mine", "version": 1, "route_set": "x",
                                "events": {"r0": [e.to_dict()]}}))
    assert load_scenario_set(path).for_route("r0") == (e,)
    with pytest.raises(ScenarioError):
        load_scenario_set(tmp_path / "missing.json")


def test_stopped_vehicle_stands_in_the_ego_lane(world):
    event = ScenarioEvent(EventType.STOPPED_VEHICLE, "distance", 15.0, {"distance": 30.0})

    def watch(libsumo, ex):
        vid = ex.runs[0].vehicle
        if vid not in libsumo.vehicle.getIDList():
            return libsumo.vehicle.getDistance("ego")
        return (libsumo.vehicle.getSpeed(vid), libsumo.vehicle.getLanePosition(vid))

    ex, rows = _drive(world, [event], 8.0, watch)
    driven = [r for r in rows if not isinstance(r, tuple)]
    assert driven and driven[-1] >= 15.0 - 1.5  # placed once the ego had driven 15 m
    seen = [r for r in rows if isinstance(r, tuple)]
    assert seen and all(speed == 0.0 for speed, _ in seen), ex.log
    assert len({round(pos, 6) for _, pos in seen}) == 1  # it does not move


def test_red_light_runner_enters_the_junction_on_red(world):
    event = ScenarioEvent(EventType.RED_LIGHT_RUNNER, "time", 0.0, {"retry": 80.0})

    def watch(libsumo, ex):
        vid = ex.runs[0].vehicle
        if vid not in libsumo.vehicle.getIDList():
            return None
        return libsumo.vehicle.getLaneID(vid), libsumo.vehicle.getNextTLS(vid)

    ex, rows = _drive(world, [event], 80.0, watch)
    run = ex.runs[0]
    if run.state in ("pending", "skipped"):
        pytest.skip(f"no red approach on this drive: {run.note}")
    seen = [r for r in rows if r is not None]
    before = [tls for lane, tls in seen if not lane.startswith(":") and tls]
    entered = [lane for lane, _ in seen if lane.startswith(":")]
    assert before and before[0][0][3] in "rR"  # its own light was red when placed
    assert entered, "the runner never entered the junction"


def test_the_frozen_event_set_covers_the_route_set():
    from momworld.sim.routes import load_route_set

    scenarios = load_scenario_set("sumo-adversarial-v1")
    routes = load_route_set(scenarios.route_set)
    assert scenarios.version == 1 and set(scenarios.events) == {r.route_id for r in routes}
    kinds = {e.type for evs in scenarios.events.values() for e in evs}
    # the route set's networks have no sidewalks: no pedestrian events
    assert kinds == set(EventType) - {EventType.PEDESTRIAN_CROSSING}
    for route in routes:
        for e in scenarios.for_route(route.route_id):
            if e.type is EventType.RED_LIGHT_RUNNER:
                assert "traffic_light" in route.tags
            if e.type is EventType.LEAD_BRAKE:
                assert 6.0 <= e.param("decel") <= 8.0


@pytest.mark.slow  # reads the 8 networks of the route set
def test_the_frozen_event_set_is_its_placement():
    from momworld.sim.scenario_gen import place_events

    assert place_events().events == load_scenario_set("sumo-adversarial-v1").events


def test_pedestrian_steps_onto_the_crossing_ahead_of_the_ego(tmp_path_factory):
    import libsumo

    from momworld.data.sumo.mapping import read_map
    from momworld.sim.simulation import Simulation
    from sumo_world import SIM

    spec = replace(GRID, name="grid-3x2-pedestrians", pedestrians=True)
    net = build_network(spec, tmp_path_factory.mktemp("netped"))
    route = replace(tiny_routes(net, 2, seed=2)[0], time_limit=60.0)
    sim = Simulation(read_map(net, net.name), net, SIM)
    sim.reset(route, planner_driven=False)
    ex = ScenarioExecutor([ScenarioEvent(EventType.PEDESTRIAN_CROSSING, "time", 0.0)])
    sim.step_hooks.append(ex)
    roads, junction = [], None
    try:
        for _ in range(400):
            if sim.step().done:
                break
            pid = ex.runs[0].vehicle
            if pid and junction is None:
                out = ex.runs[0].note.split()[-1]
                junction = libsumo.edge.getFromJunction(out)
            if pid in libsumo.person.getIDList():
                roads.append(libsumo.person.getRoadID(pid))
    finally:
        sim.close()
    assert ex.runs[0].state in ("active", "done"), ex.log
    assert any(r.startswith(f":{junction}_c") for r in roads), roads  # on that crossing
    assert out in route.edges  # the road it crosses is the ego's next one


def test_pedestrian_needs_sidewalks(world):
    ex, _ = _drive(world, [ScenarioEvent(EventType.PEDESTRIAN_CROSSING, "time", 0.0,
                                         {"retry": 3.0, "lookahead": 1000.0})], 20.0,
                   lambda libsumo, ex: None)
    assert ex.runs[0].state == "skipped" and "without --pedestrians" in ex.runs[0].note
