"""A SUMO `.net.xml` read with sumolib into `MapData`, plus the look-ups the logger needs.

- Normal lanes that admit passenger cars become `Lane`s (sidewalks, bike lanes and other lanes a
  car may not use stay out: the drivable area is for cars).
- Each connection between two car lanes becomes one `LaneConnector`, id = its first internal
  lane; a connection that runs through several internal lanes (an internal junction) is merged
  into one connector whose centreline is the concatenated internal shapes. `segment_to_element`
  maps every internal lane id to its connector id.
- Junction outlines: every non-internal node with a polygon.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.schema import Junction, Lane, LaneConnector, MapData, SchemaError
from momworld.data.sumo.conversions import turn_from_direction
from momworld.data.sumo.networks import NetworkError

__all__ = ["SumoMap", "offset_polyline", "read_map"]


@dataclass
class SumoMap:
    """map: the scene map. segment_to_element: SUMO lane id (normal or internal) -> lane or
    connector id of `map`. connector_tls, connector_link: (C,) signal id ('' if none) and link
    index (-1 if none) of each connector. edges: ids of car-usable normal edges. net: the
    sumolib network. segment_offset: internal lane id -> metres of its connector before it."""

    map: MapData
    segment_to_element: dict[str, str]
    connector_tls: list[str]
    connector_link: np.ndarray
    edges: list[str]
    net: object
    segment_offset: dict[str, float]


def offset_polyline(points: np.ndarray, offset: float) -> np.ndarray:
    """Shift a (P, 2) polyline sideways by `offset` (positive = left of travel), along the
    mean normal of the adjacent segments at each vertex."""
    pts = np.asarray(points, dtype=np.float64)
    seg = np.diff(pts, axis=0)  # (P-1, 2)
    seg /= np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
    tangent = np.zeros_like(pts)
    tangent[:-1] += seg
    tangent[1:] += seg
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)  # left normal, (P, 2)
    return pts + offset * normal


def _clean(shape) -> np.ndarray:
    """(P, 2) polyline without repeated points; at least 2 points."""
    pts = np.asarray([p[:2] for p in shape], dtype=np.float64)
    if len(pts) >= 2:
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
        pts = pts[keep]
    if len(pts) == 1:
        pts = np.vstack([pts, pts + [1e-3, 0.0]])
    return pts


def _lane_geometry(points: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    return offset_polyline(points, width / 2.0), offset_polyline(points, -width / 2.0)


def _drivable(lane) -> bool:
    return lane.allows("passenger")


def _connector(conn, net) -> tuple[LaneConnector, list[str]] | None:
    """The connector of a car connection with internal lanes, and its internal lane ids."""
    segments, via = [], conn.getViaLaneID()
    while via and via not in segments:
        segments.append(via)
        nxt = [c for c in net.getLane(via).getOutgoing()]
        via = nxt[0].getViaLaneID() if nxt else ""
    if not segments:
        return None
    lanes = [net.getLane(s) for s in segments]
    pts = _clean([p for ln in lanes for p in ln.getShape()])
    width = float(lanes[0].getWidth())
    left, right = _lane_geometry(pts, width)
    incoming, outgoing = conn.getFromLane(), conn.getToLane()
    connector = LaneConnector(
        segments[0], pts, left, right, width, float(max(lanes[0].getSpeed(), 0.1)),
        lanes[0].getEdge().getID(), incoming=incoming.getID(), outgoing=outgoing.getID(),
        turn=turn_from_direction(conn.getDirection()),
        junction_id=incoming.getEdge().getToNode().getID())
    return connector, segments


def read_map(path: str | Path, name: str = "") -> SumoMap:
    """Read `path` into a `SumoMap`; raises `NetworkError` naming the file if unreadable."""
    import sumolib

    path = Path(path)
    if not path.is_file():
        raise NetworkError(f"{path}: no such network file")
    try:
        net = sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)
    except Exception as exc:  # sumolib raises SAX and attribute errors alike
        raise NetworkError(f"{path}: not a readable SUMO network ({type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else 'parse error'})") from exc
    lanes, connectors, tls, link, seg_map, edges = [], [], [], [], {}, []
    seg_offset: dict[str, float] = {}
    try:
        for edge in net.getEdges(withInternal=False):
            car_lanes = [ln for ln in edge.getLanes() if _drivable(ln)]
            if car_lanes:
                edges.append(edge.getID())
            for ln in car_lanes:
                pts = _clean(ln.getShape())
                left, right = _lane_geometry(pts, float(ln.getWidth()))
                lanes.append(Lane(ln.getID(), pts, left, right, float(ln.getWidth()),
                                  float(max(ln.getSpeed(), 0.1)), edge.getID()))
                seg_map[ln.getID()] = ln.getID()
                for conn in ln.getOutgoing():
                    if not _drivable(conn.getToLane()):
                        continue
                    made = _connector(conn, net)
                    if made is None or made[0].id in seg_map:
                        continue
                    connectors.append(made[0])
                    tls.append(conn.getTLSID() or "")
                    link.append(int(conn.getTLLinkIndex()) if conn.getTLSID() else -1)
                    offset = 0.0
                    for s in made[1]:
                        seg_map.setdefault(s, made[0].id)
                        seg_offset.setdefault(s, offset)
                        offset += float(net.getLane(s).getLength())
        junctions = [Junction(n.getID(), _clean(n.getShape())) for n in net.getNodes()
                     if n.getType() != "internal" and len(n.getShape()) >= 3]
        map_data = MapData(lanes, connectors, junctions, name or path.name)
    except SchemaError as exc:
        raise NetworkError(f"{path}: unusable network geometry ({exc})") from exc
    return SumoMap(map_data, seg_map, tls, np.asarray(link, np.int64), edges, net, seg_offset)
