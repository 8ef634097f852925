"""Observations from live arrays: the dataset's own features, the stated frames, the route
command from the ego's place, and simplified map polylines."""

import time

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.data.batch import EgoStatusIndex, MapAttrIndex
from momworld.data.features import encode_observations
from momworld.data.live import LiveMap, ego_state, observation_from_arrays, route_command
from momworld.data.map_features import (build_map_arrays, build_map_arrays_of,
                                        select_polylines)
from momworld.data.route import locate_on_route
from momworld.data.schema import AgentIndex, AgentType, Command, Lane, SchemaError, TurnDirection
from momworld.data.sumo.routing import route_commands
from momworld.data.synthetic import straight_road_scene
from momworld.model import StreamingPlanner
from momworld.model.example_inputs import arc_vocabulary
from momworld.model.planner import MomWorld


@pytest.fixture(scope="module")
def cfg():
    return preset_config("tiny", ())


def _live_inputs(scene, t):
    valid = scene.agents.valid[t]
    return (scene.ego.states[t], scene.agents.states[t][valid], scene.agents.types[valid],
            scene.light_states[t])


@pytest.mark.parametrize("t", [0, 37, 119])
def test_live_observation_equals_the_dataset_feature_path(cfg, t):
    scene = straight_road_scene(num_agents=12, seed=3, red_light=True)
    scene.agents.valid[t, 2] = False  # an absent agent is simply not passed
    want, _ = encode_observations(scene, build_map_arrays(scene), np.array([t]), cfg.data)
    live = LiveMap.build(scene.map, scene.route)
    got = observation_from_arrays(live, *_live_inputs(scene, t), cfg.data,
                                  command=int(scene.commands[t]), ego_size=(4.6, 1.9))
    for name in vars(got):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name)[0], err_msg=name)


