"""A tiny SUMO world for closed-loop tests: a 3 x 2 grid of 120 m blocks (one lane, signals),
light traffic, short warm-up, and a few short routes through a junction."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from momworld.data.sumo.mapping import read_map
from momworld.data.sumo.networks import NetworkSpec, build_network
from momworld.data.sumo.traffic import TrafficConfig
from momworld.sim.drive import DriveConfig
from momworld.sim.planners import DrivePlanner
from momworld.sim.route_gen import make_routes
from momworld.sim.simulation import SimConfig, Simulation

GRID = NetworkSpec("grid-3x2-test", "grid", (
    ("grid", ""), ("grid.x-number", "3"), ("grid.y-number", "2"), ("grid.x-length", "120"),
    ("grid.y-length", "120"), ("grid.attach-length", "60"), ("default.lanenumber", "1"),
    ("default.speed", "13.89"), ("seed", "3"), ("tls.guess.threshold", "10")))
SIM = SimConfig(traffic=TrafficConfig(density=120.0, bicycle_fraction=0.0, prefill=30.0),
                warmup=5.0)
LOOP = DriveConfig()


def tiny_network(folder: Path) -> Path:
    return build_network(GRID, folder)


def tiny_routes(net: Path, count: int = 2, seed: int = 1, time_limit: float | None = None):
    routes = make_routes(net, count, seed, min_length=200.0, max_length=420.0)
    return [replace(r, time_limit=time_limit) if time_limit else r for r in routes]


def simulation(net: Path) -> Simulation:
    return Simulation(read_map(net, net.name), net, SIM)


class PlanFromFunction(DrivePlanner):
    """A scripted planner: `make(ego) -> (T, 3)` plan at 0.5 s waypoints."""

    def __init__(self, name: str, make) -> None:
        self.name, self.make = name, make

    def plan(self, observer, ego):
        return self.make(ego), 0.5


def stopping_planner() -> DrivePlanner:
    return PlanFromFunction("stop", lambda ego: np.zeros((12, 3)))


def nan_planner() -> DrivePlanner:
    return PlanFromFunction("nan", lambda ego: np.full((12, 3), np.nan))


def raising_planner() -> DrivePlanner:
    def fail(ego):
        raise RuntimeError("scripted failure")
    return PlanFromFunction("raise", fail)


def off_road_planner() -> DrivePlanner:
    """Drives at 8 m/s on a tight left circle (radius 6 m): off the lane within a few seconds."""
    def circle(ego):
        t = 0.5 * np.arange(1, 13)
        angle = 8.0 * t / 6.0
        return np.stack([6.0 * np.sin(angle), 6.0 * (1 - np.cos(angle)), angle], -1)
    return PlanFromFunction("off-road", circle)


def nan_on_second_route() -> DrivePlanner:
    """Constant speed, except on routes whose id ends in 1: NaN (a failure mid-run)."""
    return _Picky()


class _Picky(DrivePlanner):
    name = "picky"

    def plan(self, observer, ego):
        if observer.scene_id.endswith("1"):
            return np.full((12, 3), np.nan), 0.5
        t = 0.5 * np.arange(1, 13)
        return np.stack([8.0 * t, 0 * t, 0 * t], -1), 0.5
