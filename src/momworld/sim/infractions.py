"""Infractions of a driven route, found at every simulation step with the project's geometry.

Each check is a pure function of a `DriveLog` (and its prepared `DriveGeometry`) returning
`Event`s; `detect_infractions` runs them all. Rules:

- Collisions (vehicle / pedestrian / layout): the ego box overlaps an agent box; an agent counts
  once, at its first contact. At-fault rule (nuPlan's, checked in this order at that step): ego
  stopped -> not at fault (being hit while standing); agent stopped or static -> at fault; agent
  behind the ego (bearing from the ego heading beyond 150 deg) -> not at fault (rear-ended);
  the ego's front edge touches it -> at fault; otherwise a lateral contact, at fault only while
  the ego straddles two lanes or is off the drivable area. Bicycles count as vehicles (CARLA),
  static objects as layout; `other_type` keeps the agent type.
- Off road: a corner of the ego box farther than `off_road_tolerance` from the drivable area
  (nuPlan's drivable-area compliance), one event per excursion.
- Red light: the ego's front (less `red_light_margin`) enters a connector whose light is red
  at that step, coming from that connector's incoming lane or along the route, and the ego then
  drives through it (its centre reaches the connector's outgoing lane); consecutive red-light
  entries at one junction count once.
- Wrong way: the centre lies only in lanes whose direction opposes the ego's motion (at
  `wrong_way_speed` or faster), for more than `wrong_way_distance` metres in one excursion.
- Off route: the centre on no route element (`DriveLog.ego_element == -1`) for at least
  `off_route_seconds`.
- Blocked: less than `blocked_distance` of route progress within `blocked_seconds`.
- Speeding: faster than the most permissive speed limit of the elements under the ego (a
  connector takes its lanes' limits), one event per stretch over it (stretches less than
  `speeding_merge_seconds` apart joined) that exceeds it by more than `speeding_tolerance`;
  `speeding_stats` and nuPlan's compliance use every excess.
A drive the simulation ended as off-road / off-route / blocked always has that event (at the
last step if the checks found none earlier).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum

import numpy as np
import shapely

from momworld.data.geometry import wrap_angle
from momworld.data.schema import AgentIndex, AgentType, LightState
from momworld.metrics.pdm.boxes import box_overlap
from momworld.sim.drive_log import DriveLog, Termination
from momworld.sim.log_geometry import DriveGeometry, drive_geometry

__all__ = ["Event", "EventKind", "InfractionConfig", "blocked_events", "collision_events",
           "detect_infractions", "off_road_events", "off_route_distance", "off_route_events",
           "red_light_events",
           "speeding_events", "speeding_stats", "ttc_violations", "wrong_way_distance",
           "wrong_way_events"]


class EventKind(str, Enum):
    COLLISION_VEHICLE = "collision_vehicle"
    COLLISION_PEDESTRIAN = "collision_pedestrian"
    COLLISION_LAYOUT = "collision_layout"
    OFF_ROAD = "off_road"
    RED_LIGHT = "red_light"
    WRONG_WAY = "wrong_way"
    OFF_ROUTE = "off_route"
    BLOCKED = "blocked"
    SPEEDING = "speeding"


COLLISIONS = (EventKind.COLLISION_VEHICLE, EventKind.COLLISION_PEDESTRIAN,
              EventKind.COLLISION_LAYOUT)


@dataclass(frozen=True)
class Event:
    """One infraction: kind, the step and time (s) it began, the other party (agent id,
    connector id, ...), whether the ego is at fault, and a short description."""

    kind: EventKind
    step: int
    time: float
    other: str = ""
    at_fault: bool = True
    detail: str = ""
    other_type: str = ""

    def to_dict(self) -> dict:
        out = asdict(self)
        out["kind"] = self.kind.value
        return out


@dataclass(frozen=True)
class InfractionConfig:
    stopped_speed: float = 0.05        # m/s: at or below, a vehicle is stopped (nuPlan)
    behind_angle_deg: float = 150.0    # bearing beyond which an agent is behind the ego
    off_road_tolerance: float = 0.3    # m outside the drivable area tolerated (nuPlan)
    red_light_margin: float = 0.3      # m the front may pass the stop line on red
    wrong_way_distance: float = 2.0    # m driven against the lane before it counts (nuPlan)
    wrong_way_speed: float = 0.5       # m/s: slower motion is position noise, not driving
    off_route_seconds: float = 1.0
    blocked_seconds: float = 60.0
    blocked_distance: float = 0.5      # m of progress within the window that still count
    speeding_tolerance: float = 0.5    # m/s over the limit before an event is raised
    speeding_merge_seconds: float = 1.0  # stretches over the limit closer than this are one


DEFAULT_CONFIG = InfractionConfig()


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in a (S,) mask."""
    padded = np.r_[False, mask.astype(bool), False]
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _event(log: DriveLog, kind: EventKind, step: int, **kw) -> Event:
    return Event(kind, int(step), round(float(step * log.scene.dt), 6), **kw)


