"""The planned route as the planner may see it: stages of lanes and connectors.

`Scene.route` lists the lanes and connectors of the navigation route (from the destination,
never from where the ego happened to drive) in driving order, stage by stage: the lanes of one
road edge (any of them may be driven: a lane change stays on the route), then the connectors
from that edge into the next, then the next edge's lanes, and so on. Elements of one stage
start at the same along-route distance. A route of single elements (one lane or connector per
stage, plus lane changes) is the special case where every stage but a lane change has one
element.

Glossary: R route elements.
"""

from __future__ import annotations

import numpy as np

from momworld.data.schema import MapData

__all__ = ["LANE_CHANGE_LEAD", "LANE_CHANGE_LENGTH", "element_starts", "locate_on_route",
           "route_path", "route_polyline", "route_stages"]

LANE_CHANGE_LEAD = 10.0  # m from where a lane is entered (or the ego is) to a lane change
LANE_CHANGE_LENGTH = 20.0  # m over which a lane change moves to the next lane


def _elements(map_data: MapData) -> dict:
    return {x.id: x for x in map_data.lanes} | {c.id: c for c in map_data.connectors}


def _edge_of(lane_id: str, elements: dict) -> str:
    lane = elements.get(lane_id)
    return lane.edge_id if lane is not None and lane.edge_id else lane_id


def _stage_key(element_id: str, elements: dict, connectors: dict) -> tuple:
    """Lanes share a stage by road edge; connectors by (incoming edge, outgoing edge)."""
    if element_id in connectors:
        c = connectors[element_id]
        return ("connector", _edge_of(c.incoming, elements), _edge_of(c.outgoing, elements))
    return ("lane", _edge_of(element_id, elements))


def route_stages(route: list[str], map_data: MapData) -> np.ndarray:
    """(R,) int64 stage index of each element: a new stage starts where the stage key (the
    lane's edge, or the connector's pair of edges) differs from the element before it."""
    elements = _elements(map_data)
    connectors = {c.id: c for c in map_data.connectors}
    keys = [_stage_key(r, elements, connectors) for r in route]
    new = np.array([j == 0 or keys[j] != keys[j - 1] for j in range(len(route))], bool)
    return np.cumsum(new).astype(np.int64) - 1


def _polyline_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def element_starts(route: list[str], map_data: MapData) -> np.ndarray:
    """(R,) along-route distance at the start of each element. Elements of one stage start
    together; a stage is as long as the mean centreline length of its elements."""
    if not route:
        return np.zeros(0)
    elements = _elements(map_data)
    stage = route_stages(route, map_data)
    length = np.array([_polyline_length(elements[r].centerline) for r in route])
    stage_length = np.bincount(stage, length) / np.bincount(stage)  # (S,)
    stage_start = np.concatenate([[0.0], np.cumsum(stage_length)[:-1]])
    return stage_start[stage]


def route_path(route: list[str], map_data: MapData) -> list[str]:
    """One drivable chain through the route's stages (for a route centreline): the first lane
    of the first stage, then at each junction the connector leaving the current lane (else
    the stage's first connector, reached by a lane change onto its incoming lane), then the
    lane that connector leads to."""
    if not route:
        return []
    connectors = {c.id: c for c in map_data.connectors}
    stage = route_stages(route, map_data)
    groups = [[r for r, s in zip(route, stage) if s == k] for k in range(int(stage[-1]) + 1)]
    in_route = set(route)
    path: list[str] = []
    for group in groups:
        last = path[-1] if path else None
        if group[0] in connectors:
            own = [c for c in group if connectors[c].incoming == last]
            pick = (own or group)[0]
            incoming = connectors[pick].incoming
            if last is not None and incoming != last and incoming in in_route:
                path.append(incoming)  # a lane change before the junction
            path.append(pick)
        else:
            want = connectors[last].outgoing if last in connectors else None
            path.append(want if want in group else group[0])
    return path


def _arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _project(points: np.ndarray, xy: np.ndarray) -> float:
    """Arc length along the polyline `points` (P, 2) of the point nearest to `xy`."""
    a, b = points[:-1], points[1:]
    d = b - a
    u = np.clip(((xy - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    k = int(np.argmin(np.hypot(*(a + u[:, None] * d - xy).T)))
    return float(_arc(points)[k] + u[k] * np.linalg.norm(d[k]))


def _point_at(points: np.ndarray, s: float) -> np.ndarray:
    arc = _arc(points)
    return np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])])


def _up_to(points: np.ndarray, s: float) -> np.ndarray:
    arc = _arc(points)
    return np.concatenate([points[arc < s], _point_at(points, s)[None]])


def _from(points: np.ndarray, s: float) -> np.ndarray:
    arc = _arc(points)
    return np.concatenate([_point_at(points, s)[None], points[arc > s]])


def route_polyline(chain: list[str], map_data: MapData, start: np.ndarray | None = None
                   ) -> np.ndarray:
    """(P, 2) centreline of a chain of route elements (`route_path`), global frame. A lane
    followed by another lane (a lane change onto a parallel lane of the same edge) is not
    joined end to start, which would jump back by the edge's length: the line leaves the first
    lane `LANE_CHANGE_LEAD` m after where it was entered (or after `start`, a point on the
    chain's first element such as the ego's position) and meets the next lane
    `LANE_CHANGE_LENGTH` m further on, both clipped to the lanes' ends."""
    elements = _elements(map_data)
    connectors = {c.id for c in map_data.connectors}
    parts: list[np.ndarray] = []
    for k, r in enumerate(chain):
        points = np.asarray(elements[r].centerline, np.float64)
        if k and r not in connectors and chain[k - 1] not in connectors and len(points) > 1:
            prev = parts[-1]
            begin = _project(prev, start) if k == 1 and start is not None else 0.0
            length = float(_arc(prev)[-1])
            s0 = min(begin + LANE_CHANGE_LEAD, max(length - LANE_CHANGE_LENGTH, begin))
            s1 = min(_project(points, _point_at(prev, s0)) + LANE_CHANGE_LENGTH,
                     float(_arc(points)[-1]))
            parts[-1] = _up_to(prev, s0)
            points = _from(points, s1)
        parts.append(points)
    if not parts:
        return np.zeros((0, 2))
    return np.concatenate(parts, 0)


def locate_on_route(route: list[str], map_data: MapData, xy: np.ndarray,
                    margin: float = 0.5) -> tuple[int, float]:
    """The route element a point (2,) (global frame) is on and its metres from that
    element's start: the element whose centreline is nearest, if within half its width plus
    `margin`; (-1, 0.0) when the point is on no route element."""
    if not route:
        return -1, 0.0
    elements = _elements(map_data)
    lines = [elements[r].centerline for r in route]
    counts = np.array([len(x) - 1 for x in lines])  # segments per element
    pts = np.concatenate(lines)
    last = np.cumsum([len(x) for x in lines]) - 1
    a = np.delete(pts, last, axis=0)  # (G, 2) segment starts
    b = np.delete(np.roll(pts, -1, axis=0), last, axis=0)  # (G, 2) segment ends
    d = b - a
    u = np.clip(((xy - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    dist = np.hypot(*(a + u[:, None] * d - xy).T)  # (G,)
    owner = np.repeat(np.arange(len(route)), counts)
    seg_len = np.hypot(*d.T)
    before = np.cumsum(seg_len) - seg_len  # (G,) arc at each segment start, all elements
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    arc = before - before[first][owner] + u * seg_len
    best = int(np.argmin(dist))
    element = int(owner[best])
    if dist[best] > 0.5 * elements[route[element]].width + margin:
        return -1, 0.0
    return element, float(arc[best])
