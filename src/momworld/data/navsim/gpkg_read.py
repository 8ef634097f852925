"""nuPlan maps (`<maps>/<location>/<version>/map.gpkg`) read with pyogrio into momworld lanes.

pyogrio is GDAL's vectorised reader: one call returns a layer's geometries as WKB and its
columns as numpy arrays (no per-feature Python objects, no geopandas or fiona needed), so a
city map of ~10^5 features loads in seconds. Layers and the columns used, with the
meaning nuplan-devkit's `NuPlanLane` / `NuPlanLaneConnector` give them (a feature's id is its
GeoPackage fid):
- `lanes_polygons`: lane polygons; `lane_group_fid` (the roadblock), `speed_limit_mps`,
  `left_boundary_fid` / `right_boundary_fid` (lines of `boundaries`);
- `lane_connectors`: `exit_lane_fid` (the lane it leaves: incoming), `entry_lane_fid` (the lane
  it enters: outgoing), `lane_group_connector_fid` (its roadblock connector),
  `intersection_fid`, `speed_limit_mps`, boundary fids where the layer has them (else the
  centreline moved 1.75 m to each side);
- `baseline_paths`: centrelines, `lane_fid` or `lane_connector_fid`;
- `intersections` (momworld junctions), `lane_groups_polygons` (roadblocks),
  `lane_group_connectors` (roadblock connectors), `crosswalks`, `stop_polygons`,
  `carpark_areas`: polygons. nuPlan's drivable area is roadblocks + roadblock connectors +
  car parks; momworld keeps the last two kinds' outlines in the scene metadata.
- `meta`: `projectedCoordSystem`, the city's UTM zone, the frame of the logs' poses. nuPlan
  stores the layers in WGS84 longitude / latitude; like nuplan-devkit's `GPKGMapsDB`, every
  layer is reprojected into that frame (pyproj, vectorised over all coordinates of a layer).
Which connectors have signals is not a map property in nuPlan: the logs list the lights
(`traffic_lights`), and a connector that ever appears there counts as signal-controlled.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely

from momworld.data.navsim.logs import NavsimError
from momworld.data.schema import TurnDirection

__all__ = ["DEFAULT_SPEED", "NuplanMap", "Way", "find_map_file", "read_nuplan_map"]

DEFAULT_SPEED = 13.4  # m/s (30 mph) where a lane has no speed limit
DEFAULT_WIDTH = 3.5  # m, a connector without boundary lines
POLYGON_LAYERS = ("intersections", "lane_groups_polygons", "lane_group_connectors",
                  "crosswalks", "stop_polygons", "carpark_areas")


@dataclass
class Way:
    """A lane or connector: centreline and boundaries (P, 2) in driving direction."""

    id: str
    centerline: np.ndarray
    left: np.ndarray
    right: np.ndarray
    width: float
    speed_limit: float
    group: str = ""  # roadblock (lane group) or roadblock connector id
    incoming: str = ""
    outgoing: str = ""
    junction: str = ""
    turn: TurnDirection = TurnDirection.STRAIGHT


@dataclass
class NuplanMap:
    location: str
    path: Path
    lanes: list[Way] = field(default_factory=list)
    connectors: list[Way] = field(default_factory=list)
    polygons: dict[str, list[tuple[str, np.ndarray]]] = field(default_factory=dict)


def find_map_file(maps: Path, location: str) -> Path:
    """`maps/<location>/<version>/map.gpkg` (also under `maps/nuplan-maps-v1.0/`); newest
    version wins when several are there."""
    candidates = sorted(Path(maps).glob(f"{location}/*/map.gpkg")) + \
        sorted(Path(maps).glob(f"nuplan-maps-v1.0/{location}/*/map.gpkg"))
    if not candidates:
        raise NavsimError(f"{maps}: no map for location {location} "
                          f"(expected {location}/<version>/map.gpkg)")
    return candidates[-1]


def _reprojected(geometry: np.ndarray, source: str, target: str, path: Path, name: str):
    """(K,) shapely geometries from CRS `source` into `target` (unchanged when they agree)."""
    try:
        from pyproj import CRS, Transformer
    except ImportError:
        raise NavsimError(f"{path}: layer {name} is in {source}, the poses in {target}: "
                          "install pyproj (pip install momworld[navsim])") from None
    if CRS(source) == CRS(target):
        return geometry
    transformer = Transformer.from_crs(source, target, always_xy=True)

    def move(xy: np.ndarray) -> np.ndarray:
        return np.column_stack(transformer.transform(xy[:, 0], xy[:, 1]))

    return shapely.transform(geometry, move)


def _layer(path: Path, name: str, columns: tuple[str, ...], crs: str | None):
    from pyogrio.raw import read

    try:
        meta, fids, geometry, values = read(path, layer=name, return_fids=True)
    except Exception as exc:  # GDAL's errors: missing layer, damaged file
        raise NavsimError(f"{path}: cannot read layer {name} ({str(exc).splitlines()[0]})"
                          ) from None
    geometry = shapely.from_wkb(geometry)
    if crs and meta["crs"]:
        geometry = _reprojected(geometry, meta["crs"], crs, path, name)
    fields = list(meta["fields"])
    missing = [c for c in columns if c not in fields]
    if missing:
        raise NavsimError(f"{path}: layer {name} has no column {', '.join(missing)}")
    table = {c: values[fields.index(c)] for c in fields}
    return fids.astype(np.int64), geometry, table


def _projection(path: Path) -> str | None:
    from pyogrio.raw import read

    try:
        _, _, _, (keys, values) = read(path, layer="meta", read_geometry=False)
    except Exception:
        return None
    lookup = dict(zip(keys.tolist(), values.tolist()))
    return lookup.get("projectedCoordSystem")


def _coords(line) -> np.ndarray:
    return np.asarray(shapely.get_coordinates(line), np.float64)


def _outline(polygon) -> np.ndarray:
    """(K, 2) exterior of a polygon (the largest part of a multipolygon)."""
    if polygon.geom_type.startswith("Multi"):
        parts = shapely.get_parts(polygon)
        polygon = parts[int(np.argmax(shapely.area(parts)))]
    return _coords(shapely.get_exterior_ring(polygon))[:, :2]


def _oriented(boundary: np.ndarray, centerline: np.ndarray) -> np.ndarray:
    start, end = np.linalg.norm(boundary[[0, -1]] - centerline[0], axis=1)
    return boundary if start <= end else boundary[::-1].copy()


def _width(left: np.ndarray, right: np.ndarray) -> float:
    s = np.linspace(0.0, 1.0, 16)

    def resample(line: np.ndarray) -> np.ndarray:
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
        d = d / max(d[-1], 1e-9)
        return np.stack([np.interp(s, d, line[:, 0]), np.interp(s, d, line[:, 1])], 1)

    return float(np.linalg.norm(resample(left) - resample(right), axis=1).mean())


def turn_of(centerline: np.ndarray) -> TurnDirection:
    """Heading change start to end: > 150 deg U-turn, > 30 deg left or right."""
    a, b = np.diff(centerline[:2], axis=0)[0], np.diff(centerline[-2:], axis=0)[0]
    change = float(np.angle(np.exp(1j * (np.arctan2(b[1], b[0]) - np.arctan2(a[1], a[0])))))
    if abs(change) > np.radians(150):
        return TurnDirection.UTURN
    if abs(change) > np.radians(30):
        return TurnDirection.LEFT if change > 0 else TurnDirection.RIGHT
    return TurnDirection.STRAIGHT


def _speed(value) -> float:
    speed = float(value) if value is not None else float("nan")
    return speed if np.isfinite(speed) and speed > 0 else DEFAULT_SPEED


def _offset(centre: np.ndarray, distance: float) -> np.ndarray:
    """(P, 2) the polyline moved `distance` to its left (negative: right)."""
    tangent = np.gradient(centre, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    return centre + distance * np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def _bound(table: dict, column: str, k: int, bounds: dict) -> np.ndarray | None:
    if column not in table:
        return None
    value = table[column][k]
    return None if value is None or value != value else bounds.get(int(value))


def _ways(path: Path, crs, layer: str, key: str, prefix: str, centres: dict, bounds: dict,
          extra: tuple[str, ...], required: tuple[str, ...]) -> list[Way]:
    """A layer's lanes or connectors; a connector without boundaries gets its centreline
    moved half a lane (DEFAULT_WIDTH) to each side."""
    fids, _, table = _layer(path, layer, ("speed_limit_mps",) + required + extra, crs)
    ways = []
    for k, fid in enumerate(fids):
        centre = centres.get((key, int(fid)))
        left, right = (_bound(table, f"{side}_boundary_fid", k, bounds)
                       for side in ("left", "right"))
        if centre is None or len(centre) < 2:
            raise NavsimError(f"{path}: {layer} {fid} has no baseline path")
        if left is None or right is None:
            if required:
                raise NavsimError(f"{path}: {layer} {fid} has no boundaries")
            left, right = _offset(centre, DEFAULT_WIDTH / 2), _offset(centre, -DEFAULT_WIDTH / 2)
        left, right = _oriented(left, centre), _oriented(right, centre)
        ways.append(Way(f"{prefix}{fid}", centre, left, right, _width(left, right),
                        _speed(table["speed_limit_mps"][k])))
        for name in extra:
            setattr(ways[-1], *_EXTRA[name](table[name][k]))
    return ways


_EXTRA = {
    "lane_group_fid": lambda v: ("group", f"roadblock-{v}"),
    "exit_lane_fid": lambda v: ("incoming", f"lane-{v}"),
    "entry_lane_fid": lambda v: ("outgoing", f"lane-{v}"),
    "lane_group_connector_fid": lambda v: ("group", f"roadblock-{v}"),
    "intersection_fid": lambda v: ("junction", "" if v is None or v != v else
                                   f"intersection-{int(v)}"),
}


def read_nuplan_map(path: Path, location: str) -> NuplanMap:
    """Lanes, connectors and polygons of one city map; raises `NavsimError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise NavsimError(f"{path}: no such map file")
    crs = _projection(path)
    _, lines, table = _layer(path, "baseline_paths", ("lane_fid", "lane_connector_fid"), crs)
    centres = {}
    for k, line in enumerate(lines):
        for key in ("lane_fid", "lane_connector_fid"):
            value = table[key][k]
            if value is not None and value == value:
                centres[(key, int(value))] = _coords(line)[:, :2]
    bfids, blines, _ = _layer(path, "boundaries", (), crs)
    bounds = {int(f): _coords(g)[:, :2] for f, g in zip(bfids, blines)}
    lanes = _ways(path, crs, "lanes_polygons", "lane_fid", "lane-", centres, bounds,
                  ("lane_group_fid",), ("left_boundary_fid", "right_boundary_fid"))
    connectors = _ways(path, crs, "lane_connectors", "lane_connector_fid", "connector-",
                       centres, bounds, ("exit_lane_fid", "entry_lane_fid",
                                   "lane_group_connector_fid", "intersection_fid"), ())
    for c in connectors:
        c.turn = turn_of(c.centerline)
    polygons = {}
    for name in POLYGON_LAYERS:
        fids, geoms, _ = _layer(path, name, (), crs)
        polygons[name] = [(str(f), _outline(g)) for f, g in zip(fids, geoms)
                          if g is not None and not g.is_empty]
    return NuplanMap(location, path, lanes, connectors, polygons)
