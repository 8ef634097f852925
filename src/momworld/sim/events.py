"""What the infraction checks report: an `Event` per infraction, their kinds, and the
thresholds of the checks (`InfractionConfig`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from enum import Enum

import numpy as np

from momworld.sim.drive_log import DriveLog

__all__ = ["COLLISIONS", "DEFAULT_CONFIG", "Event", "EventKind", "InfractionConfig",
           "make_event", "true_runs"]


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


def true_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in a (S,) mask."""
    padded = np.r_[False, mask.astype(bool), False]
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def make_event(log: DriveLog, kind: EventKind, step: int, **kw) -> Event:
    return Event(kind, int(step), round(float(step * log.scene.dt), 6), **kw)