def test_frames_are_x_forward_y_left_counter_clockwise(cfg):
    scene = straight_road_scene(num_agents=0)
    live = LiveMap.build(scene.map, scene.route)
    ego = ego_state(10.0, 0.0, np.pi / 2, 5.0, acceleration=1.0, yaw_rate=0.2)  # facing +y
    agents = np.array([[10.0, 20.0, np.pi / 2, 0.0, 3.0, 4.5, 1.8],  # 20 m ahead
                       [0.0, 0.0, np.pi, -2.0, 0.0, 4.5, 1.8]])  # 10 m to the left (-x)
    obs = observation_from_arrays(live, ego, agents, [AgentType.VEHICLE] * 2, None, cfg.data)
    np.testing.assert_allclose(obs.agents[0, :3], [0.0, 10.0, np.pi / 2], atol=1e-9)  # nearest
    np.testing.assert_allclose(obs.agents[1, :5], [20.0, 0.0, 0.0, 3.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(obs.agents[0, AgentIndex.VX:AgentIndex.VY + 1], [0.0, 2.0],
                               atol=1e-9)
    np.testing.assert_allclose(obs.ego_status[[EgoStatusIndex.VX, EgoStatusIndex.VY,
                                               EgoStatusIndex.AX, EgoStatusIndex.YAW_RATE]],
                               [5.0, 0.0, 1.0, 0.2], atol=1e-9)
    lane_y = obs.map_points[obs.map_mask][:, :, 1]  # the road along global +x lies to the right
    assert (lane_y < 0).any() and obs.map_attrs[obs.map_mask][:, MapAttrIndex.ON_ROUTE].any()


def test_route_command_from_the_ego_position():
    scene = straight_road_scene(num_agents=0)
    scene.map.connectors[0].turn = TurnDirection.RIGHT  # j_0 starts at x = 150
    live = LiveMap.build(scene.map, scene.route)
    assert route_command(live, [20.0, 0.0]) == Command.STRAIGHT  # 130 m before the turn
    assert route_command(live, [120.0, 0.3]) == Command.RIGHT  # 30 m before it
    assert route_command(live, [160.0, 0.0]) == Command.RIGHT  # in it
    # in_1, beside the route's lane: commanded from the nearest route element, 50 m before
    # the turn (beyond the 40 m look-ahead); far from the route: UNKNOWN
    assert locate_on_route(live.route, live.map, np.array([100.0, -3.5]))[0] == -1
    assert route_command(live, [100.0, -3.5]) == Command.STRAIGHT
    assert route_command(live, [125.0, -3.5]) == Command.RIGHT
    assert route_command(live, [100.0, -40.0]) == Command.UNKNOWN
    assert locate_on_route(live.route, live.map, np.array([160.0, 0.0])) == (1, pytest.approx(10.0))
    element, position = locate_on_route(live.route, live.map, np.array([120.0, 0.3]))
    want = route_commands(live.route, np.array([element]), np.array([position]), live.map)
    assert want[0] == Command.RIGHT


def test_bad_live_inputs_name_the_field(cfg):
    scene = straight_road_scene(num_agents=0)
    with pytest.raises(SchemaError, match="route"):
        LiveMap.build(scene.map, ["in_0", "nowhere"])
    live = LiveMap.build(scene.map, scene.route)
    with pytest.raises(SchemaError, match="ego"):
        observation_from_arrays(live, np.zeros(3), np.zeros((0, 7)), [], None, cfg.data)
    with pytest.raises(SchemaError, match="light_states"):
        observation_from_arrays(live, scene.ego.states[0], np.zeros((0, 7)), [], [0, 0, 0],
                                cfg.data)


def test_a_live_observation_drives_the_streaming_planner(cfg):
    scene = straight_road_scene(num_agents=6)
    live = LiveMap.build(scene.map, scene.route)
    torch.manual_seed(0)
    vocab = arc_vocabulary(cfg.model.scorer.num_candidates, cfg.data.num_waypoints,
                           cfg.data.waypoint_interval, seed=1)
    planner = StreamingPlanner(MomWorld(cfg, vocab))
    for k, t in enumerate(range(0, 11)):  # 10 Hz
        obs = observation_from_arrays(live, *_live_inputs(scene, t), cfg.data)
        plan = planner.step(obs, time=0.1 * t)
        assert plan.shape == (1, cfg.data.num_waypoints, 3)
    assert planner.last_valid.tolist() == [1.0]


def _dense_lane_scene(spacing: float):
    scene = straight_road_scene(num_agents=0)
    xs = np.arange(-1000.0, 1000.0 + spacing / 2, spacing)  # a 2 km lane, gently curved
    c = np.stack([xs, 30.0 + 1e-4 * xs**2 / 2e1], -1)
    scene.map.lanes.append(Lane("long_0", c, c + [0, 1.75], c - [0, 1.75], 3.5, 20.0, "long"))
    return scene


def test_dense_polylines_are_simplified_and_keep_their_shape(cfg):
    scene = _dense_lane_scene(0.05)  # 40 000 vertices
    exact = build_map_arrays_of(scene.map, scene.route, tolerance=0.0)
    simple = build_map_arrays(scene)
    assert len(simple.points) < len(exact.points) / 20
    poses = scene.ego.states[::10, :3]
    d = cfg.data
    args = (scene.light_states, poses, np.arange(0, scene.num_steps, 10), d.map_radius,
            d.max_polylines, d.points_per_polyline)
    a, b = select_polylines(exact, *args), select_polylines(simple, *args)
    np.testing.assert_array_equal(a.index, b.index)
    np.testing.assert_allclose(a.points, b.points, atol=0.06)  # within the tolerance


@pytest.mark.slow
def test_simplification_speeds_up_map_selection_per_frame(cfg):
    """Prints ms per frame with and without simplification (a 2 km lane at 5 cm)."""
    scene = _dense_lane_scene(0.05)
    d = cfg.data
    per_frame = {}
    for name, arrays in (("raw", build_map_arrays_of(scene.map, scene.route, tolerance=0.0)),
                         ("simplified", build_map_arrays(scene))):
        start = time.perf_counter()
        for t in range(50):
            select_polylines(arrays, scene.light_states, scene.ego.states[t:t + 1, :3],
                             np.array([t]), d.map_radius, d.max_polylines,
                             d.points_per_polyline)
        per_frame[name] = (time.perf_counter() - start) / 50
        print(f"{name}: {per_frame[name] * 1e3:.2f} ms per frame")
    assert per_frame["simplified"] < per_frame["raw"] / 5
