"""Closed-loop driving in SUMO: routes, the simulation loop, infractions and driving scores."""

from momworld.sim.drive_log import DriveLog, Termination
from momworld.sim.infractions import Event, EventKind, InfractionConfig, detect_infractions
from momworld.sim.routes import (DEFAULT_ROUTE_SET, Route, RouteError, RouteSet, load_route_set,
                                 validate_route, validate_route_set)
from momworld.sim.scores import DriveScore, Estimate, NuPlanScore, score_drive, summarise

__all__ = ["DEFAULT_ROUTE_SET", "DriveLog", "DriveScore", "Estimate", "Event", "EventKind",
           "InfractionConfig", "NuPlanScore", "Route", "RouteError", "RouteSet", "Termination",
           "build_default_route_set", "detect_infractions", "load_route_set", "make_routes",
           "route_tags", "score_drive", "summarise", "validate_route", "validate_route_set"]

_LAZY = {"build_default_route_set", "make_routes", "route_tags"}
# the closed loop (SUMO, torch) is imported on first use too
_LOOP = {"Simulation": "simulation", "SimConfig": "simulation", "EgoState": "simulation",
         "EgoController": "controller", "LiveObserver": "observe", "DrivePlanner": "planners",
         "PlannerSpec": "planners", "make_planner": "planners", "DriveConfig": "drive",
         "drive_route": "drive", "expert_log": "drive", "DriveRequest": "runner",
         "run_drives": "runner", "load_drive_log": "log_io", "save_drive_log": "log_io",
         "render_drive_clip": "clip"}
__all__ += sorted(_LOOP)


def __getattr__(name: str):
    # route generation is imported on first use, so `python -m momworld.sim.route_gen` runs
    # the module without it being imported twice
    if name in _LAZY:
        from momworld.sim import route_gen

        return getattr(route_gen, name)
    if name in _LOOP:
        import importlib

        return getattr(importlib.import_module(f"momworld.sim.{_LOOP[name]}"), name)
    raise AttributeError(f"module 'momworld.sim' has no attribute {name!r}")
