"""Collisions of the ego with other agents (with nuPlan's at-fault rule) and time to
collision, vectorised over steps and agents with a centre-distance prefilter and
separating-axis box tests (`metrics.pdm.boxes.box_overlap`).

At-fault rule, checked in this order at an agent's first contact (an agent counts once): ego
stopped -> not at fault; agent stopped or static -> at fault; agent behind the ego (bearing
from the ego heading beyond `behind_angle_deg`) -> not at fault; the ego's front edge touches
it -> at fault; otherwise lateral, at fault only while the ego straddles two lanes or is off
the drivable area.
"""

from __future__ import annotations

import numpy as np
import shapely

from momworld.data.geometry import wrap_angle
from momworld.data.schema import AgentIndex, AgentType
from momworld.metrics.pdm.boxes import box_overlap
from momworld.sim.drive_log import DriveLog
from momworld.sim.events import DEFAULT_CONFIG, Event, EventKind, InfractionConfig, make_event
from momworld.sim.log_geometry import DriveGeometry, drive_geometry

__all__ = ["collision_events", "first_contacts", "time_to_collision", "ttc_violations"]


def first_contacts(log: DriveLog, geo: DriveGeometry) -> tuple[np.ndarray, np.ndarray]:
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
    for step, agent in zip(*first_contacts(log, geo)):
        kind = AgentType(int(log.scene.agents.types[agent]))
        ek = {AgentType.PEDESTRIAN: EventKind.COLLISION_PEDESTRIAN,
              AgentType.STATIC: EventKind.COLLISION_LAYOUT}.get(kind, EventKind.COLLISION_VEHICLE)
        at_fault, why = _classify(log, geo, int(step), int(agent), cfg)
        events.append(make_event(log, ek, step, other=log.scene.agents.ids[agent],
                             at_fault=at_fault, detail=why, other_type=kind.name.lower()))
    return events


def ttc_violations(log: DriveLog, geo: DriveGeometry | None = None,
                   times: tuple[float, ...] = (0.3, 0.6, 0.9), min_speed: float = 5e-3,
                   cfg: InfractionConfig = DEFAULT_CONFIG) -> np.ndarray:
    """(S,) bool: ego and agents moved on at constant velocity for each of `times` seconds
    overlap (time to collision under ~0.95 s), counting agents ahead of the ego that it is not
    touching already, while the ego moves (nuPlan's TTC within bound)."""
    return np.isfinite(time_to_collision(log, geo, times, min_speed, cfg))


def time_to_collision(log: DriveLog, geo: DriveGeometry | None = None,
                      times: tuple[float, ...] | np.ndarray = (0.3, 0.6, 0.9),
                      min_speed: float = 5e-3, cfg: InfractionConfig = DEFAULT_CONFIG
                      ) -> np.ndarray:
    """(S,) seconds: the first of `times` at which the ego box and an agent's box, both moved
    on at constant velocity, overlap (inf: none does), over the agents ahead of the ego that
    it is not touching already, while the ego moves (nuPlan's time-to-collision rule)."""
    geo = geo or drive_geometry(log.scene)
    times = np.sort(np.asarray(times, np.float64))
    st, valid = log.scene.agents.states, log.scene.agents.valid
    out = np.full(geo.num_steps, np.inf)
    if st.shape[1] == 0 or times.size == 0:
        return out
    ego_half = np.array([log.scene.ego.length, log.scene.ego.width]) / 2.0
    half = st[..., [AgentIndex.LENGTH, AgentIndex.WIDTH]] / 2.0
    rel = st[..., :2] - geo.poses[:, None, :2]  # (S, A, 2)
    bearing = np.arctan2(rel[..., 1], rel[..., 0]) - geo.poses[:, None, 2]
    ahead = np.abs(wrap_angle(bearing)) <= np.deg2rad(cfg.behind_angle_deg)
    moving = geo.speed > min_speed
    speed_sum = geo.speed[:, None] + np.hypot(st[..., AgentIndex.VX], st[..., AgentIndex.VY])
    reach_all = np.hypot(*ego_half) + np.hypot(half[..., 0], half[..., 1])  # (S, A)
    close = (rel * rel).sum(-1) <= (reach_all + speed_sum * times[-1]) ** 2
    s, a = np.nonzero(valid & ahead & close & moving[:, None])
    now = box_overlap(geo.poses[s, :2], geo.poses[s, 2], ego_half, st[s, a, :2],
                      st[s, a, AgentIndex.HEADING], half[s, a])
    s, a = s[~now], a[~now]  # agents the ego touches already are a collision, not a TTC
    reach = reach_all[s, a]
    vel_rel = st[s, a, AgentIndex.VX:AgentIndex.VY + 1] - geo.velocity[s]
    for t in times[::-1]:  # latest first: an earlier hit overwrites
        d = rel[s, a] + vel_rel * t
        near = (d * d).sum(-1) <= reach ** 2
        hit = box_overlap(geo.poses[s[near], :2] + geo.velocity[s[near]] * t,
                          geo.poses[s[near], 2], ego_half,
                          st[s[near], a[near], :2] + st[s[near], a[near], 3:5] * t,
                          st[s[near], a[near], AgentIndex.HEADING], half[s[near], a[near]])
        out[s[near][hit]] = t
    return out
