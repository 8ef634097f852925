"""The closed loop's shortcuts change nothing: a drive with them is bitwise the drive made the
plain way (every pose, agent, light, command, progress, plan and score).

The shortcuts: the SUMO-driven ego's pose computed for its last two steps only, observations
that convert the agents of the encoded steps only, the route's command table built once per
drive, one vectorised polygon query per step for the route element, a signal row reused while
the signal strings stay the same, the controller simulating only the steps it drives. The
plain way is each one switched back to the computation it replaces.
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest
import shapely
import torch

from momworld.config import preset_config
from momworld.data.geometry import pose_to_local
from momworld.data.sumo import kinematics, recorder
from momworld.data.sumo.routing import route_commands
from momworld.model import StreamingPlanner
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.planner import MomWorld
from momworld.sim import controller, observe, progress, simulation
from momworld.sim.drive import drive_route
from momworld.sim.planners import DrivePlanner, ExpertDrivePlanner, ModelDrivePlanner
from momworld.sim.scores import score_drive
from sumo_world import LOOP, simulation as make_simulation, tiny_network, tiny_routes


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    net = tiny_network(tmp_path_factory.mktemp("net"))
    return tiny_routes(net, 1), make_simulation(net)


class _ModelFollowingTheExpert(DrivePlanner):
    """Follows the expert's logged drive (poses 0.5 s apart ahead of the current step, so it
    keeps to the road); an untrained tiny MomWorld plans on the live observation at every call
    too, its plans kept: the model's observation path over a whole drive."""

    name = "model-following-expert"

    def __init__(self, expert) -> None:
        cfg = preset_config("tiny")
        torch.manual_seed(0)
        vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                               cfg.data.waypoint_interval, seed=1)
        self.model = ModelDrivePlanner("momworld",
                                       StreamingPlanner(MomWorld(cfg, vocab).eval()))
        self.expert, self.model_plans = expert.scene.ego.states, []
        self.interval, self.history_steps = self.model.interval, self.model.history_steps

    def reset(self) -> None:
        self.model.reset()

    def plan(self, observer, ego):
        self.model_plans.append(self.model.plan(observer, ego)[0])
        now = observer.num_steps - 1
        ahead = np.minimum(now + 5 * np.arange(1, 13), len(self.expert) - 1)
        return pose_to_local(self.expert[ahead, :3], ego.pose), 0.5


def _plain_locate(self, x, y):
    """RouteTracker.locate with one polygon query per route element."""
    stage_now = self.stages[max(self.element, 0)]
    hits = [j for j, poly in enumerate(self.polygons)
            if self.stages[j] >= stage_now - 1 and shapely.intersects_xy(poly, x, y)]
    if not hits:
        return -1, self.progress
    ahead = [j for j in hits if self.stages[j] >= stage_now]
    j = min(ahead or hits, key=lambda k: (self.stages[k], k))
    s = self.starts[j] + self.lines[j].project(shapely.Point(x, y)) - self.start_pos
    return j, float(s)


class _PlainCommands:
    """The observer's command table, rebuilt from the route on every call."""

    def __init__(self, route, map_data) -> None:
        self.route, self.map = route, map_data

    def commands(self, element, position):
        return route_commands(self.route, element, position, self.map)


def _plain_way(patch) -> None:
    whole = kinematics.trailing_pose

    def whole_pose(front, length, first, last=None):
        centre, heading = whole(front, length, first)
        return (centre, heading) if last is None else (centre[-last:], heading[-last:])

    window_scene = observe.LiveObserver.window_scene
    init = observe.LiveObserver.__init__

    def plain_init(self, recorder_, route, map_data, *args, **kwargs):
        init(self, recorder_, route, map_data, *args, **kwargs)
        self._commands = _PlainCommands(self.route, map_data)

    track = controller.track_plans
    patch.setattr(controller, "track_plans",  # the whole rollout; the controller reads its start
                  lambda *args, keep=None, **kwargs: track(*args, **kwargs))
    patch.setattr(simulation, "trailing_pose", whole_pose)
    patch.setattr(observe.LiveObserver, "window_scene",
                  lambda self, radius=None, history=None: window_scene(self, radius))
    patch.setattr(observe.LiveObserver, "__init__", plain_init)
    patch.setattr(progress.RouteTracker, "locate", _plain_locate)
    patch.setattr(recorder.Recorder, "_light_row", recorder.Recorder._light_row_of)


def _record(log, tags) -> dict:
    s = log.scene
    out = {"ego": s.ego.states, "agents": s.agents.states, "valid": s.agents.valid,
           "ids": np.array(s.agents.ids), "lights": s.light_states, "commands": s.commands,
           "progress": log.progress, "element": log.ego_element, "times": log.planner_times,
           "end": np.array([str(log.termination), log.reason])}
    if "plans_xy" in log.extra:
        out["plans"] = log.extra["plans_xy"]
    score = score_drive(log, tags)
    out.update({f"score.{f.name}": np.array(repr(getattr(score, f.name)))
                for f in fields(score)})
    return out


@pytest.fixture
def one_thread():
    """One torch thread, as in a drive worker (and far cheaper than two on a busy machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("planner", ["expert", "model"])
def test_a_drive_with_the_shortcuts_is_the_plain_drive(world, planner, monkeypatch, one_thread):
    routes, sim = world
    route = replace(routes[0], time_limit=14.0)
    if planner == "expert":
        planners = [ExpertDrivePlanner(), ExpertDrivePlanner()]
    else:
        expert = drive_route(route, sim, ExpertDrivePlanner(), "reactive", 2, config=LOOP)
        planners = [_ModelFollowingTheExpert(expert) for _ in range(2)]
    fast = drive_route(route, sim, planners[0], "reactive", 2, config=LOOP)
    with monkeypatch.context() as patch:
        _plain_way(patch)
        plain = drive_route(route, sim, planners[1], "reactive", 2, config=LOOP)
    a, b = _record(fast, route.tags), _record(plain, route.tags)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    model_plans = [getattr(p, "model_plans", []) for p in planners]
    np.testing.assert_array_equal(np.array(model_plans[0]), np.array(model_plans[1]))
    assert fast.scene.num_steps > 40 and fast.scene.agents.valid.any()
    if planner == "model":
        assert len(model_plans[0]) == len(fast.planner_times) > 10