def _first_contacts(log: DriveLog, geo: DriveGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(steps, agents) of each agent's first overlap with the ego box."""
    agents = log.scene.agents
    st = agents.states  # (S, A, 7)
    if st.shape[1] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ego_half = np.array([log.scene.ego.length, log.scene.ego.width]) / 2.0
    half = st[..., [AgentIndex.LENGTH, AgentIndex.WIDTH]] / 2.0  # (S, A, 2)
    reach = np.hypot(*ego_half) + np.hypot(half[..., 0], half[..., 1])
    d = st[..., :2] - geo.poses[:, None, :2]
    s, a = np.nonzero(agents.valid & ((d * d).sum(-1) <= reach ** 2))
    hit = box_overlap(geo.poses[s, :2], geo.poses[s, 2], ego_half,
                      st[s, a, :2], st[s, a, AgentIndex.HEADING], half[s, a])
    s, a = s[hit], a[hit]
    order = np.lexsort((s, a))
    s, a = s[order], a[order]
    first = np.r_[True, a[1:] != a[:-1]] if a.size else np.zeros(0, bool)
    return s[first], a[first]


def _straddles_or_off(geo: DriveGeometry, step: int, cfg: InfractionConfig) -> bool:
    corners = geo.corners[step]
    off = not shapely.intersects_xy(geo.drivable_buffered(cfg.off_road_tolerance),
                                    corners[:, 0], corners[:, 1]).all()
    lanes = [p for p, conn in zip(geo.polygons, geo.is_connector) if not conn]
    held = sum(bool(shapely.intersects_xy(p, corners[:, 0], corners[:, 1]).any())
               for p in lanes if not p.is_empty)
    return off or held > 1


def _classify(log: DriveLog, geo: DriveGeometry, step: int, agent: int,
              cfg: InfractionConfig) -> tuple[bool, str]:
    st = log.scene.agents.states[step, agent]
    kind = AgentType(int(log.scene.agents.types[agent]))
    if geo.speed[step] <= cfg.stopped_speed:
        return False, "stopped ego"
    if kind == AgentType.STATIC or np.hypot(st[AgentIndex.VX], st[AgentIndex.VY]) \
            <= cfg.stopped_speed:
        return True, "stopped agent"
    rel = st[[AgentIndex.X, AgentIndex.Y]] - geo.poses[step, :2]
    bearing = np.arctan2(rel[1], rel[0])
    if abs(wrap_angle(bearing - geo.poses[step, 2])) > np.deg2rad(cfg.behind_angle_deg):
        return False, "hit from behind"
    fl, fr = geo.corners[step, 0], geo.corners[step, 1]
    front_centre, front_half = (fl + fr) / 2.0, np.array([0.0, log.scene.ego.width / 2.0])
    if bool(box_overlap(front_centre[None], geo.poses[step:step + 1, 2], front_half,
                        st[None, :2], st[None, AgentIndex.HEADING],
                        st[None, [AgentIndex.LENGTH, AgentIndex.WIDTH]] / 2.0)[0]):
        return True, "front"
    if _straddles_or_off(geo, step, cfg):
        return True, "lateral while straddling lanes or off road"
    return False, "lateral"


def collision_events(log: DriveLog, geo: DriveGeometry | None = None,
                     cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    """One event per agent the ego touched (see the module docstring for the fault rule)."""
    geo = geo or drive_geometry(log.scene)
    events = []
    for step, agent in zip(*_first_contacts(log, geo)):
        kind = AgentType(int(log.scene.agents.types[agent]))
        ek = {AgentType.PEDESTRIAN: EventKind.COLLISION_PEDESTRIAN,
              AgentType.STATIC: EventKind.COLLISION_LAYOUT}.get(kind, EventKind.COLLISION_VEHICLE)
        at_fault, why = _classify(log, geo, int(step), int(agent), cfg)
        events.append(_event(log, ek, step, other=log.scene.agents.ids[agent],
                             at_fault=at_fault, detail=why, other_type=kind.name.lower()))
    return events


def off_road_events(log: DriveLog, geo: DriveGeometry | None = None,
                    cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    geo = geo or drive_geometry(log.scene)
    area = geo.drivable_buffered(cfg.off_road_tolerance)
    c = geo.corners.reshape(-1, 2)
    on = shapely.intersects_xy(area, c[:, 0], c[:, 1]).reshape(-1, 4).all(-1)  # (S,)
    events = [_event(log, EventKind.OFF_ROAD, s, detail=f"{(e - s) * log.scene.dt:.1f} s off")
              for s, e in _runs(~on)]
    return _ensure_terminal(log, events, EventKind.OFF_ROAD, Termination.OFF_ROAD)


def _ensure_terminal(log: DriveLog, events: list[Event], kind: EventKind,
                     termination: Termination) -> list[Event]:
    if log.termination == termination and not events:
        events.append(_event(log, kind, log.scene.num_steps - 1,
                             detail=f"drive ended: {log.reason or termination.value}"))
    return events


def _takes(geo: DriveGeometry, lanes: dict[str, int], conn, step: int, on_route: bool) -> bool:
    """The ego drives through `conn` entered at `step`: its centre reaches the connector's
    outgoing lane later on (a sibling connector of the same lane, e.g. the left turn beside the
    straight one, is only grazed by the front at the stop line). A drive that ends before
    leaving the junction counts the route's connector."""
    out = geo.occupancy.get(lanes.get(conn.outgoing, -1))
    if out is not None and (out[0] > step).any():
        return True
    later = [st for k, (st, _) in geo.occupancy.items() if not geo.is_connector[k]
             and (st > step).any()]
    return on_route and not later


def red_light_events(log: DriveLog, geo: DriveGeometry | None = None,
                     cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    """The ego's front entering, on red, a connector it then drives through (see the module
    docstring); consecutive entries at one junction count once (CARLA counts a light once)."""
    geo = geo or drive_geometry(log.scene)
    scene, found = log.scene, []
    red = scene.light_states == int(LightState.RED)  # (S, C)
    heading = np.stack([np.cos(geo.poses[:, 2]), np.sin(geo.poses[:, 2])], -1)
    probe = geo.front - cfg.red_light_margin * heading  # (S, 2)
    lanes = scene.map.lane_index
    n_lanes = len(scene.map.lanes)
    for c in np.flatnonzero(red.any(0)):
        conn = scene.map.connectors[c]
        inside = shapely.intersects_xy(geo.polygons[n_lanes + c], probe[:, 0], probe[:, 1])
        entries = np.flatnonzero(inside[1:] & ~inside[:-1]) + 1
        incoming = geo.occupancy.get(lanes.get(conn.incoming, -1), (np.zeros(0, int), None))[0]
        on_route = conn.id in scene.route
        for s in entries:
            approach = s in incoming or (s - 1) in incoming or on_route
            if red[s, c] and approach and _takes(geo, lanes, conn, s, on_route):
                found.append((int(s), conn))
    events, last_junction = [], None
    for s, conn in sorted(found, key=lambda x: x[0]):
        if conn.junction_id and conn.junction_id == last_junction:
            continue
        last_junction = conn.junction_id
        events.append(_event(log, EventKind.RED_LIGHT, s, other=conn.id,
                             detail=f"entered at {geo.speed[s]:.1f} m/s"))
    return events


def _wrong_way_runs(log: DriveLog, geo: DriveGeometry, cfg: InfractionConfig
                    ) -> list[tuple[int, float]]:
    """(start step, metres) of each wrong-way excursion longer than `wrong_way_distance`."""
    back = geo.backward_speed(cfg.wrong_way_speed)  # (S,)
    runs = [(s, float(back[s:e].sum() * log.scene.dt)) for s, e in _runs(back > 0.0)]
    return [(s, d) for s, d in runs if d > cfg.wrong_way_distance]


def wrong_way_events(log: DriveLog, geo: DriveGeometry | None = None,
                     cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    geo = geo or drive_geometry(log.scene)
    return [_event(log, EventKind.WRONG_WAY, s, detail=f"{d:.1f} m against")
            for s, d in _wrong_way_runs(log, geo, cfg)]


def wrong_way_distance(log: DriveLog, geo: DriveGeometry | None = None,
                       cfg: InfractionConfig = DEFAULT_CONFIG) -> float:
    """Metres driven against the lanes in the excursions `wrong_way_events` reports."""
    geo = geo or drive_geometry(log.scene)
    return float(sum(d for _, d in _wrong_way_runs(log, geo, cfg)))


def off_route_events(log: DriveLog, geo: DriveGeometry | None = None,
                     cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    min_steps = max(int(round(cfg.off_route_seconds / log.scene.dt)), 1)
    events = [_event(log, EventKind.OFF_ROUTE, s, detail=f"{(e - s) * log.scene.dt:.1f} s off")
              for s, e in _runs(log.ego_element < 0) if e - s >= min_steps]
    return _ensure_terminal(log, events, EventKind.OFF_ROUTE, Termination.OFF_ROUTE)


def off_route_distance(log: DriveLog, geo: DriveGeometry | None = None,
                       cfg: InfractionConfig = DEFAULT_CONFIG) -> float:
    """Metres driven off the route in excursions of at least `off_route_seconds`."""
    geo = geo or drive_geometry(log.scene)
    step_len = np.r_[np.linalg.norm(np.diff(geo.poses[:, :2], axis=0), axis=1), 0.0]
    min_steps = max(int(round(cfg.off_route_seconds / log.scene.dt)), 1)
    return float(sum(step_len[s:e].sum() for s, e in _runs(log.ego_element < 0)
                     if e - s >= min_steps))


def blocked_events(log: DriveLog, geo: DriveGeometry | None = None,
                   cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    window = int(round(cfg.blocked_seconds / log.scene.dt))
    p = log.progress
    stuck = np.zeros(len(p), bool)
    if len(p) > window:
        stuck[window:] = p[window:] - p[:-window] < cfg.blocked_distance
    why = f"no progress for {cfg.blocked_seconds:.0f} s"
    events = [_event(log, EventKind.BLOCKED, s, detail=why) for s, _ in _runs(stuck)]
    return _ensure_terminal(log, events, EventKind.BLOCKED, Termination.BLOCKED)


def _merge_runs(runs: list[tuple[int, int]], gap: int) -> list[tuple[int, int]]:
    """Join runs separated by fewer than `gap` steps."""
    out: list[tuple[int, int]] = []
    for s, e in runs:
        if out and s - out[-1][1] < gap:
            out[-1] = (out[-1][0], e)
        else:
            out.append((s, e))
    return out


def speeding_events(log: DriveLog, geo: DriveGeometry | None = None,
                    cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    """One event per stretch over the limit (stretches under `speeding_merge_seconds` apart
    joined) whose largest excess is above `speeding_tolerance`."""
    geo = geo or drive_geometry(log.scene)
    over = np.nan_to_num(geo.speed - geo.step_limits(), nan=0.0)
    dt = log.scene.dt
    runs = _merge_runs(_runs(over > 0.0), max(int(round(cfg.speeding_merge_seconds / dt)), 1))
    return [_event(log, EventKind.SPEEDING, s,
                   detail=f"up to {over[s:e].max():.2f} m/s over for {(e - s) * dt:.1f} s")
            for s, e in runs if over[s:e].max() > cfg.speeding_tolerance]


def speeding_stats(log: DriveLog, geo: DriveGeometry | None = None) -> dict[str, float]:
    """Share of time over the limit (percent), mean and largest excess (m/s) while over, and
    the (S,) excess series (`over`, zero where not speeding)."""
    geo = geo or drive_geometry(log.scene)
    over = np.maximum(np.nan_to_num(geo.speed - geo.step_limits(), nan=0.0), 0.0)
    fast = over > 0
    return {"time_over_percent": 100.0 * float(fast.mean()) if over.size else 0.0,
            "mean_excess": float(over[fast].mean()) if fast.any() else 0.0,
            "max_excess": float(over.max()) if over.size else 0.0, "over": over}


def ttc_violations(log: DriveLog, geo: DriveGeometry | None = None,
                   times: tuple[float, ...] = (0.3, 0.6, 0.9), min_speed: float = 5e-3,
                   cfg: InfractionConfig = DEFAULT_CONFIG) -> np.ndarray:
    """(S,) bool: ego and agents moved on at constant velocity for each of `times` seconds
    overlap (time to collision under ~0.95 s), counting agents ahead of the ego that it is not
    touching already, while the ego moves (nuPlan's TTC within bound)."""
    geo = geo or drive_geometry(log.scene)
    st, valid = log.scene.agents.states, log.scene.agents.valid
    out = np.zeros(geo.num_steps, bool)
    if st.shape[1] == 0:
        return out
    ego_half = np.array([log.scene.ego.length, log.scene.ego.width]) / 2.0
    half = st[..., [AgentIndex.LENGTH, AgentIndex.WIDTH]] / 2.0
    rel = st[..., :2] - geo.poses[:, None, :2]  # (S, A, 2)
    bearing = np.arctan2(rel[..., 1], rel[..., 0]) - geo.poses[:, None, 2]
    ahead = np.abs(wrap_angle(bearing)) <= np.deg2rad(cfg.behind_angle_deg)
    moving = geo.speed > min_speed
    speed_sum = geo.speed[:, None] + np.hypot(st[..., AgentIndex.VX], st[..., AgentIndex.VY])
    reach_all = np.hypot(*ego_half) + np.hypot(half[..., 0], half[..., 1])  # (S, A)
    close = (rel * rel).sum(-1) <= (reach_all + speed_sum * max(times)) ** 2
    s, a = np.nonzero(valid & ahead & close & moving[:, None])
    now = box_overlap(geo.poses[s, :2], geo.poses[s, 2], ego_half, st[s, a, :2],
                      st[s, a, AgentIndex.HEADING], half[s, a])
    s, a = s[~now], a[~now]  # agents the ego touches already are a collision, not a TTC
    reach = reach_all[s, a]
    vel_rel = st[s, a, AgentIndex.VX:AgentIndex.VY + 1] - geo.velocity[s]
    for t in times:
        d = rel[s, a] + vel_rel * t
        near = (d * d).sum(-1) <= reach ** 2
        hit = box_overlap(geo.poses[s[near], :2] + geo.velocity[s[near]] * t,
                          geo.poses[s[near], 2], ego_half,
                          st[s[near], a[near], :2] + st[s[near], a[near], 3:5] * t,
                          st[s[near], a[near], AgentIndex.HEADING], half[s[near], a[near]])
        out[s[near][hit]] = True
    return out


CHECKS = (collision_events, off_road_events, red_light_events, wrong_way_events,
          off_route_events, blocked_events, speeding_events)


def detect_infractions(log: DriveLog, geo: DriveGeometry | None = None,
                       cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    """Every event of every check, ordered by step."""
    geo = geo or drive_geometry(log.scene)
    events = [e for check in CHECKS for e in check(log, geo, cfg)]
    return sorted(events, key=lambda e: (e.step, e.kind.value, e.other))
