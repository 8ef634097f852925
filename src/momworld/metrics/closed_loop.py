"""Closed-loop metrics over route records (Bench2Drive / CARLA leaderboard conventions,
PROTOCOLS.md section 5): driving score, success rate, efficiency, comfort, ability scores."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

__all__ = ["INFRACTION_PENALTIES", "Infraction", "RouteRecord", "ability_scores", "comfort",
           "driving_score", "efficiency", "infractions_per_km", "route_completion",
           "route_score", "success_rate"]


class Infraction(str, Enum):
    COLLISION_PEDESTRIAN = "collision_pedestrian"
    COLLISION_VEHICLE = "collision_vehicle"
    COLLISION_LAYOUT = "collision_layout"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_sign"
    YIELD_EMERGENCY = "yield_emergency"
    SCENARIO_TIMEOUT = "scenario_timeout"


INFRACTION_PENALTIES = {
    Infraction.COLLISION_PEDESTRIAN: 0.50, Infraction.COLLISION_VEHICLE: 0.60,
    Infraction.COLLISION_LAYOUT: 0.65, Infraction.RED_LIGHT: 0.70, Infraction.STOP_SIGN: 0.80,
    Infraction.YIELD_EMERGENCY: 0.70, Infraction.SCENARIO_TIMEOUT: 0.70,
}


@dataclass
class RouteRecord:
    """One driven route.

    completion: route completion in percent [0, 100]; off_route: percent of the route length
    driven off route (removed from completion); infractions: counts per `Infraction`;
    ego_speed, traffic_speed: (K,) m/s at K checkpoints (ego and mean nearby traffic);
    comfortable: (M,) bool per segment (acceleration, yaw rate and jerk within bounds);
    abilities: the abilities this route tests (merging, overtaking, emergency_braking,
    giving_way, traffic_signs); driven_km: kilometres the ego drove (for infractions per km).
    """

    completion: float
    off_route: float = 0.0
    infractions: dict[Infraction, int] = field(default_factory=dict)
    ego_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    traffic_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    comfortable: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    abilities: frozenset[str] = frozenset()
    driven_km: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.completion <= 100.0:
            raise ValueError(f"RouteRecord.completion: {self.completion} is not in [0, 100]")
        if any(n < 0 for n in self.infractions.values()):
            raise ValueError("RouteRecord.infractions: counts must be >= 0")

    @property
    def clean(self) -> bool:
        return not any(self.infractions.values()) and self.off_route == 0.0


def route_score(r: RouteRecord) -> float:
    """(completion - off-route share) x product of penalty ** count, in percent."""
    penalty = float(np.prod([INFRACTION_PENALTIES[k] ** n for k, n in r.infractions.items()]))
    return max(r.completion - r.off_route, 0.0) * penalty


def driving_score(routes: Sequence[RouteRecord]) -> float:
    """Mean over routes of route completion x infraction penalties (percent)."""
    return float(np.mean([route_score(r) for r in routes])) if routes else float("nan")


def route_completion(routes: Sequence[RouteRecord]) -> float:
    """Mean route completion (percent)."""
    return float(np.mean([r.completion for r in routes])) if routes else float("nan")


def infractions_per_km(routes: Sequence[RouteRecord]) -> dict[Infraction, float]:
    """Count of each infraction over all routes divided by the kilometres driven (NaN when
    nothing was driven)."""
    km = float(sum(r.driven_km for r in routes))
    out = {}
    for kind in Infraction:
        n = sum(r.infractions.get(kind, 0) for r in routes)
        out[kind] = n / km if km > 0 else float("nan")
    return out


def success_rate(routes: Sequence[RouteRecord]) -> float:
    """Percent of routes completed (100 %) with no infraction."""
    if not routes:
        return float("nan")
    return 100.0 * float(np.mean([r.completion >= 100.0 and r.clean for r in routes]))


def efficiency(routes: Sequence[RouteRecord]) -> float:
    """100 x mean over all checkpoints of ego speed / mean speed of nearby traffic (checkpoints
    without moving traffic are skipped)."""
    ego = np.concatenate([r.ego_speed for r in routes]) if routes else np.zeros(0)
    traffic = np.concatenate([r.traffic_speed for r in routes]) if routes else np.zeros(0)
    keep = traffic > 0
    return 100.0 * float(np.mean(ego[keep] / traffic[keep])) if keep.any() else float("nan")


def comfort(routes: Sequence[RouteRecord]) -> float:
    """Percent of segments within the comfort bounds, over all routes."""
    seg = np.concatenate([r.comfortable for r in routes]) if routes else np.zeros(0, bool)
    return 100.0 * float(seg.mean()) if seg.size else float("nan")


def ability_scores(routes: Sequence[RouteRecord]) -> dict[str, float]:
    """Success rate (percent) over the routes of each ability."""
    names = sorted({a for r in routes for a in r.abilities})
    return {a: success_rate([r for r in routes if a in r.abilities]) for a in names}
