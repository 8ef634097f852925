"""The loop's figures of a drive (`sim.loop_health`): planned vs driven speed over each call's
first second, standing calls whose plan moves the ego, the model planner's history validity."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.model import StreamingPlanner
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.planner import MomWorld
from momworld.sim.drive import drive_route
from momworld.sim.drive_log import Termination
from momworld.sim.loop_health import loop_health, plan_distance
from momworld.sim.planners import ConstantVelocityDrivePlanner, ModelDrivePlanner
from drive_factories import constant_speed, drive_log
from sumo_world import LOOP, simulation, tiny_network, tiny_routes


def _straight(speed: float, interval: float, count: int) -> np.ndarray:
    t = interval * np.arange(1, count + 1)
    return np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], -1)


def test_plan_distance_is_the_metres_to_the_pose_one_second_ahead():
    assert plan_distance(_straight(10.0, 0.5, 12), 0.5) == pytest.approx(10.0)
    assert plan_distance(_straight(10.0, 0.1, 40), 0.1) == pytest.approx(10.0)
    # between waypoints: linear from the ego (t = 0) to the first waypoint at 1.5 s
    assert plan_distance(_straight(4.0, 1.5, 4), 1.5) == pytest.approx(4.0)
    sideways = np.array([[0.0, 3.0, 0.0], [0.0, 4.0, 0.0]])  # 4 m to the left at 1 s
    assert plan_distance(sideways, 0.5) == pytest.approx(4.0)
    assert np.isnan(plan_distance(_straight(10.0, 0.1, 5), 0.1))  # shorter than 1 s


def test_planned_and_driven_speed_and_standing_calls_of_a_scripted_drive():
    # 2 s standing, then 8 m/s for 4 s; calls every 0.5 s (steps 0, 5, ..., 55)
    xy = np.concatenate([np.zeros((20, 2)), constant_speed(8.0, 4.0, x0=0.0)])
    log = drive_log(xy)
    calls = len(log.planner_times)
    assert calls == 12
    planned = np.array([0.0, 0.0, 2.0, 2.0] + [10.0] * 8)  # m in the plan's first second
    log.extra["plan_distance_1s"] = planned
    log.extra["history_valid"] = np.array([0.0] + [1.0] * 11)
    out = loop_health(log)
    assert out["calls"] == calls
    assert out["history_valid_share"] == pytest.approx(11 / 12)
    assert out["plan_speed_1s_mean"] == pytest.approx(planned.mean())
    # driven over 1 s from each call with a step 1 s later (calls at steps <= 49: 10 of 12)
    k = np.arange(0, 50, 5)
    driven = np.hypot(*(xy[k + 10] - xy[k]).T)
    assert out["driven_speed_1s_mean"] == pytest.approx(driven.mean())
    assert out["speed_error_1s_mean"] == pytest.approx(np.abs(planned[:10] - driven).mean())
    # standing at steps 0, 5, 10, 15 (speed < 0.5 m/s); two of their four plans move the ego
    assert out["standing_calls"] == 4
    assert out["standing_calls_plan_moves"] == pytest.approx(0.5)


def test_a_drive_without_plans_has_no_figures():
    log = drive_log(constant_speed(8.0, 3.0))
    log.planner_times = np.zeros(0)
    out = loop_health(log)
    assert out["calls"] == 0 and out["history_valid_share"] is None
    assert out["plan_speed_1s_mean"] is None and out["standing_calls_plan_moves"] is None


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    net = tiny_network(tmp_path_factory.mktemp("net"))
    return tiny_routes(net, 1), simulation(net)


def test_a_model_drive_logs_each_calls_history_validity_and_plan_distance(world):
    routes, sim = world
    cfg = preset_config("tiny")
    torch.manual_seed(0)
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    planner = ModelDrivePlanner("momworld", StreamingPlanner(MomWorld(cfg, vocab).eval()))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        log = drive_route(replace(routes[0], time_limit=4.0), sim, planner, "reactive", 0,
                          config=LOOP)
    finally:
        torch.set_num_threads(threads)
    calls = len(log.planner_times)
    assert calls >= 4
    # v_t = 0 on the first call of the route only: the history is the call 0.5 s earlier
    np.testing.assert_array_equal(log.extra["history_valid"], [0.0] + [1.0] * (calls - 1))
    assert log.extra["plan_distance_1s"].shape == (calls,)
    assert np.isfinite(log.extra["plan_distance_1s"]).all()
    out = loop_health(log)
    assert out["history_valid_share"] == pytest.approx((calls - 1) / calls)
    assert out["calls"] == calls and out["plan_speed_1s_mean"] is not None


def test_a_model_drive_with_route_candidates(world):
    # the streaming planner's path with the extra candidates (model.scorer.route_candidates)
    # built from the loop's own observations: every call plans, every plan finite (which row
    # wins and what it is: tests/model/test_route_candidates.py)
    routes, sim = world
    cfg = preset_config("tiny", ["model.scorer.route_candidates=true"])
    torch.manual_seed(0)
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    planner = ModelDrivePlanner("base", StreamingPlanner(MomWorld(cfg, vocab).eval()))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        log = drive_route(replace(routes[0], time_limit=4.0), sim, planner, "reactive", 0,
                          config=LOOP)
    finally:
        torch.set_num_threads(threads)
    assert log.termination != Termination.PLANNER_ERROR, log.reason
    assert len(log.planner_times) >= 4 and np.isfinite(log.extra["plans_xy"]).all()


def test_the_model_planners_plans_reach_the_tracker_compensated(world, monkeypatch):
    # model.control.compensation is read by the closed-loop adapter and handed to the
    # controller, which compensates every plan before tracking it (what it does:
    # tests/sim/test_controller.py); the baselines' plans go as they are
    import momworld.sim.controller as controller

    routes, sim = world
    rounds = []
    real = controller.compensate_plans

    def counting(plans, interval, steps, start, cfg, iterations):
        rounds.append(iterations)
        return real(plans, interval, steps, start, cfg, iterations)

    monkeypatch.setattr(controller, "compensate_plans", counting)
    cfg = preset_config("tiny", ["model.control.compensation=3"])
    torch.manual_seed(0)
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    planner = ModelDrivePlanner("base", StreamingPlanner(MomWorld(cfg, vocab).eval()))
    assert planner.compensation == 3
    log = drive_route(replace(routes[0], time_limit=2.0), sim, planner, "reactive", 0,
                      config=LOOP)
    assert rounds and set(rounds) == {3} and len(rounds) == len(log.planner_times)
    assert log.extra["compensation"] == 3  # recorded (results.json: tracker_compensation)
    rounds.clear()
    log = drive_route(replace(routes[0], time_limit=2.0), sim, ConstantVelocityDrivePlanner(),
                      "reactive", 0, config=LOOP)
    assert rounds == [] and log.extra["compensation"] == 0
