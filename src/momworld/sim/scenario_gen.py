"""Placing adversarial events on a route set, deterministically: the frozen `sumo-adversarial-v1`
is this placement on `sumo-routes-v1` with seed 13.

Rules: the event types take turns over the routes (lead_brake, cut_in, red_light_runner,
stopped_vehicle); a type a route cannot host gives its turn to the next one (cut_in needs two
or more lanes on the start edge, red_light_runner a `traffic_light` tag). Every route gets one
event; its trigger time or distance and its parameters are drawn from a generator seeded by
(seed, route index):
  lead_brake        time U(6, 18) s, decel U(6, 8) m/s^2
  cut_in            time U(6, 18) s, time_gap U(0.8, 1.2) s
  red_light_runner  distance 0 (armed from the start, placed at the first signal that allows
                    it), retry = the route's time limit
  stopped_vehicle   distance U(40, min(200, length / 2)) m of progress, 40 m ahead

pedestrian_crossing events need sidewalks and crossings, which the networks of
`sumo-routes-v1` do not have: the frozen set holds none (add them by hand for a `--pedestrians`
world).

`python -m momworld.sim.scenario_gen [OUT.json]` rebuilds the file next to the route sets.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from momworld.sim.routes import DEFAULT_ROUTE_SET, load_route_set, read_net
from momworld.sim.scenarios import SCENARIO_FOLDER, EventType, ScenarioEvent, ScenarioSet

__all__ = ["ADVERSARIAL_SET", "place_events", "save_scenario_set"]

ADVERSARIAL_SET = "sumo-adversarial-v1"
ORDER = (EventType.LEAD_BRAKE, EventType.CUT_IN, EventType.RED_LIGHT_RUNNER,
         EventType.STOPPED_VEHICLE)


def _can_host(kind: EventType, route, lanes: int) -> bool:
    if kind is EventType.CUT_IN:
        return lanes >= 2
    if kind is EventType.RED_LIGHT_RUNNER:
        return "traffic_light" in route.tags
    return True


def _event(kind: EventType, route, rng: np.random.Generator) -> ScenarioEvent:
    if kind is EventType.LEAD_BRAKE:
        return ScenarioEvent(kind, "time", round(float(rng.uniform(6, 18)), 1),
                             {"decel": round(float(rng.uniform(6, 8)), 2)})
    if kind is EventType.CUT_IN:
        return ScenarioEvent(kind, "time", round(float(rng.uniform(6, 18)), 1),
                             {"time_gap": round(float(rng.uniform(0.8, 1.2)), 2)})
    if kind is EventType.RED_LIGHT_RUNNER:
        return ScenarioEvent(kind, "distance", 0.0, {"retry": float(route.time_limit)})
    high = max(41.0, min(200.0, route.length / 2))
    return ScenarioEvent(kind, "distance", round(float(rng.uniform(40, high)), 1),
                         {"distance": 40.0})


def place_events(route_set_name: str = DEFAULT_ROUTE_SET, seed: int = 13,
                 name: str = ADVERSARIAL_SET) -> ScenarioSet:
    """One event per route of the route set, by the rules of the module docstring."""
    rs = load_route_set(route_set_name)
    nets: dict[str, object] = {}
    events, turn = {}, 0
    for k, route in enumerate(rs.routes):
        path = str(rs.network_path(route))
        net = nets.setdefault(path, read_net(path))
        lanes = net.getEdge(route.start_edge).getLaneNumber()
        for j in range(len(ORDER)):
            kind = ORDER[(turn + j) % len(ORDER)]
            if _can_host(kind, route, lanes):
                break
        turn = ORDER.index(kind) + 1
        rng = np.random.default_rng([seed, k])
        events[route.route_id] = (_event(kind, route, rng),)
    return ScenarioSet(name, 1, rs.name, events)


def save_scenario_set(scenarios: ScenarioSet, path: str | Path, seed: int = 13) -> Path:
    """Atomic JSON write."""
    path = Path(path)
    data = {"format": "momworld-scenario-set", "version": scenarios.version,
            "name": scenarios.name, "route_set": scenarios.route_set,
            "meta": {"seed": seed, "built_by": "python -m momworld.sim.scenario_gen"},
            "events": {rid: [e.to_dict() for e in evs] for rid, evs in scenarios.events.items()}}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)
    return path


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else SCENARIO_FOLDER / f"{ADVERSARIAL_SET}.json"
    print(save_scenario_set(place_events(), out))
