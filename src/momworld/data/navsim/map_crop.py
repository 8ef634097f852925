"""A nuPlan city map cut to the region around a scene's ego path, as momworld `MapData`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from momworld.data.navsim.gpkg_read import NuplanMap, Way
from momworld.data.schema import Junction, Lane, LaneConnector, MapData

__all__ = ["MAP_MARGIN", "MapIndex", "crop_map"]

MAP_MARGIN = 60.0  # metres around the ego path
INDEX_SPACING = 2.0  # metres between the indexed points of a centreline


def densified(line: np.ndarray, spacing: float = INDEX_SPACING) -> np.ndarray:
    """(P', 2) the polyline with extra points so that none is more than `spacing` apart."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(seg)])
    count = max(int(np.ceil(dist[-1] / spacing)) + 1, len(line))
    s = np.union1d(dist, np.linspace(0.0, dist[-1], count))
    return np.stack([np.interp(s, dist, line[:, 0]), np.interp(s, dist, line[:, 1])], 1)


@dataclass
class MapIndex:
    """A city map with a KD-tree over its centrelines' points, at most 2 m apart (built once
    per map)."""

    source: NuplanMap
    ways: list[Way]
    owner: np.ndarray  # (N,) way index of each point
    tree: cKDTree
    bounds: dict[str, np.ndarray]  # layer -> (K, 4) min x, min y, max x, max y

    @classmethod
    def build(cls, source: NuplanMap) -> MapIndex:
        ways = source.lanes + source.connectors
        lines = [densified(w.centerline) for w in ways]
        points = np.concatenate(lines) if ways else np.zeros((0, 2))
        owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(lines)]) \
            if ways else np.zeros(0, np.int64)
        bounds = {name: np.array([[*p.min(0), *p.max(0)] for _, p in items]).reshape(-1, 4)
                  for name, items in source.polygons.items()}
        return cls(source, ways, owner, cKDTree(points), bounds)

    @property
    def lane_count(self) -> int:
        return len(self.source.lanes)


def _lane(way: Way) -> Lane:
    return Lane(way.id, way.centerline, way.left, way.right, way.width, way.speed_limit,
                edge_id=way.group)


def _connector(way: Way) -> LaneConnector:
    return LaneConnector(way.id, way.centerline, way.left, way.right, way.width,
                         way.speed_limit, edge_id=way.group, incoming=way.incoming,
                         outgoing=way.outgoing, turn=way.turn, junction_id=way.junction)


def crop_map(index: MapIndex, path_xy: np.ndarray, margin: float = MAP_MARGIN
             ) -> tuple[MapData, dict[str, list]]:
    """Lanes and connectors with a centreline point within `margin` of the (F, 2) path, the
    intersections (as junctions) and other polygons whose box comes that close.
    Returns the map and {layer: [[x, y], ...] outlines} for the scene metadata."""
    hits = index.tree.query_ball_point(path_xy, margin)
    chosen = np.unique(index.owner[np.concatenate([np.asarray(h, np.int64) for h in hits])]) \
        if len(path_xy) else np.zeros(0, np.int64)
    lanes = [_lane(index.ways[i]) for i in chosen if i < index.lane_count]
    connectors = [_connector(index.ways[i]) for i in chosen if i >= index.lane_count]
    low, high = path_xy.min(0) - margin, path_xy.max(0) + margin
    polygons: dict[str, list] = {}
    junctions: list[Junction] = []
    for name, items in index.source.polygons.items():
        box = index.bounds[name]
        near = np.flatnonzero((box[:, 0] <= high[0]) & (box[:, 2] >= low[0]) &
                              (box[:, 1] <= high[1]) & (box[:, 3] >= low[1]))
        if name == "intersections":
            junctions = [Junction(f"intersection-{items[k][0]}", items[k][1]) for k in near
                         if len(items[k][1]) >= 3]
        else:
            polygons[name] = [np.round(items[k][1], 3).tolist() for k in near]
    return MapData(lanes, connectors, junctions, name=index.source.location), polygons
