"""The part of a nuScenes map expansion around one scene, as momworld `MapData`.

Through the devkit's `NuScenesMap`: lanes and lane connectors with centrelines from
`discretize_lanes` (its arcline-path discretisation), widths from each lane polygon's area over
its centreline's length, boundaries at half that width on either side; connectivity gives a
connector's incoming and outgoing lanes; intersection road segments are the junctions. Pedestrian
crossings, stop lines and drivable-area polygons have no field in `MapData`: they go to
`polygons` (global x, y lists, 1 cm), kept in the scene's metadata. The expansion has no speed
limits: every lane gets `DEFAULT_SPEED_LIMIT` (50 km/h, the urban limit in Boston and Singapore).
"""

from __future__ import annotations

import numpy as np

from momworld.data.schema import Junction, Lane, LaneConnector, MapData, TurnDirection

__all__ = ["DEFAULT_SPEED_LIMIT", "MAP_MARGIN", "RESOLUTION", "index_map", "read_map_region"]

DEFAULT_SPEED_LIMIT = 50.0 / 3.6
MAP_MARGIN = 60.0  # metres of map kept around the ego's path
RESOLUTION = 0.5  # metres between centreline points (devkit discretisation)
_POLYGON_LAYERS = ("ped_crossing", "stop_line", "drivable_area")
_LAYERS = ("lane", "lane_connector", "road_segment", *_POLYGON_LAYERS)
_INDEX = "_momworld_bounds"


def _record_bounds(nusc_map, record: dict, node_xy: dict) -> list[float]:
    polygons = record.get("polygon_tokens") or [record["polygon_token"]]
    xy = np.array([node_xy[n] for p in polygons
                   for n in nusc_map.get("polygon", p)["exterior_node_tokens"]])
    return [*xy.min(axis=0), *xy.max(axis=0)]


def index_map(nusc_map) -> dict[str, tuple[list[str], np.ndarray]]:
    """Bounding boxes of every record of the layers read, once per map (kept on the map object,
    so workers forked after it share it): {layer: (tokens, (K, 4) x/y min, x/y max)}."""
    if not hasattr(nusc_map, _INDEX):
        node_xy = {n["token"]: (n["x"], n["y"]) for n in nusc_map.node}
        index = {}
        for layer in _LAYERS:
            records = getattr(nusc_map, layer)
            bounds = [_record_bounds(nusc_map, r, node_xy) for r in records]
            index[layer] = ([r["token"] for r in records],
                            np.asarray(bounds, np.float64).reshape(-1, 4))
        setattr(nusc_map, _INDEX, index)
    return getattr(nusc_map, _INDEX)


def _records_in_patch(nusc_map, patch: tuple, layers) -> dict[str, list[str]]:
    """Tokens of the records whose bounding box overlaps `patch` (x/y min, x/y max): the
    devkit's `get_records_in_patch` builds every record's polygon on each call."""
    index = index_map(nusc_map)
    out = {}
    for layer in layers:
        tokens, bounds = index[layer]
        hit = ((bounds[:, 0] <= patch[2]) & (bounds[:, 2] >= patch[0])
               & (bounds[:, 1] <= patch[3]) & (bounds[:, 3] >= patch[1]))
        out[layer] = [tokens[k] for k in np.flatnonzero(hit)]
    return out


