"""What one closed-loop drive leaves behind: the logged episode and the facts infraction
checks need that a `Scene` does not carry.

The episode itself is a `Scene` in the dataset's own schema (global frame, box centres,
radians, 10 Hz): the ego track is the ego as it was actually driven (by the planner through
the controller, or by SUMO for the expert), agents and light states as the simulation had them,
and `scene.route` the planned route (lanes and connectors from the navigation destination,
never the lanes the ego happened to drive). Infraction checks are functions of a `DriveLog`.

Glossary: S simulation steps, K planner calls.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from momworld.data.schema import Scene

__all__ = ["DriveLog", "Termination"]


class Termination(str, Enum):
    """Why a drive ended."""

    COMPLETED = "completed"        # reached the destination
    TIME_LIMIT = "time_limit"      # the route's time limit ran out
    BLOCKED = "blocked"            # no progress for the blocked window (scenario timeout)
    OFF_ROAD = "off_road"          # left the drivable area (ended before SUMO sees it)
    OFF_ROUTE = "off_route"        # too far from the planned route
    PLANNER_ERROR = "planner_error"  # the planner raised or returned a non-finite plan
    SIM_ERROR = "sim_error"        # the simulator refused a step


@dataclass
class DriveLog:
    """One driven route.

    scene:            the episode, S steps at `scene.dt` (see module docstring).
    route_id:         id of the route in its route set.
    planner:          planner name (`momworld`, `base`, `pdm-closed`, `constant-velocity`,
                      `expert`, ...).
    traffic:          `reactive` or `replay`.
    route_length:     metres of the planned route from the start pose to the destination.
    progress:         (S,) float64 metres along the planned route reached at each step
                      (monotone non-decreasing).
    ego_element:      (S,) int64 index into `scene.route` of the element the ego's centre
                      is on at each step, -1 when it is on no route element.
    planner_times:    (K,) float64 simulation seconds of the planner calls.
    planner_latency:  (K,) float64 wall seconds each call took.
    termination:      why the drive ended; `reason` says more in words (e.g. the error).
    wall_seconds:     wall time of the whole drive.
    extra:            anything else worth keeping (scripted events, seeds, ...).
    """

    scene: Scene
    route_id: str
    planner: str
    traffic: str
    route_length: float
    progress: np.ndarray
    ego_element: np.ndarray
    planner_times: np.ndarray
    planner_latency: np.ndarray
    termination: Termination
    reason: str = ""
    wall_seconds: float = 0.0
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        steps = self.scene.num_steps
        for name in ("progress", "ego_element"):
            arr = getattr(self, name)
            if arr.shape != (steps,):
                raise ValueError(f"DriveLog.{name}: expected ({steps},), got {arr.shape}")
        if self.planner_times.shape != self.planner_latency.shape:
            raise ValueError("DriveLog.planner_times/planner_latency: shapes differ")
        if self.route_length <= 0:
            raise ValueError("DriveLog.route_length: must be positive")
        if steps > 1 and bool((np.diff(self.progress) < -1e-9).any()):
            raise ValueError("DriveLog.progress: must be non-decreasing")

    @property
    def times(self) -> np.ndarray:  # (S,) seconds since the start of the drive
        return np.arange(self.scene.num_steps) * self.scene.dt

    @property
    def completion(self) -> float:
        """Route completion in percent [0, 100]."""
        return float(np.clip(100.0 * self.progress[-1] / self.route_length, 0.0, 100.0))
