"""The ego's planned route (lanes and connectors of its navigation edges) and its per-step
navigation command.

The route (`planned_route_elements`) comes from the planned edge sequence alone, stage by stage
(`momworld.data.route`): every car lane of each route edge, then every connector from it into
the next route edge. It never looks at where the ego drives later, so "on route" never marks
the lane the ego will change into.

Command rule (route command, `route_commands`): at each step, look along the route from the
ego's position; the nearest connector ahead (or the one it is in) whose turn is LEFT, RIGHT or
UTURN and whose start lies within `lookahead` metres gives LEFT (LEFT, UTURN) or RIGHT; no turn
within `lookahead` gives STRAIGHT; a step off the route gives UNKNOWN. "Ahead" means a later
stage of the route (or the element the ego is on); only the current step is read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momworld.data.route import element_starts, route_stages
from momworld.data.schema import Command, MapData, TurnDirection

__all__ = ["DEFAULT_LOOKAHEAD", "RouteCommandTable", "dedupe_consecutive", "element_starts",
           "planned_route_elements", "route_commands"]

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


@dataclass(frozen=True)
class RouteCommandTable:
    """What the command rule needs of a route, computed once per route: turn (R,) int64 of
    each element (-1: a lane), starts (R,) along-route metres of its start, stage (R,)."""

    turn: np.ndarray
    starts: np.ndarray
    stage: np.ndarray

    @classmethod
    def of(cls, route: list[str], map_data: MapData) -> RouteCommandTable:
        conns = map_data.connector_index
        turn = np.array([int(map_data.connectors[conns[r]].turn) if r in conns else -1
                         for r in route], np.int64)  # (R,)
        return cls(turn, element_starts(route, map_data), route_stages(route, map_data))

    def commands(self, step_element: np.ndarray, step_position: np.ndarray,
                 lookahead: float = DEFAULT_LOOKAHEAD) -> np.ndarray:
        """(T,) int64 `Command` of each step (see `route_commands`)."""
        turn, starts, stage = self.turn, self.starts, self.stage
        s = starts[np.maximum(step_element, 0)] + step_position  # (T,)
        turning = np.isin(turn, [int(TurnDirection.LEFT), int(TurnDirection.RIGHT),
                                 int(TurnDirection.UTURN)])
        cur = np.maximum(step_element, 0)
        ahead = ((stage[None, :] > stage[cur][:, None])
                 | (np.arange(len(turn))[None, :] == cur[:, None]))  # (T, R)
        near = starts[None, :] - s[:, None] <= lookahead  # (T, R)
        candidate = ahead & near & turning[None, :]
        first = np.where(candidate.any(axis=1), candidate.argmax(axis=1), -1)  # (T,)
        out = np.full(len(step_element), int(Command.STRAIGHT), np.int64)
        chosen = turn[np.maximum(first, 0)]
        out[(first >= 0) & (chosen == int(TurnDirection.RIGHT))] = int(Command.RIGHT)
        out[(first >= 0) & (chosen != int(TurnDirection.RIGHT))] = int(Command.LEFT)
        out[step_element < 0] = int(Command.UNKNOWN)
        return out


def route_commands(route: list[str], step_element: np.ndarray, step_position: np.ndarray,
                   map_data: MapData, lookahead: float = DEFAULT_LOOKAHEAD) -> np.ndarray:
    """(T,) int64 `Command` of each step.

    step_element: (T,) index into `route` of the element the ego is on (-1: off the route).
    step_position: (T,) metres from that element's start. A caller that asks again and again
    for one route (the closed loop, every planning call) keeps its `RouteCommandTable`.
    """
    return RouteCommandTable.of(route, map_data).commands(step_element, step_position,
                                                          lookahead)


def _edge_lanes(edge_id: str, sumo_map, lanes: dict) -> list[str]:
    """Car lanes of an edge that the map holds (`lanes`: its lane index), rightmost first."""
    try:
        edge = sumo_map.net.getEdge(edge_id)
    except KeyError:
        raise ValueError(f"route edge {edge_id!r} is not in network {sumo_map.map.name}") \
            from None
    return [ln.getID() for ln in edge.getLanes() if ln.getID() in lanes]


def planned_route_elements(planned_edges: list[str], sumo_map,
                           start_lane: str | None = None) -> list[str]:
    """The route of a planned edge sequence (start edge .. destination edge), stage by stage:
    each edge's car lanes, then the connectors from its lanes into the next edge's lanes
    (`momworld.data.route`). start_lane (a lane of the first edge, e.g. where the ego
    starts) goes first in its stage, so `route_path` starts on it. Raises ValueError for an
    edge the network does not have."""
    seg, known = sumo_map.segment_to_element, sumo_map.map.connector_index
    map_lanes = sumo_map.map.lane_index
    out: list[str] = []
    edges = [e for e in planned_edges if e]
    for k, edge_id in enumerate(edges):
        lanes = _edge_lanes(edge_id, sumo_map, map_lanes)
        if k == 0 and start_lane in lanes:
            lanes = [start_lane] + [ln for ln in lanes if ln != start_lane]
        out += lanes
        if k + 1 == len(edges):
            break
        nxt = edges[k + 1]
        for lane_id in lanes:
            for conn in sumo_map.net.getLane(lane_id).getOutgoing():
                element = seg.get(conn.getViaLaneID(), "")
                if conn.getTo().getID() == nxt and element in known and element not in out:
                    out.append(element)
    return out
