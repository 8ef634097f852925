"""Infractions of a driven route, found at every simulation step with the project's geometry.

Each check is a pure function of a `DriveLog` (and its prepared `DriveGeometry`) returning
`Event`s (`sim.events`); `detect_infractions` runs them all. Collisions and TTC live in
`sim.collisions` and are re-exported here. Rules:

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

import numpy as np
import shapely

from momworld.data.schema import LightState
from momworld.sim.collisions import collision_events, ttc_violations
from momworld.sim.drive_log import DriveLog, Termination
from momworld.sim.events import (COLLISIONS, DEFAULT_CONFIG, Event, EventKind, InfractionConfig,
                                 make_event, true_runs)
from momworld.sim.log_geometry import DriveGeometry, drive_geometry

__all__ = ["COLLISIONS", "DEFAULT_CONFIG", "Event", "EventKind", "InfractionConfig",
           "blocked_events", "collision_events", "detect_infractions", "off_road_events",
           "off_route_distance", "off_route_events", "red_light_events", "speeding_events",
           "speeding_stats", "ttc_violations", "wrong_way_distance", "wrong_way_events"]


def off_road_events(log: DriveLog, geo: DriveGeometry | None = None,
                    cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    geo = geo or drive_geometry(log.scene)
    area = geo.drivable_buffered(cfg.off_road_tolerance)
    c = geo.corners.reshape(-1, 2)
    on = shapely.intersects_xy(area, c[:, 0], c[:, 1]).reshape(-1, 4).all(-1)  # (S,)
    events = [make_event(log, EventKind.OFF_ROAD, s, detail=f"{(e - s) * log.scene.dt:.1f} s off")
              for s, e in true_runs(~on)]
    return _ensure_terminal(log, events, EventKind.OFF_ROAD, Termination.OFF_ROAD)


def _ensure_terminal(log: DriveLog, events: list[Event], kind: EventKind,
                     termination: Termination) -> list[Event]:
    if log.termination == termination and not events:
        events.append(make_event(log, kind, log.scene.num_steps - 1,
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
        events.append(make_event(log, EventKind.RED_LIGHT, s, other=conn.id,
                             detail=f"entered at {geo.speed[s]:.1f} m/s"))
    return events


def _wrong_way_runs(log: DriveLog, geo: DriveGeometry, cfg: InfractionConfig
                    ) -> list[tuple[int, float]]:
    """(start step, metres) of each wrong-way excursion longer than `wrong_way_distance`."""
    back = geo.backward_speed(cfg.wrong_way_speed)  # (S,)
    runs = [(s, float(back[s:e].sum() * log.scene.dt)) for s, e in true_runs(back > 0.0)]
    return [(s, d) for s, d in runs if d > cfg.wrong_way_distance]


def wrong_way_events(log: DriveLog, geo: DriveGeometry | None = None,
                     cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    geo = geo or drive_geometry(log.scene)
    return [make_event(log, EventKind.WRONG_WAY, s, detail=f"{d:.1f} m against")
            for s, d in _wrong_way_runs(log, geo, cfg)]


def wrong_way_distance(log: DriveLog, geo: DriveGeometry | None = None,
                       cfg: InfractionConfig = DEFAULT_CONFIG) -> float:
    """Metres driven against the lanes in the excursions `wrong_way_events` reports."""
    geo = geo or drive_geometry(log.scene)
    return float(sum(d for _, d in _wrong_way_runs(log, geo, cfg)))


def off_route_events(log: DriveLog, geo: DriveGeometry | None = None,
                     cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    min_steps = max(int(round(cfg.off_route_seconds / log.scene.dt)), 1)
    events = [make_event(log, EventKind.OFF_ROUTE, s, detail=f"{(e - s) * log.scene.dt:.1f} s off")
              for s, e in true_runs(log.ego_element < 0) if e - s >= min_steps]
    return _ensure_terminal(log, events, EventKind.OFF_ROUTE, Termination.OFF_ROUTE)


def off_route_distance(log: DriveLog, geo: DriveGeometry | None = None,
                       cfg: InfractionConfig = DEFAULT_CONFIG) -> float:
    """Metres driven off the route in excursions of at least `off_route_seconds`."""
    geo = geo or drive_geometry(log.scene)
    step_len = np.r_[np.linalg.norm(np.diff(geo.poses[:, :2], axis=0), axis=1), 0.0]
    min_steps = max(int(round(cfg.off_route_seconds / log.scene.dt)), 1)
    return float(sum(step_len[s:e].sum() for s, e in true_runs(log.ego_element < 0)
                     if e - s >= min_steps))


def blocked_events(log: DriveLog, geo: DriveGeometry | None = None,
                   cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    window = int(round(cfg.blocked_seconds / log.scene.dt))
    p = log.progress
    stuck = np.zeros(len(p), bool)
    if len(p) > window:
        stuck[window:] = p[window:] - p[:-window] < cfg.blocked_distance
    why = f"no progress for {cfg.blocked_seconds:.0f} s"
    events = [make_event(log, EventKind.BLOCKED, s, detail=why) for s, _ in true_runs(stuck)]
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
    runs = _merge_runs(true_runs(over > 0.0), max(int(round(cfg.speeding_merge_seconds / dt)), 1))
    return [make_event(log, EventKind.SPEEDING, s,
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


CHECKS = (collision_events, off_road_events, red_light_events, wrong_way_events,
          off_route_events, blocked_events, speeding_events)


def detect_infractions(log: DriveLog, geo: DriveGeometry | None = None,
                       cfg: InfractionConfig = DEFAULT_CONFIG) -> list[Event]:
    """Every event of every check, ordered by step."""
    geo = geo or drive_geometry(log.scene)
    events = [e for check in CHECKS for e in check(log, geo, cfg)]
    return sorted(events, key=lambda e: (e.step, e.kind.value, e.other))
