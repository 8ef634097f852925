"""Scores of driven routes: Bench2Drive / CARLA leaderboard and the nuPlan closed-loop score,
per route (`score_drive`) and over a route set with bootstrap intervals (`summarise`).

Bench2Drive (PROTOCOLS.md section 5, `metrics/closed_loop.py`): route completion is 100 for a
drive that reached its destination, else the progress reached along the planned route (a drive
cut short by the time limit, being off road or
off route keeps the completion it had: CARLA's truncation); the route score is (completion -
off-route share) x product of penalty ** count. Event to penalty: at-fault collision with a
pedestrian 0.5 / vehicle or bicycle 0.6 / static object 0.65; leaving the drivable area 0.65 (a
project convention: the kerb and what lies beyond it are CARLA's static layout); red light 0.7;
blocked (no progress for the blocked window) = scenario timeout 0.7. The off-route share counts
the metres driven off the route and against the lane direction (CARLA's outside-route-lanes),
in the excursions the infraction checks report.
Success: completed with no penalised infraction and no off-route share. Efficiency:
ego speed / mean speed of the moving vehicles within `EFFICIENCY_RADIUS` at a checkpoint
every `CHECKPOINT_SECONDS`. Comfort: share of `COMFORT_SEGMENT_SECONDS` segments whose
acceleration, jerk, yaw rate and yaw acceleration stay inside nuPlan's comfort bounds.

nuPlan closed-loop score (CLS; CLS-R on reactive traffic, CLS-NR on replayed agents), x 100:
multipliers {no at-fault collision: 0 with a vehicle or vulnerable road user, 0.5 for one
static object, 0 for two; drivable-area compliance 0/1; driving-direction compliance 1 / 0.5 /
0 for < 2 / < 6 / >= 6 m driven backwards along the lanes within 1 s; making progress: progress
ratio >= 0.2} x (5 progress ratio + 5 TTC within bound + 4 speed-limit compliance + 2 comfort)
/ 16. Progress ratio = progress / max(reference, 10 m), the reference being the route's length
unless given (e.g. the expert's progress on the same route). Speed-limit compliance = 1 -
integral of the excess speed / (2.23 m/s x duration).

Every mean of `summarise` carries a percentile bootstrap 95% interval over routes (seeded,
`sim.bootstrap`; `Estimate`, `bootstrap` and `bootstrap_ratio` are re-exported here).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from momworld.data.schema import AgentIndex, AgentType
from momworld.metrics.closed_loop import (INFRACTION_PENALTIES, Infraction, RouteRecord,
                                          comfort, efficiency, route_score, success_rate)
from momworld.metrics.pdm.comfort import ComfortBounds, ComfortProfiles
from momworld.sim.bootstrap import Estimate, bootstrap, bootstrap_ratio, finite
from momworld.sim.drive_log import DriveLog, Termination
from momworld.sim.infractions import (COLLISIONS, Event, EventKind, InfractionConfig,
                                      detect_infractions, off_route_distance, speeding_stats,
                                      ttc_violations, wrong_way_distance)
from momworld.sim.log_geometry import DriveGeometry, drive_geometry

__all__ = ["BENCH2DRIVE_ABILITIES", "DriveScore", "Estimate", "NuPlanScore", "bootstrap", "bootstrap_ratio",
           "comfort_failures", "driving_direction_score", "nuplan_comfort_profiles", "nuplan_score",
           "paired_gap", "route_record",
           "score_drive", "step_comfort", "summarise"]

CHECKPOINT_SECONDS = 2.0
EFFICIENCY_RADIUS = 50.0
MOVING_SPEED = 0.1
COMFORT_SEGMENT_SECONDS = 2.0
MAX_OVERSPEED = 2.23  # m/s, nuPlan's speed-limit compliance scale
MIN_PROGRESS_RATIO = 0.2
MIN_REFERENCE_PROGRESS = 10.0
NUPLAN_WEIGHTS = {"progress": 5.0, "ttc": 5.0, "speed_limit": 4.0, "comfort": 2.0}
COMFORT_BOUNDS = ("lon_accel", "lat_accel", "jerk", "lon_jerk", "yaw_rate", "yaw_accel")
# Bench2Drive's ability groups a static route can test, from the route tags (overtaking and
# emergency braking need scripted events, which static routes do not have)
BENCH2DRIVE_ABILITIES = {"merging": ("merging", "lane_change"),
                         "give_way": ("give_way", "unprotected_left"),
                         "traffic_signs": ("traffic_light",)}

_B2D = {EventKind.COLLISION_PEDESTRIAN: Infraction.COLLISION_PEDESTRIAN,
        EventKind.COLLISION_VEHICLE: Infraction.COLLISION_VEHICLE,
        EventKind.COLLISION_LAYOUT: Infraction.COLLISION_LAYOUT,
        EventKind.OFF_ROAD: Infraction.COLLISION_LAYOUT,
        EventKind.RED_LIGHT: Infraction.RED_LIGHT,
        EventKind.BLOCKED: Infraction.SCENARIO_TIMEOUT}


def _counts(events: Sequence[Event]) -> dict[Infraction, int]:
    out: dict[Infraction, int] = {}
    for e in events:
        if e.kind in _B2D and (e.at_fault or e.kind not in COLLISIONS):
            out[_B2D[e.kind]] = out.get(_B2D[e.kind], 0) + 1
    return out


def nuplan_comfort_profiles(heading: np.ndarray, speed: np.ndarray, dt: float
                            ) -> ComfortProfiles:
    """Comfort signals of a driven track (S,) the way nuPlan's closed-loop metrics extract
    them (nuplan-devkit `metrics/utils/state_extractors.py`, sampled at 10 Hz): longitudinal
    acceleration (here the step difference of the speed), lateral acceleration (speed x the
    step yaw rate) and the acceleration magnitude, each smoothed by a Savitzky-Golay filter
    (window 8, order 2); jerk and longitudinal jerk: the first derivative of the smoothed
    magnitude / longitudinal acceleration, window 15, order 2; yaw rate and yaw acceleration:
    first (order 2) and second (order 3) derivative of the unwrapped heading, window 5. The
    open-loop PDM comfort (`metrics.pdm.comfort_profiles`, NAVSIM's 4 s plans) differentiates
    the speed itself and the jerk over a window of 8: on a 10 Hz drive that reads a step of
    3 m/s^2 in acceleration as 4.6 m/s^3 of jerk, where nuPlan reads 3.0."""
    from scipy.signal import savgol_filter

    def sg(x: np.ndarray, window: int, order: int, deriv: int = 0) -> np.ndarray:
        window = min(window, x.shape[-1])
        return savgol_filter(x, window, min(order, window - 1), deriv=deriv, delta=dt,
                             axis=-1, mode="interp")

    yaw = np.unwrap(heading, axis=-1)
    step = lambda x: np.concatenate([np.zeros_like(x[..., :1]), np.diff(x, axis=-1) / dt], -1)
    lon, lat = step(speed), speed * step(yaw)
    lon_s, lat_s, mag_s = sg(lon, 8, 2), sg(lat, 8, 2), sg(np.hypot(lon, lat), 8, 2)
    return ComfortProfiles(lon_s, lat_s, sg(mag_s, 15, 2, 1), sg(lon_s, 15, 2, 1),
                           sg(yaw, 5, 2, 1), sg(yaw, 5, 3, 2))


def comfort_failures(geo: DriveGeometry, dt: float, bounds: ComfortBounds = ComfortBounds()
                     ) -> dict[str, np.ndarray]:
    """(S,) bool per nuPlan comfort bound: the steps outside it (`nuplan_comfort_profiles`)."""
    if geo.num_steps < 2:
        return {name: np.zeros(geo.num_steps, bool) for name in COMFORT_BOUNDS}
    p = nuplan_comfort_profiles(geo.poses[:, 2], geo.speed, dt)
    return {"lon_accel": (p.lon_accel <= bounds.min_lon_accel)
            | (p.lon_accel >= bounds.max_lon_accel),
            "lat_accel": np.abs(p.lat_accel) >= bounds.max_abs_lat_accel,
            "jerk": np.abs(p.jerk) >= bounds.max_abs_jerk,
            "lon_jerk": np.abs(p.lon_jerk) >= bounds.max_abs_lon_jerk,
            "yaw_rate": np.abs(p.yaw_rate) >= bounds.max_abs_yaw_rate,
            "yaw_accel": np.abs(p.yaw_accel) >= bounds.max_abs_yaw_accel}


def step_comfort(geo: DriveGeometry, dt: float, bounds: ComfortBounds = ComfortBounds()
                 ) -> np.ndarray:
    """(S,) bool: each step inside all of nuPlan's comfort bounds (`comfort_failures`)."""
    fails = comfort_failures(geo, dt, bounds)
    return ~np.any(np.stack(list(fails.values())), 0)


def _efficiency_checkpoints(log: DriveLog, geo: DriveGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Ego speed and mean speed of moving vehicles within the radius, (K,) each."""
    every = max(int(round(CHECKPOINT_SECONDS / log.scene.dt)), 1)
    steps = np.arange(every, geo.num_steps, every)
    agents = log.scene.agents
    st = agents.states[steps]  # (K, A, 7)
    speed = np.hypot(st[..., AgentIndex.VX], st[..., AgentIndex.VY])
    near = np.linalg.norm(st[..., :2] - geo.poses[steps, None, :2], axis=-1) <= EFFICIENCY_RADIUS
    vehicle = agents.types == int(AgentType.VEHICLE)
    use = agents.valid[steps] & near & vehicle[None] & (speed > MOVING_SPEED)
    count = use.sum(-1)
    traffic = np.where(count > 0, (speed * use).sum(-1) / np.maximum(count, 1), 0.0)
    return geo.speed[steps], traffic


def route_record(log: DriveLog, events: Sequence[Event], geo: DriveGeometry,
                 tags: Sequence[str] = (), cfg: InfractionConfig = InfractionConfig()
                 ) -> RouteRecord:
    """The Bench2Drive record of one drive (see the module docstring)."""
    off = off_route_distance(log, geo, cfg) + wrong_way_distance(log, geo, cfg)
    ego_speed, traffic_speed = _efficiency_checkpoints(log, geo)
    seg = max(int(round(COMFORT_SEGMENT_SECONDS / log.scene.dt)), 1)
    ok = step_comfort(geo, log.scene.dt)
    n_seg = max(len(ok) // seg, 1)
    comfortable = np.array([ok[k * seg:(k + 1) * seg].all() for k in range(n_seg)], bool)
    driven = float(np.linalg.norm(np.diff(geo.poses[:, :2], axis=0), axis=1).sum())
    completion = 100.0 if log.termination == Termination.COMPLETED else log.completion
    return RouteRecord(completion, min(100.0 * off / log.route_length, 100.0),
                       _counts(events), ego_speed, traffic_speed, comfortable,
                       frozenset(tags), driven / 1000.0)


@dataclass(frozen=True)
class NuPlanScore:
    """nuPlan closed-loop sub-scores (each in [0, 1]) and the score (x 100)."""

    no_at_fault_collisions: float
    drivable_area_compliance: float
    driving_direction_compliance: float
    making_progress: float
    progress: float
    ttc: float
    speed_limit: float
    comfort: float

    @property
    def multiplier(self) -> float:
        return (self.no_at_fault_collisions * self.drivable_area_compliance
                * self.driving_direction_compliance * self.making_progress)

    @property
    def score(self) -> float:
        w = NUPLAN_WEIGHTS
        weighted = (w["progress"] * self.progress + w["ttc"] * self.ttc
                    + w["speed_limit"] * self.speed_limit + w["comfort"] * self.comfort)
        return 100.0 * self.multiplier * weighted / sum(w.values())


def driving_direction_score(geo: DriveGeometry, dt: float, horizon: float = 1.0,
                            min_speed: float = InfractionConfig().wrong_way_speed) -> float:
    """1 / 0.5 / 0 for at most 2 / 6 / more metres driven backwards along the lanes in any
    `horizon`-second window."""
    back = geo.backward_speed(min_speed) * dt  # (S,) m
    n = max(int(round(horizon / dt)), 1)
    window = np.convolve(back, np.ones(n + 1), "full")[:len(back)] if len(back) else back
    worst = float(window.max()) if len(window) else 0.0
    return 1.0 if worst < 2.0 else 0.5 if worst < 6.0 else 0.0


def _collision_multiplier(events: Sequence[Event]) -> float:
    at_fault = [e for e in events if e.kind in COLLISIONS and e.at_fault]
    vru = sum(e.other_type in ("pedestrian", "bicycle") for e in at_fault)
    objects = sum(e.other_type == "static" for e in at_fault)
    vehicles = len(at_fault) - vru - objects
    return (max(0.0, 1.0 - vru) * max(0.0, 1.0 - vehicles)
            * max(0.0, 1.0 - objects / 2.0))


def nuplan_score(log: DriveLog, events: Sequence[Event], geo: DriveGeometry,
                 reference_progress: float | None = None) -> NuPlanScore:
    """The nuPlan closed-loop sub-scores of one drive (see the module docstring)."""
    dt = log.scene.dt
    reference = max(reference_progress if reference_progress is not None
                    else log.route_length, MIN_REFERENCE_PROGRESS)
    ratio = float(np.clip((log.progress[-1] - log.progress[0]) / reference, 0.0, 1.0))
    duration = (geo.num_steps - 1) * dt
    over = speeding_stats(log, geo)["over"]
    loss = over.sum() * dt / (MAX_OVERSPEED * duration) if duration > 0 else 0.0
    return NuPlanScore(
        no_at_fault_collisions=_collision_multiplier(events),
        drivable_area_compliance=0.0 if any(e.kind == EventKind.OFF_ROAD for e in events)
        else 1.0,
        driving_direction_compliance=driving_direction_score(geo, dt),
        making_progress=float(ratio >= MIN_PROGRESS_RATIO),
        progress=ratio, ttc=0.0 if ttc_violations(log, geo).any() else 1.0,
        speed_limit=float(max(0.0, 1.0 - loss)),
        comfort=float(step_comfort(geo, dt).all()))


@dataclass
class DriveScore:
    """Every number of one driven route; `record` is its Bench2Drive `RouteRecord`."""

    route_id: str
    planner: str
    traffic: str
    termination: str
    reason: str
    tags: tuple[str, ...]
    completion: float
    off_route: float
    penalty: float
    driving_score: float
    success: bool
    driven_km: float
    duration: float
    infractions: dict[str, int]
    events: list[dict]
    nuplan: NuPlanScore
    record: RouteRecord = field(repr=False)
    comfort_outside: dict[str, float] = field(default_factory=dict)  # % of steps, per bound

    def to_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k not in ("record", "nuplan")}
        out["tags"] = list(self.tags)
        out["efficiency"] = efficiency([self.record])
        out["comfort"] = comfort([self.record])
        out["nuplan"] = asdict(self.nuplan) | {"multiplier": self.nuplan.multiplier,
                                               "score": self.nuplan.score}
        return finite(out)


def score_drive(log: DriveLog, tags: Sequence[str] = (), reference_progress: float | None = None,
                cfg: InfractionConfig = InfractionConfig(), geo: DriveGeometry | None = None
                ) -> DriveScore:
    """Events, Bench2Drive record and nuPlan score of one drive; `tags` are its route's
    abilities (default `log.extra['tags']`); geo: its `drive_geometry` when already built."""
    geo = geo or drive_geometry(log.scene)
    events = detect_infractions(log, geo, cfg)
    tags = tuple(tags) or tuple(log.extra.get("tags", ()))
    record = route_record(log, events, geo, tags, cfg)
    return DriveScore(
        log.route_id, log.planner, log.traffic, log.termination.value, log.reason, tags,
        record.completion, record.off_route, _penalty(record), route_score(record),
        success_rate([record]) == 100.0, record.driven_km,
        round((log.scene.num_steps - 1) * log.scene.dt, 6),
        {k.value: n for k, n in record.infractions.items()}, [e.to_dict() for e in events],
        nuplan_score(log, events, geo, reference_progress), record,
        {k: 100.0 * float(v.mean()) if v.size else 0.0
         for k, v in comfort_failures(geo, log.scene.dt).items()})


def _penalty(record: RouteRecord) -> float:
    """Product of penalty ** count of the record's infractions."""
    return float(np.prod([INFRACTION_PENALTIES[k] ** n for k, n in record.infractions.items()]))


def _route_terms(s: DriveScore) -> dict[str, tuple[float, float]]:
    """(numerator, denominator) of each summary metric for one route."""
    r = s.record
    keep = r.traffic_speed > 0
    terms = {
        "driving_score": (s.driving_score, 1.0), "route_completion": (s.completion, 1.0),
        "success_rate": (100.0 * s.success, 1.0),
        "efficiency": (100.0 * float((r.ego_speed[keep] / r.traffic_speed[keep]).sum()),
                       float(keep.sum())),
        "comfort": (100.0 * float(r.comfortable.sum()), float(r.comfortable.size)),
        "infractions_per_km": (float(sum(r.infractions.values())), r.driven_km),
        "nuplan_score": (s.nuplan.score, 1.0),
    }
    for kind in Infraction:
        terms[f"per_km.{kind.value}"] = (float(r.infractions.get(kind, 0)), r.driven_km)
    for name in NuPlanScore.__dataclass_fields__:
        terms[f"nuplan.{name}"] = (float(getattr(s.nuplan, name)), 1.0)
    return terms


def summarise(scores: Sequence[DriveScore], samples: int = 1000, seed: int = 0
              ) -> dict[str, Estimate]:
    """Means over routes with bootstrap intervals: Bench2Drive (driving_score,
    route_completion, success_rate, efficiency, comfort, infractions_per_km and per_km.<kind>,
    ability.<tag> = success rate of the routes with that tag, b2d.<group> = the same over the
    routes with any tag of a Bench2Drive ability group) and nuPlan (nuplan_score,
    nuplan.<sub-score>). Pooled metrics (efficiency, comfort, per km) are ratios of sums over
    routes, as `metrics.closed_loop` defines them."""
    scores = list(scores)
    terms = [_route_terms(s) for s in scores]
    out = {}
    for name in (terms[0] if terms else _route_terms_names()):
        num = np.array([t[name][0] for t in terms])
        den = np.array([t[name][1] for t in terms])
        out[name] = bootstrap_ratio(num, den, samples, seed)
    for tag in sorted({t for s in scores for t in s.tags}):
        sub = [s for s in scores if tag in s.tags]
        out[f"ability.{tag}"] = bootstrap_ratio(np.array([100.0 * s.success for s in sub]),
                                                np.ones(len(sub)), samples, seed)
    for group, tags in BENCH2DRIVE_ABILITIES.items():
        sub = [s for s in scores if set(tags) & set(s.tags)]
        if sub:
            out[f"b2d.{group}"] = bootstrap_ratio(np.array([100.0 * s.success for s in sub]),
                                                  np.ones(len(sub)), samples, seed)
    return out


def _route_terms_names() -> list[str]:
    names = ["driving_score", "route_completion", "success_rate", "efficiency", "comfort",
             "infractions_per_km", "nuplan_score"]
    names += [f"per_km.{k.value}" for k in Infraction]
    return names + [f"nuplan.{n}" for n in NuPlanScore.__dataclass_fields__]


def _value(score: DriveScore, key: str) -> float:
    if key == "nuplan_score":
        return score.nuplan.score
    if key == "success":
        return 100.0 * score.success
    return float(getattr(score, key))


def paired_gap(a: Sequence[DriveScore], b: Sequence[DriveScore], key: str = "driving_score",
               samples: int = 1000, seed: int = 0) -> Estimate:
    """Mean over the routes driven in both runs of `key` in `a` minus `key` in `b` (paired by
    route id), with a bootstrap interval over those routes; e.g. reactive minus replay traffic.
    key: a `DriveScore` field (driving_score, completion, ...), `success` or `nuplan_score`."""
    b_by_id = {s.route_id: s for s in b}
    diffs = np.array([_value(s, key) - _value(b_by_id[s.route_id], key) for s in a
                      if s.route_id in b_by_id])
    return bootstrap_ratio(diffs, np.ones(len(diffs)), samples, seed)
