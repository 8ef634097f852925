"""Closed-loop drives in SUMO on a tiny grid: the expert, scripted planners that stop, steer off
the road, fail or return NaN, replay traffic, determinism, the controller and the observer."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data.features import encode_observations
from momworld.sim.controller import EgoController
from momworld.sim.drive import drive_route, expert_log
from momworld.sim.drive_log import Termination
from momworld.sim.observe import LiveObserver
from momworld.sim.planners import ConstantVelocityDrivePlanner, ExpertDrivePlanner
from momworld.sim.scores import score_drive
from momworld.sim.simulation import EgoState
from sumo_world import (LOOP, nan_planner, off_road_planner, raising_planner, simulation,
                        stopping_planner, tiny_network, tiny_routes)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    net = tiny_network(tmp_path_factory.mktemp("net"))
    return net, tiny_routes(net, 2), simulation(net)


def test_expert_completes_without_infractions(world):
    _, routes, sim = world
    for route in routes:
        log = drive_route(route, sim, ExpertDrivePlanner(), "reactive", 0, config=LOOP)
        score = score_drive(log, route.tags)
        assert log.termination == Termination.COMPLETED
        assert score.completion == pytest.approx(100.0)
        assert score.infractions == {} and score.driving_score == pytest.approx(100.0)
        assert log.scene.agents.valid.any()  # it met traffic


def test_a_planner_that_stops_times_out_with_no_completion(world):
    _, routes, sim = world
    route = replace(routes[0], time_limit=8.0)
    log = drive_route(route, sim, stopping_planner(), "reactive", 0, config=LOOP)
    assert log.termination == Termination.TIME_LIMIT
    assert log.completion < 1.0
    assert float(np.abs(log.scene.ego.speed).max()) < 0.2
    assert len(log.planner_times) == 16 and np.allclose(np.diff(log.planner_times), 0.5)


def test_a_planner_that_steers_off_the_road_ends_off_road_before_sumo_sees_it(world):
    _, routes, sim = world
    log = drive_route(routes[0], sim, off_road_planner(), "reactive", 0, config=LOOP)
    assert log.termination == Termination.OFF_ROAD
    last = log.scene.ego.states[-1]
    assert not sim.on_drivable(last[0], last[1])  # the off-road pose is logged ...
    assert all(sim.on_drivable(x, y) for x, y in log.scene.ego.xy[:-1])  # ... and only it
    score = score_drive(log, routes[0].tags)
    assert score.infractions and score.driving_score < 50.0
    # SUMO is still usable afterwards (no crash, no stale state)
    again = drive_route(routes[1], sim, ExpertDrivePlanner(), "reactive", 0, config=LOOP)
    assert again.termination == Termination.COMPLETED


def test_each_route_starts_with_a_reset_planner(world):
    _, routes, sim = world
    planner = stopping_planner()
    seen = []

    def plan(observer, ego, inner=planner.plan):
        seen.append(("plan", observer.time))
        return inner(observer, ego)

    planner.plan, planner.reset = plan, lambda: seen.append(("reset", None))
    for route in routes:
        drive_route(replace(route, time_limit=1.0), sim, planner, "reactive", 0, config=LOOP)
    resets = [k for k, (what, _) in enumerate(seen) if what == "reset"]
    assert len(resets) == 2 and resets[0] == 0  # once per route, before its first plan
    assert seen[resets[1] + 1] == ("plan", 0.0)


@pytest.mark.parametrize("make, words", [(nan_planner, "NaN"), (raising_planner, "scripted")])
def test_a_failing_planner_ends_the_route_with_the_reason(world, make, words):
    _, routes, sim = world
    log = drive_route(routes[0], sim, make(), "reactive", 0, config=LOOP)
    assert log.termination == Termination.PLANNER_ERROR and words in log.reason
    assert log.scene.num_steps >= 1


def test_same_seed_same_drive_and_another_seed_other_traffic(world):
    _, routes, sim = world
    route = replace(routes[0], time_limit=12.0)
    a, b = (drive_route(route, sim, ExpertDrivePlanner(), "reactive", 3, config=LOOP)
            for _ in range(2))
    np.testing.assert_array_equal(a.scene.ego.states, b.scene.ego.states)
    np.testing.assert_array_equal(a.scene.agents.states, b.scene.agents.states)
    np.testing.assert_array_equal(a.progress, b.progress)
    c = drive_route(route, sim, ExpertDrivePlanner(), "reactive", 4, config=LOOP)
    assert c.scene.agents.ids != a.scene.agents.ids or \
        not np.array_equal(c.scene.ego.states, a.scene.ego.states)


def test_replay_traffic_plays_the_expert_log(world):
    _, routes, sim = world
    log = expert_log(routes[0], sim, 0)
    replayed = drive_route(routes[0], sim, ExpertDrivePlanner(), "replay", 0, log, config=LOOP)
    assert replayed.termination == Termination.COMPLETED
    np.testing.assert_allclose(replayed.scene.ego.xy, log.scene.ego.xy[: replayed.scene.num_steps],
                               atol=1e-6)
    n = replayed.scene.num_steps
    np.testing.assert_array_equal(replayed.scene.agents.valid, log.scene.agents.valid[:n])
    # the same clock: the signals are in the phase the logged agents saw
    assert replayed.extra["sumo_time0"] == log.extra["sumo_time0"]
    np.testing.assert_array_equal(replayed.scene.light_states, log.scene.light_states[:n])
    assert score_drive(replayed, routes[0].tags).infractions == {}
    planner = drive_route(routes[0], sim, ConstantVelocityDrivePlanner(), "replay", 0, log,
                          config=LOOP)
    assert planner.traffic == "replay" and planner.scene.agents.num_agents == \
        log.scene.agents.num_agents


def test_controller_follows_a_straight_constant_speed_plan():
    t = 0.5 * np.arange(1, 13)
    plan = np.stack([10.0 * t, 0 * t, 0 * t], -1)
    states = EgoController().follow(plan, 0.5, EgoState(5.0, -2.0, np.pi / 2, 10.0), 5)
    xy = np.array([[s.x, s.y] for s in states])
    np.testing.assert_allclose(xy[:, 0], 5.0, atol=1e-6)  # heading north: x stays
    np.testing.assert_allclose(xy[:, 1], -2.0 + 1.0 * np.arange(1, 6), atol=0.05)
    assert all(abs(s.speed - 10.0) < 0.05 for s in states)
    with pytest.raises(ValueError, match="NaN"):
        EgoController().follow(plan * np.nan, 0.5, states[0], 5)


def test_live_observation_is_the_dataset_encoding_of_the_logged_window(world):
    """The observation at a step equals encode_observations on the whole drive's scene at that
    step (same code, same frames): the window is long enough not to change it."""
    _, routes, sim = world
    log = drive_route(routes[0], sim, ExpertDrivePlanner(), "reactive", 0, config=LOOP)
    config = preset_config("sumo-6s").data
    from momworld.data.map_features import build_map_arrays

    whole = encode_observations(log.scene, build_map_arrays(log.scene), np.array([200]),
                                config)[0][0]
    observer = LiveObserver(_FixedRecorder(log), log.scene.route, log.scene.map, "r", "n")
    for k in range(201):
        observer.states.append(tuple(log.scene.ego.states[k, [0, 1, 2]]) +
                               (float(log.scene.ego.speed[k]),))
        observer.element.append(int(log.ego_element[k]))
        observer.position.append(0.0)
        observer.row_end.append(0)
    observer.replay = log.scene.agents
    live = observer.current(config)
    np.testing.assert_allclose(live.agents, whole.agents, atol=1e-6)
    np.testing.assert_allclose(live.map_points, whole.map_points, atol=1e-6)
    np.testing.assert_allclose(live.ego_status[:2], whole.ego_status[:2], atol=1e-6)


class _FixedRecorder:
    """The recorder's look-ups an observer reads, from a finished log."""

    def __init__(self, log) -> None:
        self.ego_size = (log.scene.ego.length, log.scene.ego.width)
        self.lights = list(log.scene.light_states)
        self.agent_rows = []
