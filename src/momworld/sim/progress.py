"""Where the ego is on its planned route: the route element it is on and the metres it has made.

The planned route is `planned_route_elements` of the route's edges (the dataset's own route
builder: every car lane of each edge, then the connectors into the next edge, stage by stage).
At each step the ego's box centre is located in the polygon of a route element, preferring the
earliest element of the ego's current stage or a later one (stages never go back); its
along-route distance is that element's start (`element_starts`) plus the centre's projection on
the element's centreline. Progress is the largest along-route distance reached, from the
route's start position; it never decreases.

A centre on no route element (cutting a junction corner, turning from a lane whose connectors
do not lead the route's way) still has a nearest route element (`nearest`): the one whose
centreline is nearest among the current stage and its neighbours. The loop commands the
planner from there, as a navigator does from the nearest point of its route; the drive log
keeps the step as off the route.
"""

from __future__ import annotations

import numpy as np
import shapely

from momworld.data.route import element_starts, route_stages
from momworld.data.sumo.routing import planned_route_elements

__all__ = ["RouteTracker", "route_elements"]


def route_elements(route, sumo_map) -> list[str]:
    """The planned route (lanes and connectors) of a `Route` on its network."""
    start_lane = f"{route.start_edge}_{route.start_lane}"
    return planned_route_elements(list(route.edges), sumo_map, start_lane)


def _polygon(lane) -> shapely.Polygon:
    ring = np.concatenate([lane.left_boundary, lane.right_boundary[::-1]], 0)
    poly = shapely.Polygon(ring)
    return poly if poly.is_valid else shapely.make_valid(poly).buffer(0)


class RouteTracker:
    """Route element and progress of the ego, step by step (see the module docstring).

    elements: R route element ids; start_pos: metres along the first element where the drive
    starts. `length` is the route's metres from the start to the end of the destination.
    """

    def __init__(self, elements: list[str], map_data, start_pos: float = 0.0) -> None:
        if not elements:
            raise ValueError("empty route: no lane of the route's edges is a car lane")
        lanes = {x.id: x for x in map_data.lanes} | {c.id: c for c in map_data.connectors}
        self.elements = list(elements)
        self.starts = element_starts(self.elements, map_data)  # (R,)
        self.stages = route_stages(self.elements, map_data)  # (R,)
        self.lines = [shapely.LineString(lanes[r].centerline) for r in self.elements]
        self.polygons = [_polygon(lanes[r]) for r in self.elements]
        for p in self.polygons:
            shapely.prepare(p)
        self.polygon_array = np.empty(len(self.polygons), object)  # (R,): one query for all
        self.polygon_array[:] = self.polygons
        self.line_array = np.empty(len(self.lines), object)  # (R,)
        self.line_array[:] = self.lines
        last = self.stages == self.stages[-1]
        end = float(np.mean([self.starts[j] + self.lines[j].length for j in np.flatnonzero(last)]))
        self.start_pos = float(start_pos)
        self.length = max(end - self.start_pos, 1e-3)
        self.line_union = shapely.union_all(self.lines)
        shapely.prepare(self.line_union)
        self.reset()

    def reset(self) -> None:
        self.element, self.progress = 0, 0.0

    def locate(self, x: float, y: float) -> tuple[int, float]:
        """(element index or -1, along-route metres of the point from the route's start)."""
        stage_now = self.stages[max(self.element, 0)]
        # stages never decrease along the route: the candidates are one slice of it
        first = int(np.searchsorted(self.stages, stage_now - 1, side="left"))
        inside = shapely.intersects_xy(self.polygon_array[first:], x, y)  # (R - first,)
        hits = [first + int(k) for k in np.flatnonzero(inside)]
        if not hits:
            return -1, self.progress
        ahead = [j for j in hits if self.stages[j] >= stage_now]
        j = min(ahead or hits, key=lambda k: (self.stages[k], k))
        s = self.starts[j] + self.lines[j].project(shapely.Point(x, y)) - self.start_pos
        return j, float(s)

    def update(self, x: float, y: float) -> tuple[int, float]:
        """Locate the ego's centre; returns (element index or -1, progress in metres)."""
        j, s = self.locate(x, y)
        if j >= 0:
            self.element = j
            self.progress = float(np.clip(max(self.progress, s), 0.0, self.length))
        return j, self.progress

    def nearest(self, x: float, y: float) -> tuple[int, float]:
        """(index of the route element whose centreline is nearest to the point, among the
        stages from one before the current to two after it; metres from that element's start
        to the point's projection on it). Ties go to the earlier element."""
        stage_now = self.stages[max(self.element, 0)]
        lo = int(np.searchsorted(self.stages, stage_now - 1, side="left"))
        hi = int(np.searchsorted(self.stages, stage_now + 2, side="right"))
        point = shapely.Point(x, y)
        j = lo + int(np.argmin(shapely.distance(self.line_array[lo:hi], point)))
        return j, float(self.lines[j].project(point))

    def distance(self, x: float, y: float) -> float:
        """Metres from the point to the nearest route centreline."""
        return float(shapely.distance(self.line_union, shapely.Point(x, y)))

    def position_on_element(self, j: int, x: float, y: float) -> float:
        """Metres from the start of element j to the point's projection on it (0 for -1)."""
        return 0.0 if j < 0 else float(self.lines[j].project(shapely.Point(x, y)))
