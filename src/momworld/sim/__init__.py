"""Closed-loop driving in SUMO: routes, the simulation loop, infractions and driving scores."""

from momworld.sim.drive_log import DriveLog, Termination

__all__ = ["DriveLog", "Termination"]
