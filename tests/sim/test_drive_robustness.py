"""`momworld drive` robustness: scripted events run for one drive and logged in the drive, the
scenario set and the corruption in the resume key and the run's files, and a corruptor applied
to every call of the model planner (a dropped frame resets its history)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.data.corruptions import LiveCorruptor, parse_corruptions
from momworld.sim.drive import drive_route
from momworld.sim.planners import ModelDrivePlanner, PlannerSpec
from momworld.sim.runner import DriveRequest, run_drives, task_key
from momworld.sim.scenarios import EventType, ScenarioEvent
from sumo_world import simulation, tiny_network, tiny_routes


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    net = tiny_network(tmp_path_factory.mktemp("net"))
    routes = [replace(r, time_limit=6.0) for r in tiny_routes(net, 2)]
    return net, routes, simulation(net)


STOPPED = ScenarioEvent(EventType.STOPPED_VEHICLE, "time", 0.5, {"distance": 30.0})


def test_a_scripted_event_is_run_and_logged_in_the_drive(world):
    from momworld.sim.planners import ConstantVelocityDrivePlanner

    _, routes, sim = world
    log = drive_route(routes[0], sim, ConstantVelocityDrivePlanner(), seed=1, events=[STOPPED])
    assert sim.step_hooks == []  # the executor was for this drive only
    (event,) = log.extra["events"]
    assert event["type"] == "stopped_vehicle"
    assert event["state"] in ("active", "done"), event
    assert event["start"] == pytest.approx(0.5, abs=0.11) and event["vehicle"]
    clean = drive_route(routes[0], sim, ConstantVelocityDrivePlanner(), seed=1)
    assert "events" not in clean.extra


def test_resume_key_holds_the_events_and_the_corruption(world):
    _, routes, _ = world
    data, spec = routes[0].to_dict(), PlannerSpec("constant-velocity")
    clean = task_key(data, spec, "reactive", 0, "")
    evs = (STOPPED.to_dict(),)
    keys = {clean, task_key(data, spec, "reactive", 0, "", evs),
            task_key(data, spec, "reactive", 0, "", (), "agent_dropout:0.5", 0),
            task_key(data, spec, "reactive", 0, "", (), "agent_dropout:0.5", 1)}
    assert len(keys) == 4
    assert task_key(data, spec, "reactive", 0, "", (), "", 7) == clean


def test_a_run_with_a_scenario_set_states_it_and_tables_events(world, tmp_path):
    net, routes, _ = world
    scenario_file = tmp_path / "mine.json"
    scenario_file.write_text(json.dumps({
        "name": "mine", "version": 1, "route_set": "tiny",
        "events": {routes[0].route_id: [STOPPED.to_dict()]}}))
    pairs = tuple((r, net) for r in routes)
    request = DriveRequest("tiny", pairs, PlannerSpec("constant-velocity"), "reactive", 1, 0,
                           tmp_path / "run", clips=0, scenarios=str(scenario_file))
    result = run_drives(request)
    data = json.loads((tmp_path / "run" / "results.json").read_text())
    assert data["scenario_set"] == str(scenario_file) and data["corrupt"] == ""
    by_id = {r["route_id"]: r for r in data["per_route"]}
    assert [e["type"] for e in by_id[routes[0].route_id]["events"]] == ["stopped_vehicle"]
    assert by_id[routes[1].route_id]["events"] == []
    row = data["per_event_type"]["stopped_vehicle"]
    assert row["routes"] == 1 and row["fired"] == 1
    assert row["driving_score"] == by_id[routes[0].route_id]["score"]["driving_score"]
    report = (tmp_path / "run" / "report.md").read_text()
    assert f"Scenario set: {scenario_file}" in report and "| stopped_vehicle | 1 | 1 |" in report
    # the same folder without the events: a new key for the route that had them
    clean = run_drives(replace(request, scenarios=""))
    assert clean.skipped == 1  # the route without events is resumed
    assert result.results[0]["key"] != clean.results[0]["key"]


class _SpyStreaming:
    """A stand-in `StreamingPlanner`: records what it is given, plans to stand still."""

    def __init__(self) -> None:
        cfg = preset_config("tiny")
        self.model = type("M", (), {"config": cfg})()
        self.seen, self.resets = [], 0
        self.last_valid = torch.ones(1)
        self.steps = cfg.data.num_waypoints

    def reset(self) -> None:
        self.resets += 1

    def step(self, obs, time=None):
        self.seen.append(obs)
        return torch.zeros(1, self.steps, 3)


def _spy_drive(world, corrupt: str = ""):
    _, routes, sim = world
    spy = _SpyStreaming()
    planner = ModelDrivePlanner("momworld", spy)
    if corrupt:
        planner.corruptor = LiveCorruptor(parse_corruptions(corrupt), seed=3)
        planner.corruptor.step = 99  # drive_route starts each route afresh
    drive_route(routes[1], sim, planner, seed=1)  # an agent in view at every call
    return spy, planner


def test_the_model_planner_sees_the_corrupted_observation(world):
    clean, _ = _spy_drive(world)
    hidden, planner = _spy_drive(world, "agent_dropout:1")
    assert len(clean.seen) == len(hidden.seen) > 3
    assert planner.corruptor.step == len(hidden.seen)  # reset per route, one draw per call
    assert sum(int(o.agent_mask.sum()) for o in clean.seen) > 0
    assert all(int(o.agent_mask.sum()) == 0 for o in hidden.seen)
    np.testing.assert_array_equal(clean.seen[0].map_mask, hidden.seen[0].map_mask)
    assert clean.resets == hidden.resets == 1  # the route's own reset, before its first call
    dropped, _ = _spy_drive(world, "dropped_frame:1")
    assert dropped.resets == 1 + len(dropped.seen)  # and every call without history
