"""PDM-Closed's centreline: the route followed from the lane the ego is on.

The route centreline of `PDMScene.route_line` (used for progress) runs through one lane per
route stage, the first of each edge unless a connector leads elsewhere (`route_path`). On a
multi-lane road the ego is often in another of the edge's lanes, and proposals along that line
start beside the ego: their first waypoints jumped sideways by a lane width. Like NAVSIM's
PDM-Closed, which starts its centreline at the ego's current lane (`_get_starting_lane`), the
path here begins with the route element the ego is on and chains the route onwards from it:
the connector leaving that lane (else a lane change onto the next connector's incoming lane,
drawn across from the ego's lane, `route_polyline`), the lane it leads to, and so on.
"""

from __future__ import annotations

import numpy as np
import shapely

from momworld.data.geometry import to_local
from momworld.data.route import locate_on_route, route_path, route_polyline, route_stages
from momworld.data.schema import EgoIndex, Scene

__all__ = ["ego_lane_chain", "ego_lane_line"]


def ego_lane_chain(scene: Scene, t: int) -> list[str]:
    """Route element ids from the one the ego is on at step `t` to the route's end; [] when
    the ego is on no route element."""
    route, m = scene.route, scene.map
    here, _ = locate_on_route(route, m, scene.ego.states[t, [EgoIndex.X, EgoIndex.Y]])
    if here < 0:
        return []
    stage = route_stages(route, m)
    beside = [r for r, s in zip(route, stage) if s == stage[here] and r != route[here]]
    tail = [route[here], *beside] + [r for r, s in zip(route, stage) if s > stage[here]]
    return route_path(tail, m)  # the ego's element first; a lane change to `beside` if needed


def ego_lane_line(scene: Scene, t: int, origin: np.ndarray) -> shapely.LineString | None:
    """The centreline (in the frame of `origin`) of `ego_lane_chain`, or None when the ego is
    on no route element."""
    chain = ego_lane_chain(scene, t)
    if not chain:
        return None
    line = route_polyline(chain, scene.map, scene.ego.states[t, [EgoIndex.X, EgoIndex.Y]])
    keep = np.r_[True, np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-6]
    if keep.sum() < 2:
        return None
    return shapely.LineString(to_local(line[keep], origin))