def _dedupe(points: np.ndarray) -> np.ndarray:
    """Drop consecutive repeats (adjacent arcline paths share their joint)."""
    keep = np.ones(len(points), bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6
    return points[keep]


def _offset(line: np.ndarray, distance: float) -> np.ndarray:
    """(P, 2) polyline shifted `distance` to its left along the point normals."""
    tangent = np.gradient(line, axis=0)  # (P, 2)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return line + distance * normal


def _turn(centerline: np.ndarray) -> TurnDirection:
    start, end = np.diff(centerline[:2], axis=0)[0], np.diff(centerline[-2:], axis=0)[0]
    change = np.arctan2(start[0] * end[1] - start[1] * end[0], np.dot(start, end))
    if abs(change) > np.radians(150):
        return TurnDirection.UTURN
    if abs(change) < np.radians(30):
        return TurnDirection.STRAIGHT
    return TurnDirection.LEFT if change > 0 else TurnDirection.RIGHT


def _lane_parts(nusc_map, layer: str, token: str, poses: list
                ) -> tuple[np.ndarray, float] | None:
    centerline = _dedupe(np.asarray(poses, np.float64).reshape(-1, 3)[:, :2])
    if len(centerline) < 2:
        return None
    length = float(np.linalg.norm(np.diff(centerline, axis=0), axis=1).sum())
    polygon = nusc_map.extract_polygon(nusc_map.get(layer, token)["polygon_token"])
    width = float(np.clip(polygon.area / max(length, 1e-6), 2.0, 6.0)) if polygon.area else 3.5
    return centerline, width


def _lanes(nusc_map, patch: tuple) -> tuple[list[Lane], list[LaneConnector]]:
    records = _records_in_patch(nusc_map, patch, ["lane", "lane_connector"])
    connector_tokens = set(records["lane_connector"])
    tokens = list(records["lane"]) + list(records["lane_connector"])
    poses = nusc_map.discretize_lanes(tokens, RESOLUTION)
    lanes, connectors = [], []
    for token in tokens:
        layer = "lane_connector" if token in connector_tokens else "lane"
        parts = _lane_parts(nusc_map, layer, token, poses[token])
        if parts is None:
            continue
        centerline, width = parts
        args = dict(id=token, centerline=centerline, left_boundary=_offset(centerline, width / 2),
                    right_boundary=_offset(centerline, -width / 2), width=width,
                    speed_limit=DEFAULT_SPEED_LIMIT)
        if token not in connector_tokens:
            lanes.append(Lane(**args))
            continue
        link = nusc_map.connectivity.get(token, {"incoming": [], "outgoing": []})
        connectors.append(LaneConnector(**args, incoming=(link["incoming"] or [""])[0],
                                        outgoing=(link["outgoing"] or [""])[0],
                                        turn=_turn(centerline)))
    known = {lane.id for lane in lanes}
    for connector in connectors:  # a link to a lane outside the region is no link here
        connector.incoming = connector.incoming if connector.incoming in known else ""
        connector.outgoing = connector.outgoing if connector.outgoing in known else ""
    return lanes, connectors


def _polygon_coords(polygon) -> list[list[float]]:
    return np.round(np.asarray(polygon.exterior.coords)[:-1], 2).tolist()


def _polygons(nusc_map, patch: tuple) -> tuple[list[Junction], dict[str, list]]:
    records = _records_in_patch(nusc_map, patch, ["road_segment", *_POLYGON_LAYERS])
    junctions = []
    for token in records["road_segment"]:
        record = nusc_map.get("road_segment", token)
        if record.get("is_intersection"):
            coords = np.asarray(nusc_map.extract_polygon(record["polygon_token"]).exterior.coords)
            junctions.append(Junction(token, coords[:-1]))
    polygons: dict[str, list] = {}
    for layer in _POLYGON_LAYERS:
        out = []
        for token in records[layer]:
            record = nusc_map.get(layer, token)
            for polygon_token in record.get("polygon_tokens", [record.get("polygon_token")]):
                out.append({"token": token,
                            "xy": _polygon_coords(nusc_map.extract_polygon(polygon_token))})
        polygons[layer] = out
    return junctions, polygons


def read_map_region(nusc_map, xy: np.ndarray, margin: float = MAP_MARGIN
                    ) -> tuple[MapData, dict[str, list]]:
    """The map around the ego path `xy` (T, 2): (MapData, polygons by layer)."""
    low, high = xy.min(axis=0) - margin, xy.max(axis=0) + margin
    patch = (float(low[0]), float(low[1]), float(high[0]), float(high[1]))  # x/y min, max
    lanes, connectors = _lanes(nusc_map, patch)
    junctions, polygons = _polygons(nusc_map, patch)
    return MapData(lanes, connectors, junctions, name=nusc_map.map_name), polygons
