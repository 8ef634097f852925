"""The ego's route (lanes and connectors it drives) and its per-step navigation command.

Command rule (route command, `route_commands`): at each step, look along the route from the
ego's position; the nearest connector ahead (or the one it is in) whose turn is LEFT, RIGHT or
UTURN and whose start lies within `lookahead` metres gives LEFT (LEFT, UTURN) or RIGHT; no turn
within `lookahead` gives STRAIGHT; a step off the route gives UNKNOWN. Distances along the route
count an edge once when the ego changes lanes on it.
"""

from __future__ import annotations

import numpy as np

from momworld.data.schema import Command, MapData, TurnDirection

__all__ = ["DEFAULT_LOOKAHEAD", "dedupe_consecutive", "element_starts", "extend_route",
           "route_commands"]

DEFAULT_LOOKAHEAD = 40.0


def dedupe_consecutive(items: list[str]) -> tuple[list[str], np.ndarray]:
    """Drop consecutive repeats and empties. Returns (unique items, (len(items),) index of each
    input in the output; -1 for an empty input)."""
    out: list[str] = []
    index = np.full(len(items), -1, np.int64)
    for k, item in enumerate(items):
        if not item:
            continue
        if not out or out[-1] != item:
            out.append(item)
        index[k] = len(out) - 1
    return out, index


def _polyline_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def element_starts(route: list[str], map_data: MapData) -> np.ndarray:
    """(R,) along-route distance at the start of each route element; an element on the same
    edge as the one before it (a lane change) starts where that one started."""
    lanes = {x.id: x for x in map_data.lanes} | {c.id: c for c in map_data.connectors}
    starts = np.zeros(len(route))
    for j in range(1, len(route)):
        prev, cur = lanes[route[j - 1]], lanes[route[j]]
        same_edge = prev.edge_id == cur.edge_id and prev.edge_id != ""
        starts[j] = starts[j - 1] + (0.0 if same_edge else _polyline_length(prev.centerline))
    return starts


def route_commands(route: list[str], step_element: np.ndarray, step_position: np.ndarray,
                   map_data: MapData, lookahead: float = DEFAULT_LOOKAHEAD) -> np.ndarray:
    """(T,) int64 `Command` of each step.

    step_element: (T,) index into `route` of the element the ego is on (-1: off the route).
    step_position: (T,) metres from that element's start.
    """
    conns = map_data.connector_index
    turn = np.array([int(map_data.connectors[conns[r]].turn) if r in conns else -1
                     for r in route], np.int64)  # (R,)
    starts = element_starts(route, map_data)  # (R,)
    s = starts[np.maximum(step_element, 0)] + step_position  # (T,)
    turning = np.isin(turn, [int(TurnDirection.LEFT), int(TurnDirection.RIGHT),
                             int(TurnDirection.UTURN)])
    ahead = np.arange(len(route))[None, :] >= step_element[:, None]  # (T, R)
    near = starts[None, :] - s[:, None] <= lookahead  # (T, R)
    candidate = ahead & near & turning[None, :]
    first = np.where(candidate.any(axis=1), candidate.argmax(axis=1), -1)  # (T,)
    out = np.full(len(step_element), int(Command.STRAIGHT), np.int64)
    chosen = turn[np.maximum(first, 0)]
    out[(first >= 0) & (chosen == int(TurnDirection.RIGHT))] = int(Command.RIGHT)
    out[(first >= 0) & (chosen != int(TurnDirection.RIGHT))] = int(Command.LEFT)
    out[step_element < 0] = int(Command.UNKNOWN)
    return out


def extend_route(route: list[str], planned_edges: list[str], sumo_map, max_extra: int = 12
                 ) -> list[str]:
    """Append the lanes and connectors of the ego's remaining planned edges (after the log
    ended), following the network's connections from the last driven lane."""
    if not route or not planned_edges:
        return list(route)
    net, seg = sumo_map.net, sumo_map.segment_to_element
    known = sumo_map.map.connector_index
    out = list(route)
    last = out[-1]
    lane_id = sumo_map.map.connectors[known[last]].outgoing if last in known else last
    if last in known:
        out.append(lane_id)
    for edge_id in planned_edges[:max_extra]:
        lane = net.getLane(lane_id)
        if lane.getEdge().getID() == edge_id:
            continue
        options = [c for ln in lane.getEdge().getLanes() for c in ln.getOutgoing()
                   if c.getTo().getID() == edge_id and c.getViaLaneID() in seg]
        own = [c for c in options if c.getFromLane().getID() == lane_id]
        if not options:
            break
        conn = (own or options)[0]
        if conn.getFromLane().getID() != lane_id:
            out.append(conn.getFromLane().getID())
        out += [seg[conn.getViaLaneID()], conn.getToLane().getID()]
        lane_id = conn.getToLane().getID()
    return [r for r in out if r in known or r in sumo_map.map.lane_index]
