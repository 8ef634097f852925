"""PDMScene: one log step of a `Scene` prepared for the PDM-style scorer.

Everything is in the ego frame at step t (x forward, y left, origin at the logged ego pose).
Logged poses are box centres (the schema's convention), so the origin is the ego's box centre;
plans are box-centre poses in this frame, and so are the tracker's simulated poses
(`tracker.py`). Other agents are replayed from the log (non-reactive), interpolated to 10 Hz over the scoring horizon. Map geometry is kept as shapely
polygons (prepared for vectorised point queries) plus numpy bounds for cheap prefilters.
Every outline (lane, connector, junction) is repaired into a valid polygon before use: real
networks hold self-intersecting junction shapes and slivers that GEOS refuses to union.

On-route lanes: the route's lanes and connectors plus every lane sharing an `edge_id` with a route
lane (the lanes of the same road, the "roadblock"), so a lane change is still on route.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np
import shapely

from momworld.data.geometry import pose_to_local, to_local, vector_to_local, wrap_angle
from momworld.data.route import route_path, route_polyline
from momworld.metrics.pdm.centreline import ego_lane_line
from momworld.data.schema import AgentIndex, EgoIndex, LightState, Scene

__all__ = ["EgoStart", "PDMScene", "SIM_DT", "WorldMap", "build_pdm_scene", "sample_ego",
           "scene_world_map", "valid_polygon", "world_map"]

SIM_DT = 0.1  # the scorer's simulation step (10 Hz)
PAST_SECONDS = 1.5  # history used by history comfort (HC)
PREVIOUS_PLAN_SECONDS = 0.5  # extended comfort (EC) compares with the plan made this long ago
UNION_GRID = 1e-3  # metres: precision of the fallback drivable-area union


@dataclass(frozen=True)
class EgoStart:
    """Ego's dynamic state at the start of a simulation (speed m/s, accel m/s^2, yaw rate rad/s,
    lateral acceleration m/s^2 in the ego frame)."""

    speed: float
    accel: float
    yaw_rate: float
    lat_accel: float = 0.0


@dataclass
class PDMScene:
    """A scene at one step, ready for scoring. Shapes: H = horizon steps (40), A agents, L lanes,
    C on-route connectors.

    agent_boxes: (H+1, A, 5) x, y, heading, length, width; agent_velocity (H+1, A, 2);
    agent_valid (H+1, A); agent_types (A,) `AgentType`.
    lane_polygons / lane_centerlines: L non-connector lanes (all directions); lane_bounds (L, 4).
    drivable, route_area, junction_area: prepared shapely geometries (junction may be empty).
    route_connectors: C polygons; route_connector_red: (H+1, C) bool.
    route_line: shapely LineString of the route centreline (for progress).
    past_states: (P, 4) x, y (box centre), heading, speed of the logged past at 10 Hz ending at t
    (P <= 16).
    human_plan: (H, 3) logged future box-centre poses (a plan at 10 Hz), or None if the log ends
    before the horizon.
    previous_start: ego state and pose (3,) in the current frame at t - 0.5 s, or None.
    past_keyframes: (4, 7) logged ego at t - 1.5, t - 1, t - 0.5 and t (NAVSIM's 2 Hz history):
    x, y, heading in the frame at t, velocity and acceleration (x, y) in each state's own frame;
    None if the log starts less than 1.5 s before t.
    closed_line: PDM-Closed's centreline, the route from the lane the ego is on
    (`centreline.py`), or None when the ego is on no route element (route_line is used then).
    """

    horizon_steps: int
    start: EgoStart
    agent_boxes: np.ndarray
    agent_velocity: np.ndarray
    agent_valid: np.ndarray
    agent_types: np.ndarray
    lane_polygons: list
    lane_centerlines: list[np.ndarray]
    lane_bounds: np.ndarray
    drivable: object
    route_area: object
    junction_area: object
    route_connectors: list
    route_connector_red: np.ndarray
    route_line: object
    speed_limit: float
    past_states: np.ndarray
    human_plan: np.ndarray | None
    previous_start: EgoStart | None
    scene_id: str = ""
    cache: dict = field(default_factory=dict, repr=False)
    past_keyframes: np.ndarray | None = None
    closed_line: object = None

    @property
    def num_agents(self) -> int:
        return self.agent_boxes.shape[1]

    @property
    def agent_speed(self) -> np.ndarray:  # (H+1, A)
        return np.hypot(self.agent_velocity[..., 0], self.agent_velocity[..., 1])


def _interp_index(scene: Scene, times: np.ndarray) -> tuple[np.ndarray, ...]:
    """Log indices i0, i1 (M,), weights w (M,) for times (seconds from log start), inside (M,)."""
    f = times / scene.dt
    i0 = np.floor(f + 1e-9).astype(int)
    w = np.clip(f - i0, 0.0, 1.0)
    w[w < 1e-9] = 0.0
    i1 = np.where(w > 0, i0 + 1, i0)
    inside = (i0 >= 0) & (i1 < scene.num_steps)
    return np.clip(i0, 0, scene.num_steps - 1), np.clip(i1, 0, scene.num_steps - 1), w, inside


def _lerp_states(a: np.ndarray, b: np.ndarray, w: np.ndarray, heading: int) -> np.ndarray:
    w = w.reshape(w.shape + (1,) * (a.ndim - w.ndim))
    out = a + w * (b - a)
    dh = wrap_angle(b[..., heading] - a[..., heading])
    out[..., heading] = wrap_angle(a[..., heading] + w[..., 0] * dh)
    return out


def sample_ego(scene: Scene, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ego states (M, 8) at `times` (seconds from log start), linear interpolation; inside (M,)."""
    i0, i1, w, inside = _interp_index(scene, times)
    s = scene.ego.states
    return _lerp_states(s[i0], s[i1], w, EgoIndex.HEADING), inside


def _ego_start(state: np.ndarray) -> EgoStart:
    h = state[EgoIndex.HEADING]
    speed = float(np.hypot(state[EgoIndex.VX], state[EgoIndex.VY]))
    accel = float(np.cos(h) * state[EgoIndex.AX] + np.sin(h) * state[EgoIndex.AY])
    lat = float(-np.sin(h) * state[EgoIndex.AX] + np.cos(h) * state[EgoIndex.AY])
    return EgoStart(speed, accel, float(state[EgoIndex.YAW_RATE]), lat)


def valid_polygon(ring: np.ndarray) -> shapely.Geometry:
    """A valid (Multi)Polygon covering the (P, 2) ring's area; empty if it encloses none.

    A self-intersecting ring (a bow tie, a spike) is split by `make_valid` into its polygonal
    parts; lines and points that the repair leaves (degenerate slivers) are dropped."""
    ring = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
    ring = ring[np.isfinite(ring).all(1)]
    if len(np.unique(ring, axis=0)) < 3:
        return shapely.Polygon()
    poly = shapely.Polygon(ring)
    if poly.is_valid:
        return poly
    parts = shapely.get_parts(shapely.make_valid(poly))
    areas = [g for g in parts if isinstance(g, (shapely.Polygon, shapely.MultiPolygon))]
    return shapely.union_all(areas) if areas else shapely.Polygon()


def _polygon(lane) -> shapely.Geometry:
    return valid_polygon(np.concatenate([lane.left_boundary, lane.right_boundary[::-1]], 0))


def _junction_polygon(junction) -> shapely.Geometry:
    return valid_polygon(junction.polygon)


def _agents(scene: Scene, t: int, times: np.ndarray, origin: np.ndarray):
    alive = scene.agents.valid[t]
    i0, i1, w, inside = _interp_index(scene, times)
    st = scene.agents.states[:, alive]  # (T, A, 7)
    va = scene.agents.valid[:, alive]
    states = _lerp_states(st[i0], st[i1], w, AgentIndex.HEADING)  # (H+1, A, 7)
    valid = va[i0] & va[i1] & inside[:, None]
    poses = pose_to_local(states[..., :3], origin)
    vel = vector_to_local(states[..., AgentIndex.VX:AgentIndex.VY + 1], origin)
    boxes = np.concatenate([poses, states[..., AgentIndex.LENGTH:AgentIndex.WIDTH + 1]], -1)
    boxes[~valid] = 0.0
    vel[~valid] = 0.0
    return boxes, vel, valid, scene.agents.types[alive].astype(np.int64)


def _route_geometry(scene: Scene, origin: np.ndarray):
    m = scene.map
    lanes, conns = m.lane_index, m.connector_index
    route_edges = {m.lanes[lanes[r]].edge_id for r in scene.route if r in lanes} - {""}
    on_route = [ln for ln in m.lanes if ln.id in scene.route or ln.edge_id in route_edges]
    route_conn_idx = [conns[r] for r in scene.route if r in conns]
    line = route_polyline(route_path(scene.route, m), m)  # lane changes drawn across
    keep = np.r_[True, np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-6]
    route_line = shapely.LineString(to_local(line[keep], origin))
    return on_route, route_conn_idx, route_line


def _local_lane(lane, origin):
    return replace(lane, centerline=to_local(lane.centerline, origin),
                   left_boundary=to_local(lane.left_boundary, origin),
                   right_boundary=to_local(lane.right_boundary, origin))


def _prepared_union(polys: list) -> object:
    """Union of valid polygons; on a GEOS robustness failure (nearly coincident edges), the
    union snapped to a 1 mm grid."""
    try:
        geom = shapely.union_all(polys) if polys else shapely.Polygon()
    except shapely.errors.GEOSException:
        geom = shapely.union_all(polys, grid_size=UNION_GRID)
    shapely.prepare(geom)
    return geom


@dataclass
class WorldMap:
    """A scene's map geometry in the world frame, built once and moved rigidly to each step's ego
    frame (`build_pdm_scene`): every outline repaired (`valid_polygon`), the drivable-area,
    on-route and junction unions, the on-route connectors and the route centreline.

    lane_polygons (L,), connector_polygons (C,), junction_polygons (J,): shapely arrays;
    centerlines: the L lane centrelines concatenated (M, 2) with their split offsets (L-1,);
    route_connector_index (R,) int; route_line (P, 2) world coordinates."""

    lane_polygons: np.ndarray
    connector_polygons: np.ndarray
    junction_polygons: np.ndarray
    centerlines: np.ndarray
    centerline_splits: np.ndarray
    drivable: object
    route_area: object
    junction_area: object
    route_connector_index: np.ndarray
    route_line: np.ndarray


def _union(polys) -> object:
    """Union of valid polygons; on a GEOS robustness failure (nearly coincident edges), the
    union snapped to a 1 mm grid. Not prepared."""
    polys = list(polys)
    try:
        return shapely.union_all(polys) if polys else shapely.Polygon()
    except shapely.errors.GEOSException:
        return shapely.union_all(polys, grid_size=UNION_GRID)


def _route_elements(scene: Scene) -> tuple[list[str], list[int], np.ndarray]:
    """On-route lane ids (route lanes and the lanes sharing their edges), on-route connector
    indices, and the route centreline (P, 2) in the world frame."""
    m = scene.map
    lanes, conns = m.lane_index, m.connector_index
    route_edges = {m.lanes[lanes[r]].edge_id for r in scene.route if r in lanes} - {""}
    on_route = [ln.id for ln in m.lanes if ln.id in scene.route or ln.edge_id in route_edges]
    route_conn_idx = [conns[r] for r in scene.route if r in conns]
    line = route_polyline(route_path(scene.route, m), m)  # lane changes drawn across
    keep = np.r_[True, np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-6]
    return on_route, route_conn_idx, line[keep]


def world_map(scene: Scene, outlines: dict | None = None) -> WorldMap:
    """The `WorldMap` of `scene` (see `scene_world_map` for the cached one). outlines: a dict
    kept by the caller across calls on maps sharing lane, connector and junction objects (a
    network cut to different windows): each element's repaired world-frame outline is computed
    once and reused (the same polygon, so the same unions)."""
    m = scene.map
    memo = {} if outlines is None else outlines

    def outline(element, ring):
        hit = memo.get(id(element))
        if hit is None or hit[0] is not element:
            hit = memo[id(element)] = (element, ring(element))
        return hit[1]

    lane_polys = np.array([outline(ln, _polygon) for ln in m.lanes] or [], dtype=object)
    conn_polys = np.array([outline(c, _polygon) for c in m.connectors] or [], dtype=object)
    junction_polys = np.array([outline(j, _junction_polygon) for j in m.junctions] or [],
                              dtype=object)
    on_route, route_conn_idx, line = _route_elements(scene)
    route_ids = set(on_route)
    route_polys = [p for ln, p in zip(m.lanes, lane_polys) if ln.id in route_ids]
    route_polys += [conn_polys[i] for i in route_conn_idx]
    centre = [ln.centerline for ln in m.lanes]
    splits = np.cumsum([len(c) for c in centre])[:-1] if centre else np.zeros(0, int)
    return WorldMap(
        lane_polys, conn_polys, junction_polys,
        np.concatenate(centre, 0) if centre else np.zeros((0, 2)), splits,
        _union(list(lane_polys) + list(conn_polys) + list(junction_polys)),
        _union(route_polys), _union(junction_polys),
        np.asarray(route_conn_idx, np.int64), line)


_WORLD_MAPS: OrderedDict = OrderedDict()  # (id(scene), id(map), route) -> (scene ref, WorldMap)
_WORLD_MAPS_KEPT = 16


def scene_world_map(scene: Scene) -> WorldMap:
    """`world_map(scene)`, cached for the last 16 scenes (by identity of the scene, its map and
    its route: a dataset's cached scenes are built once, whatever the number of steps)."""
    key = (id(scene), id(scene.map), tuple(scene.route))
    hit = _WORLD_MAPS.get(key)
    if hit is not None and hit[0]() is scene:
        _WORLD_MAPS.move_to_end(key)
        return hit[1]
    built = world_map(scene)
    _WORLD_MAPS[key] = (weakref.ref(scene), built)
    while len(_WORLD_MAPS) > _WORLD_MAPS_KEPT:
        _WORLD_MAPS.popitem(last=False)
    return built


def _moved(geoms, origin: np.ndarray):
    """Geometries (a shapely array or one geometry) in the frame of `origin`: the same
    `to_local` applied to every vertex (bitwise equal to transforming the inputs first wherever
    a vertex is an input vertex; the vertices GEOS computed, e.g. union crossings, differ by
    float rounding, ~1e-13 m)."""
    return shapely.transform(geoms, lambda xy: to_local(xy, origin))


def _moved_area(geom, origin: np.ndarray):
    """An area (drivable / route / junction union) moved like `_moved`; the rounding of a
    rigid move can leave a world-frame union's near-coincident edges crossing (seen on
    SUMO's ramp network), so an invalid result is repaired (GEOS's structure method keeps
    it polygonal). Valid results are returned as moved, bitwise."""
    moved = _moved(geom, origin)
    if moved.is_valid:
        return moved
    return shapely.make_valid(moved, method="structure", keep_collapsed=False)


def _prepared(geom) -> object:
    shapely.prepare(geom)
    return geom


def build_pdm_scene(scene: Scene, t: int, horizon: float = 4.0, shared_map: bool = True,
                    world: WorldMap | None = None) -> PDMScene:
    """Prepare `scene` at log step `t` for scoring plans over `horizon` seconds (at 10 Hz).

    shared_map: the map geometry (repaired outlines, drivable-area unions) is built once per
    scene in the world frame (`scene_world_map`) and moved rigidly to the ego frame at t;
    False rebuilds it in the ego frame from the lanes (the earlier path, kept for comparison).
    world: the `WorldMap` of `scene` built by the caller (`world_map`; e.g. kept across the
    calls of a closed-loop drive whose scenes are new objects each time), moved instead.
    Raises ValueError if t is outside the log, or the map has no lanes or the route is empty
    (the scorer needs a drivable area and a route centreline for progress).
    """
    if not 0 <= t < scene.num_steps:
        raise ValueError(f"t={t}: outside the scene log of {scene.num_steps} steps")
    if not scene.map.lanes and not scene.map.connectors:
        raise ValueError(f"scene {scene.metadata.scene_id}: map has no lanes; the PDM scorer "
                         "needs a drivable area")
    if not scene.route:
        raise ValueError(f"scene {scene.metadata.scene_id}: empty route; the PDM scorer needs a "
                         "route centreline for ego progress")
    steps = int(round(horizon / SIM_DT))
    origin = scene.ego.states[t, :3].copy()
    t0 = t * scene.dt
    times = t0 + SIM_DT * np.arange(steps + 1)
    boxes, vel, valid, types = _agents(scene, t, times, origin)
    m = scene.map
    if world is not None:
        geometry = _moved_map(world, origin)
    elif shared_map:
        geometry = _moved_map(scene_world_map(scene), origin)
    else:
        geometry = _local_map(scene, origin)
    lane_polys, route_conn_polys, route_conn_idx = geometry[0], geometry[5], geometry[6]

    i0, i1, w, inside = _interp_index(scene, times)
    red = (scene.light_states[:, route_conn_idx] == int(LightState.RED))
    red_steps = (red[i0] | red[i1]) & inside[:, None]  # (H+1, C)

    ego_now = scene.ego.states[t]
    lane_here = shapely.STRtree(lane_polys).query(shapely.Point(0.0, 0.0), "intersects")
    limit = (min(m.lanes[i].speed_limit for i in lane_here) if len(lane_here)
             else min(ln.speed_limit for ln in (m.lanes or m.connectors)))
    return PDMScene(
        horizon_steps=steps, start=_ego_start(ego_now),
        agent_boxes=boxes, agent_velocity=vel, agent_valid=valid, agent_types=types,
        lane_polygons=lane_polys, lane_centerlines=geometry[1],
        lane_bounds=np.array([p.bounds for p in lane_polys]).reshape(-1, 4),
        drivable=geometry[2], route_area=geometry[3], junction_area=geometry[4],
        route_connectors=route_conn_polys, route_connector_red=red_steps,
        route_line=geometry[7], speed_limit=float(limit),
        past_states=_past(scene, t, origin), human_plan=_human(scene, t, times, origin),
        previous_start=_previous(scene, t), scene_id=scene.metadata.scene_id,
        past_keyframes=_past_keyframes(scene, t, origin),
        closed_line=ego_lane_line(scene, t, origin),
    )


def _moved_map(world: WorldMap, origin: np.ndarray) -> tuple:
    """The map fields of a `PDMScene` from the scene's `WorldMap` moved to the frame of
    `origin`: lane polygons (prepared), centrelines, drivable / route / junction areas
    (prepared), on-route connector polygons and indices, route line."""
    lane_polys = list(_moved(world.lane_polygons, origin))
    conn_polys = list(_moved(world.connector_polygons, origin))
    for p in lane_polys + conn_polys:
        shapely.prepare(p)
    centre = np.split(to_local(world.centerlines, origin), world.centerline_splits)
    idx = [int(i) for i in world.route_connector_index]
    return (lane_polys, centre if lane_polys else [],
            _prepared(_moved_area(world.drivable, origin)),
            _prepared(_moved_area(world.route_area, origin)),
            _prepared(_moved_area(world.junction_area, origin)), [conn_polys[i] for i in idx], idx,
            shapely.LineString(to_local(world.route_line, origin)))


def _local_map(scene: Scene, origin: np.ndarray) -> tuple:
    """The same fields as `_moved_map`, rebuilt from the lanes in the frame of `origin`."""
    m = scene.map
    local_lanes = [_local_lane(ln, origin) for ln in m.lanes]
    local_conns = [_local_lane(c, origin) for c in m.connectors]
    lane_polys = [_polygon(ln) for ln in local_lanes]
    conn_polys = [_polygon(c) for c in local_conns]
    junction_polys = [valid_polygon(to_local(j.polygon, origin)) for j in m.junctions]
    on_route, route_conn_idx, route_line = _route_geometry(scene, origin)
    route_ids = {ln.id for ln in on_route}
    route_polys = [p for ln, p in zip(m.lanes, lane_polys) if ln.id in route_ids]
    route_polys += [conn_polys[i] for i in route_conn_idx]
    for p in lane_polys + conn_polys:
        shapely.prepare(p)
    return (lane_polys, [ln.centerline for ln in local_lanes],
            _prepared_union(lane_polys + conn_polys + junction_polys),
            _prepared_union(route_polys), _prepared_union(junction_polys),
            [conn_polys[i] for i in route_conn_idx], route_conn_idx, route_line)


def _past(scene: Scene, t: int, origin: np.ndarray) -> np.ndarray:
    t0 = t * scene.dt
    n = int(round(min(PAST_SECONDS, t0) / SIM_DT + 1e-9))
    times = t0 - SIM_DT * np.arange(n, -1, -1)
    st, _ = sample_ego(scene, np.maximum(times, 0.0))
    poses = pose_to_local(st[:, :3], origin)
    speed = np.hypot(st[:, EgoIndex.VX], st[:, EgoIndex.VY])
    return np.concatenate([poses, speed[:, None]], -1)


def _past_keyframes(scene: Scene, t: int, origin: np.ndarray) -> np.ndarray | None:
    t0 = t * scene.dt
    if t0 < PAST_SECONDS - 1e-9:
        return None
    st, _ = sample_ego(scene, t0 - np.array([1.5, 1.0, 0.5, 0.0]))
    h = st[:, EgoIndex.HEADING]
    c, s = np.cos(h), np.sin(h)
    own = [st[:, EgoIndex.VX], st[:, EgoIndex.VY], st[:, EgoIndex.AX], st[:, EgoIndex.AY]]
    local = [c * own[0] + s * own[1], -s * own[0] + c * own[1],
             c * own[2] + s * own[3], -s * own[2] + c * own[3]]
    return np.concatenate([pose_to_local(st[:, :3], origin), np.stack(local, -1)], -1)


def _human(scene: Scene, t: int, times: np.ndarray, origin: np.ndarray) -> np.ndarray | None:
    st, inside = sample_ego(scene, times[1:])
    if not inside.all():
        return None
    return pose_to_local(st[:, :3], origin)


def _previous(scene: Scene, t: int) -> EgoStart | None:
    tp = t * scene.dt - PREVIOUS_PLAN_SECONDS
    if tp < -1e-9:
        return None
    st, _ = sample_ego(scene, np.array([max(tp, 0.0)]))
    return _ego_start(st[0])
