"""Traffic demand: background trips from SUMO's `randomTrips.py`, and the ego's route.

`--density` is randomTrips' `--insertion-density`: new vehicles per hour per kilometre of
lane. Pedestrians (where the network has sidewalks) come from `randomTrips.py --pedestrians`
and bicycles from `--vehicle-class bicycle`, each at a fraction of the car density.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.sumo.mapping import SumoMap

__all__ = ["CAR_TYPE", "CAR_TYPE_ATTRIBUTES", "NoRouteError",
           "TrafficConfig", "choose_ego_route", "random_trips", "write_trips"]


# the cars' vType (`CAR_TYPE`, the ego's too): a lane change moves sideways at no more than
# a fifth of the forward speed (SUMO's default allows 1 m/s even when nearly standing: a crab)
CAR_TYPE = "veh_passenger"
CAR_TYPE_ATTRIBUTES = 'lcMaxSpeedLatStanding="0" lcMaxSpeedLatFactor="0.2"'


class NoRouteError(ValueError):
    """The network has no route a passenger car can drive."""


@dataclass(frozen=True)
class TrafficConfig:
    """density: cars per hour per km of lane; pedestrians/bicycles: their density as a fraction
    of the car density (pedestrians only where the network has sidewalks); prefill: at time 0
    the network already holds the cars of this many seconds of demand, on random edges at
    random positions (an empty network takes minutes of simulation to fill up; 0: none)."""

    density: float = 400.0
    pedestrians: bool = False
    pedestrian_fraction: float = 0.5
    bicycle_fraction: float = 0.05
    fringe_factor: float = 5.0
    prefill: float = 75.0


def _random_trips_module():
    import sumo

    tools = os.path.join(sumo.SUMO_HOME, "tools")
    if tools not in sys.path:
        sys.path.append(tools)
    import randomTrips  # noqa: PLC0415  (SUMO's own tool, importable once tools is on the path)

    return randomTrips


# networks randomTrips has read in this process, by (path, size, mtime): it reads the whole
# network for every call (three a scene), never changes it, and the trips come out the same
_NETS: dict[tuple, object] = {}
_NETS_KEPT = 2


@contextlib.contextmanager
def _network_read_once(module, net_file: str | Path):
    """While randomTrips runs, its reading of `net_file` (plain `readNet(path)`) is served from
    `_NETS`, read on the first call."""
    stat = os.stat(net_file)
    key = (os.path.abspath(net_file), stat.st_size, stat.st_mtime_ns)
    net_module = module.sumolib.net
    read = net_module.readNet

    def read_once(filename, **others):
        if others or os.path.abspath(filename) != key[0]:
            return read(filename, **others)
        if key not in _NETS:
            while len(_NETS) >= _NETS_KEPT:
                _NETS.pop(next(iter(_NETS)))
            _NETS[key] = read(filename)
        return _NETS[key]

    net_module.readNet = read_once
    try:
        yield
    finally:
        net_module.readNet = read


def random_trips(net_file: str | Path, out_file: str | Path, seed: int, end: float,
                 density: float, extra: list[str]) -> None:
    """Run `randomTrips.py` in this process (its console output is swallowed). Trips are not
    validated by duarouter: SUMO routes each at departure and drops unroutable ones."""
    module = _random_trips_module()
    args = ["-n", str(net_file), "-o", str(out_file), "-b", "0", "-e", f"{end:.1f}",
            "--insertion-density", f"{density:.3f}", "--seed", str(seed),
            "--no-validate"] + extra  # SUMO routes the trips itself (no duarouter, no stray files)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()), \
            _network_read_once(module, net_file):
        module.main(module.get_options(args))


def write_trips(net_file: str | Path, work_dir: str | Path, seed: int, end: float,
                config: TrafficConfig, has_sidewalks: bool) -> list[Path]:
    """Trip files for one scene (cars, bicycles, pedestrians), deterministic in `seed`."""
    work_dir = Path(work_dir)
    cars = work_dir / "cars.trips.xml"
    common = ["--fringe-factor", f"{config.fringe_factor}", "--min-distance", "150",
              "--trip-attributes", f'departLane="best" departSpeed="max" {CAR_TYPE_ATTRIBUTES}']
    random_trips(net_file, cars, seed, end, config.density,
                 common + ["--prefix", "veh", "--vehicle-class", "passenger"])
    files = [cars]
    if config.prefill > 0:  # the cars that would be driving at time 0, inserted at once
        initial = work_dir / "initial.trips.xml"
        random_trips(net_file, initial, seed + 3, 1.0, config.density * config.prefill,
                     ["--fringe-factor", "1", "--min-distance", "150", "--random-departpos",
                      "--prefix", "init", "--vehicle-class", "passenger", "--trip-attributes",
                      f'departLane="random" departSpeed="random" {CAR_TYPE_ATTRIBUTES}'])
        files.append(initial)
    if config.bicycle_fraction > 0:
        bikes = work_dir / "bikes.trips.xml"
        random_trips(net_file, bikes, seed + 1, end, config.density * config.bicycle_fraction,
                     ["--fringe-factor", "2", "--min-distance", "100", "--prefix", "bike",
                      "--vehicle-class", "bicycle", "--trip-attributes", 'departLane="best"'])
        files.append(bikes)
    if config.pedestrians and has_sidewalks:
        peds = work_dir / "peds.trips.xml"
        random_trips(net_file, peds, seed + 2, end, config.density * config.pedestrian_fraction,
                     ["--pedestrians", "--max-distance", "600", "--prefix", "ped"])
        files.append(peds)
    return [f for f in files if f.is_file()]


def _turns_around(path) -> bool:
    """True when the edge path drives back along an edge it just came along."""
    return any(a.getFromNode() is b.getToNode() and a.getToNode() is b.getFromNode()
               for a, b in zip(path[:-1], path[1:]))


def choose_ego_route(sumo_map: SumoMap, rng: np.random.Generator, min_length: float,
                     tries: int = 40) -> list[str]:
    """Edges of a random car route at least `min_length` metres long (else the longest found),
    without a U-turn (a dead end's turnaround is a loop of a metre or two no car could drive).

    Raises `NoRouteError` when no car route of two or more edges exists at all.
    """
    net, edges = sumo_map.net, sumo_map.edges
    if not edges:
        raise NoRouteError("no lane a passenger car may use")
    best: list[str] = []
    best_length = 0.0
    for _ in range(tries):
        start, goal = rng.choice(len(edges), 2, replace=len(edges) < 2)
        if start == goal:
            continue
        path, _cost = net.getShortestPath(net.getEdge(edges[start]), net.getEdge(edges[goal]),
                                          vClass="passenger")
        if not path or _turns_around(path):
            continue
        length = float(sum(e.getLength() for e in path))
        if length > best_length:
            best, best_length = [e.getID() for e in path], length
        if best_length >= min_length:
            break
    if len(best) < 2:
        raise NoRouteError("no route of two or more edges a passenger car can drive")
    return best
