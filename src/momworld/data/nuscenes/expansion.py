"""A momworld `MapData` written as a nuScenes map-expansion JSON (version 1.3 layers).

Each lane and connector becomes a `lane` / `lane_connector` record with the polygon between its
boundaries and an arcline path per centreline segment (straight "LSL" paths whose two arcs
have zero length, so the devkit's discretisation gives the segment back exactly); connectors
give the connectivity; junctions become intersection road segments; the drivable area is the
union of all those polygons. Map tokens are the momworld ids.
"""

from __future__ import annotations

import numpy as np

from momworld.data.schema import LaneConnector, MapData

__all__ = ["STRAIGHT_RADIUS", "expansion_json"]

STRAIGHT_RADIUS = 1e4  # arc radius of the zero-length arcs of a straight arcline path
_EMPTY_LAYERS = ("road_block", "walkway", "carpark_area", "road_divider", "lane_divider",
                 "traffic_light", "ped_crossing", "stop_line")


class _Layers:
    def __init__(self) -> None:
        self.node: list[dict] = []
        self.polygon: list[dict] = []

    def add_polygon(self, token: str, ring: np.ndarray) -> str:
        nodes = []
        for k, (x, y) in enumerate(np.asarray(ring, np.float64)):
            nodes.append(f"{token}#n{k}")
            self.node.append({"token": nodes[-1], "x": float(x), "y": float(y)})
        self.polygon.append({"token": f"{token}#p", "exterior_node_tokens": nodes, "holes": []})
        return f"{token}#p"


def _arclines(centerline: np.ndarray) -> list[dict]:
    paths = []
    for start, end in zip(centerline[:-1], centerline[1:]):
        length = float(np.linalg.norm(end - start))
        if length < 1e-6:
            continue
        yaw = float(np.arctan2(*(end - start)[::-1]))
        paths.append({"start_pose": [float(start[0]), float(start[1]), yaw],
                      "end_pose": [float(end[0]), float(end[1]), yaw], "shape": "LSL",
                      "radius": STRAIGHT_RADIUS, "segment_length": [0.0, length, 0.0]})
    return paths


def _connectivity(map_data: MapData) -> dict[str, dict[str, list[str]]]:
    links = {w.id: {"incoming": [], "outgoing": []} for w in map_data.lanes + map_data.connectors}
    for c in map_data.connectors:
        if c.incoming in links:
            links[c.incoming]["outgoing"].append(c.id)
            links[c.id]["incoming"].append(c.incoming)
        if c.outgoing in links:
            links[c.outgoing]["incoming"].append(c.id)
            links[c.id]["outgoing"].append(c.outgoing)
    return links


def expansion_json(map_data: MapData) -> dict:
    """The map-expansion dict of `map_data` (json.dump it to maps/expansion/<location>.json)."""
    layers = _Layers()
    out: dict = {"version": "1.3", "lane": [], "lane_connector": [], "road_segment": [],
                 "arcline_path_3": {}, "line": [], **{name: [] for name in _EMPTY_LAYERS}}
    drivable = []
    for way in map_data.lanes + map_data.connectors:
        ring = np.concatenate([way.left_boundary, way.right_boundary[::-1]])
        polygon = layers.add_polygon(way.id, ring)
        drivable.append(polygon)
        record = {"token": way.id, "polygon_token": polygon}
        if isinstance(way, LaneConnector):
            out["lane_connector"].append(record)
        else:
            out["lane"].append({**record, "lane_type": "CAR", "from_edge_line_token": None,
                                "to_edge_line_token": None, "left_lane_divider_segments": [],
                                "right_lane_divider_segments": []})
        out["arcline_path_3"][way.id] = _arclines(way.centerline)
    for junction in map_data.junctions:
        polygon = layers.add_polygon(f"junction-{junction.id}", junction.polygon)
        drivable.append(polygon)
        out["road_segment"].append({"token": f"junction-{junction.id}", "polygon_token": polygon,
                                    "is_intersection": True, "drivable_area_token": "drivable"})
    out["drivable_area"] = [{"token": "drivable", "polygon_tokens": drivable}]
    out["connectivity"] = _connectivity(map_data)
    out["node"], out["polygon"] = layers.node, layers.polygon
    xy = np.array([[n["x"], n["y"]] for n in layers.node]) if layers.node else np.zeros((1, 2))
    out["canvas_edge"] = [float(xy[:, 0].max() + 100.0), float(xy[:, 1].max() + 100.0)]
    return out
