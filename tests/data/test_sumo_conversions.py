"""The pure SUMO conversions, the route command rule and the endpoint command."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from momworld.data.commands import endpoint_command, endpoint_commands
from momworld.data.schema import Command, LightState, TurnDirection
from momworld.data.sumo.conversions import (agent_type_from_vclass, front_to_centre,
                                            heading_to_sumo_angle, light_state_from_char,
                                            light_states_from_string, sumo_angle_to_heading,
                                            turn_from_direction)
from momworld.data.sumo.mapping import offset_polyline
from momworld.data.sumo.routing import dedupe_consecutive, element_starts, route_commands
from momworld.data.synthetic import straight_road_scene


def test_sumo_angle_is_clockwise_from_north():
    # north, east, south, west
    np.testing.assert_allclose(sumo_angle_to_heading([0.0, 90.0, 180.0, 270.0, 45.0]),
                               [np.pi / 2, 0.0, -np.pi / 2, np.pi, np.pi / 4], atol=1e-12)


@given(st.floats(0.0, 359.999))
def test_sumo_angle_round_trip(angle):
    back = heading_to_sumo_angle(sumo_angle_to_heading(angle))
    assert abs((back - angle + 180.0) % 360.0 - 180.0) < 1e-9


def test_front_bumper_to_box_centre():
    front = np.array([[10.0, 5.0], [0.0, 0.0]])
    heading = sumo_angle_to_heading(np.array([90.0, 0.0]))  # east, north
    centre = front_to_centre(front, heading, np.array([4.0, 5.0]))
    np.testing.assert_allclose(centre, [[8.0, 5.0], [0.0, -2.5]], atol=1e-12)


def test_light_characters_and_gather():
    assert light_state_from_char("G") == LightState.GREEN
    assert light_state_from_char("o") == LightState.GREEN  # signal off: free to go
    assert light_state_from_char("y") == LightState.YELLOW
    assert light_state_from_char("u") == LightState.RED
    with pytest.raises(ValueError, match="'x'"):
        light_state_from_char("x")
    got = light_states_from_string("rGyRgO", np.array([5, 0, 2, 1]))
    assert got.tolist() == [LightState.GREEN, LightState.RED, LightState.YELLOW,
                            LightState.GREEN]


def test_turns_and_types():
    assert turn_from_direction("L") == TurnDirection.LEFT
    assert turn_from_direction("r") == TurnDirection.RIGHT
    assert turn_from_direction("t") == TurnDirection.UTURN
    assert turn_from_direction("s") == TurnDirection.STRAIGHT
    assert agent_type_from_vclass("bicycle").name == "BICYCLE"
    assert agent_type_from_vclass("passenger").name == "VEHICLE"
    assert agent_type_from_vclass("pedestrian").name == "PEDESTRIAN"


def test_offset_polyline_left_is_positive():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    left = offset_polyline(line, 1.0)
    np.testing.assert_allclose(left[0], [0.0, 1.0])
    np.testing.assert_allclose(left[-1], [9.0, 10.0])


def test_endpoint_command_threshold():
    ahead = np.stack([np.linspace(1, 30, 12), np.zeros(12)], -1)
    assert endpoint_command(ahead) == Command.STRAIGHT
    assert endpoint_command(ahead + [0.0, 2.0]) == Command.LEFT
    assert endpoint_command(ahead - [0.0, 2.5]) == Command.RIGHT
    assert endpoint_command(ahead + [0.0, 1.99]) == Command.STRAIGHT
    batch = np.stack([ahead, ahead + [0, 3], ahead - [0, 3]])  # (B, T, 2)
    assert endpoint_commands(batch).tolist() == [1, 0, 2]
    with pytest.raises(ValueError, match="future_xy_local"):
        endpoint_command(np.zeros((0, 2)))


def test_dedupe_keeps_order_and_step_index():
    route, index = dedupe_consecutive(["a", "a", "", "b", "b", "a"])
    assert route == ["a", "b", "a"]
    assert index.tolist() == [0, 0, -1, 1, 1, 2]


def test_route_command_from_next_turn_within_lookahead():
    scene = straight_road_scene(num_lanes=2)
    scene.map.connectors[0].turn = TurnDirection.RIGHT  # j_0 joins in_0 (x 150) to out_0
    route = ["in_0", "in_1", "j_0", "out_0"]  # a lane change on the edge "in" first
    starts = element_starts(route, scene.map)
    np.testing.assert_allclose(starts, [0.0, 0.0, 200.0, 220.0])
    element = np.array([0, 1, 1, 2, 3, -1])
    position = np.array([10.0, 150.0, 170.0, 5.0, 1.0, 0.0])  # metres from element start
    got = route_commands(route, element, position, scene.map, lookahead=40.0)
    assert got.tolist() == [Command.STRAIGHT, Command.STRAIGHT, Command.RIGHT, Command.RIGHT,
                            Command.STRAIGHT, Command.UNKNOWN]
