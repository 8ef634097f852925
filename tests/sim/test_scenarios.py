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
    routes = [replace(r, time_limit=40.0) for r in tiny_routes(net, 2, seed=2)]
    return net, routes, simulation(net)


def _drive(world, events, seconds: float, watch):
    """The SUMO expert drives route 0 with the events; watch() after each step."""
    import libsumo

    net, routes, sim = world
    sim.reset(routes[0], planner_driven=False)
    ex = ScenarioExecutor(events)
    rows = []
    try:
        for k in range(int(seconds / 0.1)):
            frame = sim.step()
            if frame.done:
                break
            ex.step(round((k + 1) * 0.1, 6), 0.0)
            rows.append(watch(libsumo, ex))
    finally:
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
    assert 0.75 <= gap / speed <= 1.25, (gap, speed)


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
