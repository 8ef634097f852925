"""Closed-loop driving in SUMO: routes, the simulation loop, infractions and driving scores."""

from momworld.sim.drive_log import DriveLog, Termination
from momworld.sim.routes import (DEFAULT_ROUTE_SET, Route, RouteError, RouteSet, load_route_set,
                                 validate_route, validate_route_set)

__all__ = ["DEFAULT_ROUTE_SET", "DriveLog", "Route", "RouteError", "RouteSet", "Termination",
           "load_route_set", "validate_route", "validate_route_set"]
