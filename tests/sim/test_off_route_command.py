"""The planner's command when the ego's centre is on no route element: taken from the nearest
route element (`RouteTracker.nearest`), never UNKNOWN, which no training sample holds."""

import numpy as np
import pytest

from momworld.data.schema import Command, TurnDirection
from momworld.data.sumo.mapping import read_map
from momworld.data.sumo.routing import RouteCommandTable
from momworld.sim import drive
from momworld.sim.progress import RouteTracker, route_elements
from momworld.sim.simulation import EgoState, Frame
from sumo_world import tiny_network, tiny_routes


@pytest.fixture(scope="module")
def turning_route(tmp_path_factory):
    """A route of the tiny grid with a turn, its tracker and the map."""
    net = tiny_network(tmp_path_factory.mktemp("net"))
    sumo_map = read_map(net, net.name)
    for route in tiny_routes(net, 12, seed=4):
        elements = route_elements(route, sumo_map)
        conns = sumo_map.map.connector_index
        turns = [r for r in elements if r in conns and sumo_map.map.connectors[conns[r]].turn
                 in (TurnDirection.LEFT, TurnDirection.RIGHT)]
        if turns:
            return elements, sumo_map.map, turns[0]
    pytest.skip("no route of the tiny grid turns")


def _beside(line: np.ndarray, metres: float) -> np.ndarray:
    """The middle of a centreline moved `metres` to its left."""
    k = len(line) // 2
    d = line[k + 1] - line[k - 1]
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return line[k] + metres * normal


def _centreline(map_data, element_id):
    conns = map_data.connector_index
    if element_id in conns:
        return map_data.connectors[conns[element_id]].centerline
    return map_data.lanes[map_data.lane_index[element_id]].centerline


def test_a_point_beside_a_turn_is_commanded_as_the_turn(turning_route):
    elements, map_data, turn_id = turning_route
    tracker = RouteTracker(elements, map_data)
    j_turn = elements.index(turn_id)
    tracker.element = j_turn - 1  # the ego came along the route up to the junction
    line = _centreline(map_data, turn_id)
    point = _beside(line, 4.5)  # outside the connector's polygon, cutting the corner
    assert tracker.locate(*point)[0] == -1
    j, position = tracker.nearest(*point)
    assert j == j_turn
    assert 0.0 < position < float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())
    table = RouteCommandTable.of(elements, map_data)
    want = table.commands(np.array([j_turn]), np.array([position]))[0]
    assert want in (Command.LEFT, Command.RIGHT)
    assert table.commands(np.array([j]), np.array([position]))[0] == want
    assert table.commands(np.array([-1]), np.array([0.0]))[0] == Command.UNKNOWN


def test_the_loop_passes_the_nearest_element_and_logs_the_step_off_route(turning_route):
    elements, map_data, turn_id = turning_route
    tracker = RouteTracker(elements, map_data)
    tracker.element = elements.index(turn_id) - 1
    point = _beside(_centreline(map_data, turn_id), 4.5)

    class Observer:
        pushed = []

        def push(self, ego, element, position):
            self.pushed.append((element, position))

    loop = drive._Loop(tracker, Observer(), [], [], [], [])
    drive._push(loop, Frame(1, 0.1, EgoState(*point, 0.0, 5.0), False, ""))
    assert loop.element == [-1]  # the drive log still says: off the route
    assert loop.observer.pushed == [tracker.nearest(*point)]
    assert loop.observer.pushed[0][0] == elements.index(turn_id)
