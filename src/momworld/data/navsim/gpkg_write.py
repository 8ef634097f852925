"""A momworld map written as a nuPlan-style GeoPackage (the layers `gpkg_read` reads).

Geometries are stored in longitude / latitude with the map's frame (UTM 19N here) in the
`meta` layer, as nuPlan's maps are. Feature ids are assigned in write order (1, 2, ...);
lanes, connectors, boundaries and polygons reference each other by those ids, as in nuPlan's
maps. Lane groups (roadblocks) are a map's edges (`Lane.edge_id`); each connector is its own
roadblock connector.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from momworld.data.schema import MapData

__all__ = ["MapIds", "write_nuplan_map"]

PROJECTED = "epsg:32619"  # the map's frame: UTM 19N (nuPlan's Boston); momworld coordinates
STORED = "EPSG:4326"  # the layers, as nuPlan stores them: longitude / latitude


def _to_stored(geometry: np.ndarray) -> np.ndarray:
    from pyproj import Transformer

    transformer = Transformer.from_crs(PROJECTED, STORED, always_xy=True)
    return shapely.transform(geometry, lambda xy: np.column_stack(
        transformer.transform(xy[:, 0], xy[:, 1])))


class MapIds:
    """The fids the GeoPackage gives each momworld lane, connector and edge."""

    def __init__(self, map_data: MapData) -> None:
        self.lane = {lane.id: i + 1 for i, lane in enumerate(map_data.lanes)}
        self.connector = {c.id: i + 1 for i, c in enumerate(map_data.connectors)}
        edges = sorted({lane.edge_id or lane.id for lane in map_data.lanes})
        self.group = {e: i + 1 for i, e in enumerate(edges)}
        self.lane_group = {lane.id: self.group[lane.edge_id or lane.id]
                           for lane in map_data.lanes}
        # roadblock connectors are numbered after the roadblocks: one id space, as in nuPlan
        self.connector_group = {c.id: len(edges) + i + 1
                                for i, c in enumerate(map_data.connectors)}


def _write(path: Path, layer: str, geometry, fields: dict, geometry_type: str | None) -> None:
    from pyogrio.raw import write

    names = list(fields)
    values = [np.asarray(v) for v in fields.values()]
    wkb = None if geometry is None else shapely.to_wkb(
        _to_stored(np.asarray(geometry, dtype=object)))
    write(path, wkb, values, fields=names, layer=layer, driver="GPKG",
          geometry_type=geometry_type, crs=STORED if geometry_type else None,
          append=path.exists(), promote_to_multi=False)


def _polygon(left: np.ndarray, right: np.ndarray):
    ring = np.concatenate([left, right[::-1]])
    polygon = shapely.make_valid(shapely.Polygon(ring)) if len(ring) >= 3 else None
    if polygon is None or polygon.geom_type != "Polygon":
        polygon = shapely.LineString(np.concatenate([left, right])).buffer(0.1)
    return polygon


def write_nuplan_map(map_data: MapData, path: Path) -> MapIds:
    """Write every layer of `gpkg_read` to `path` (a new file). SQLite's per-layer fsync is
    turned off while writing (16x faster; `export` writes into a staging folder it renames)."""
    import pyogrio

    saved = pyogrio.get_gdal_config_option("OGR_SQLITE_SYNCHRONOUS")
    pyogrio.set_gdal_config_options({"OGR_SQLITE_SYNCHRONOUS": "OFF"})
    try:
        return _write_layers(map_data, Path(path))
    finally:
        pyogrio.set_gdal_config_options({"OGR_SQLITE_SYNCHRONOUS": saved})


def _write_layers(map_data: MapData, path: Path) -> MapIds:
    ids = MapIds(map_data)
    lanes, conns = map_data.lanes, map_data.connectors
    ways = lanes + conns
    bounds = [w.left_boundary for w in ways] + [w.right_boundary for w in ways]
    _write(path, "boundaries", [shapely.LineString(b) for b in bounds],
           {"boundary_type_fid": np.zeros(len(bounds), np.int64)}, "LineString")
    n = len(ways)
    left_fid = np.arange(1, n + 1)
    right_fid = np.arange(n + 1, 2 * n + 1)
    lane_fids = [ids.lane[x.id] for x in lanes]
    _write(path, "baseline_paths", [shapely.LineString(w.centerline) for w in ways],
           {"lane_fid": np.array(lane_fids + [np.nan] * len(conns), np.float64),
            "lane_connector_fid": np.array([np.nan] * len(lanes) +
                                           [ids.connector[c.id] for c in conns], np.float64)},
           "LineString")
    _write(path, "lanes_polygons", [_polygon(x.left_boundary, x.right_boundary) for x in lanes],
           {"lane_group_fid": np.array([ids.lane_group[x.id] for x in lanes], np.int64),
            "speed_limit_mps": np.array([x.speed_limit for x in lanes]),
            "left_boundary_fid": left_fid[:len(lanes)],
            "right_boundary_fid": right_fid[:len(lanes)]}, "Polygon")
    junction_fid = {j.id: k + 1 for k, j in enumerate(map_data.junctions)}
    _write(path, "lane_connectors", [shapely.LineString(c.centerline) for c in conns],
           {"exit_lane_fid": np.array([ids.lane.get(c.incoming, -1) for c in conns], np.int64),
            "entry_lane_fid": np.array([ids.lane.get(c.outgoing, -1) for c in conns], np.int64),
            "lane_group_connector_fid": np.array([ids.connector_group[c.id] for c in conns],
                                                 np.int64),
            "intersection_fid": np.array([junction_fid.get(c.junction_id, np.nan)
                                          for c in conns], np.float64),
            "speed_limit_mps": np.array([c.speed_limit for c in conns]),
            "left_boundary_fid": left_fid[len(lanes):],
            "right_boundary_fid": right_fid[len(lanes):]}, "LineString")
    groups = {}
    for lane in lanes:
        groups.setdefault(ids.lane_group[lane.id], []).append(
            _polygon(lane.left_boundary, lane.right_boundary))
    _write(path, "lane_groups_polygons",
           [shapely.union_all(groups[g]).convex_hull for g in sorted(groups)],
           {"group_index": np.array(sorted(groups), np.int64)}, "Polygon")
    _write(path, "lane_group_connectors",
           [_polygon(c.left_boundary, c.right_boundary) for c in conns],
           {"lane_connector_fid": np.arange(1, len(conns) + 1)}, "Polygon")
    _write(path, "intersections", [shapely.Polygon(j.polygon) for j in map_data.junctions],
           {"intersection_type_fid": np.zeros(len(map_data.junctions), np.int64)}, "Polygon")
    starts = [shapely.Point(c.centerline[0]).buffer(1.0) for c in conns]
    _write(path, "stop_polygons", starts, {"stop_polygon_type_fid": np.zeros(len(starts),
                                                                             np.int64)},
           "Polygon")
    for layer in ("crosswalks", "carpark_areas"):
        _write(path, layer, [], {"kind": np.zeros(0, np.int64)}, "Polygon")
    _write(path, "meta", None, {"key": np.array(["projectedCoordSystem"], object),
                                "value": np.array([PROJECTED], object)}, None)
    return ids
