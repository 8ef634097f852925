"""Hard scenes of the built-in world (a navhard-like split), chosen by rules on the expert's
logged future and the map, never by any planner's errors.

Rules, over the log steps from the planning time t to the sample's last waypoint:
  braking        the expert's speed drops faster than `brake_decel` (3 m/s^2) over some
                 `brake_window` (0.5 s) stretch: a hard brake.
  junction_turn  the expert's heading changes by more than `turn_deg` (30 deg) and one of its
                 waypoints lies on a junction connector of the route.
  lane_change    two of its waypoints lie on different lanes of the same road edge.
  yield          it drives at least `yield_from` (4 m/s) in the first second, then slows to
                 `yield_to` (2 m/s) or less, while no connector of its route shows red or
                 yellow: it gives way to another road user, not to a signal.
  hard           any of the four.
`turning` (heading change > 30 deg, the Turning-nuScenes analogue) is the dataset's own rule.

Glossary: S samples, T waypoints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momworld.data.geometry import wrap_angle
from momworld.data.route import locate_on_route, route_stages
from momworld.data.schema import EgoIndex, LightState, Scene

__all__ = ["HARD_PARTS", "SUBSETS", "SubsetRules", "sample_flags", "sample_subsets"]

HARD_PARTS = ("braking", "junction_turn", "lane_change", "yield")
SUBSETS = ("turning",) + HARD_PARTS + ("hard",)


@dataclass(frozen=True)
class SubsetRules:
    """Thresholds of the rules in the module docstring."""

    brake_decel: float = 3.0  # m/s^2
    brake_window: float = 0.5  # s
    turn_deg: float = 30.0
    yield_from: float = 4.0  # m/s
    yield_to: float = 2.0  # m/s
    yield_lead: float = 1.0  # s


def _speed(scene: Scene, steps: np.ndarray) -> np.ndarray:
    st = scene.ego.states[steps]
    return np.hypot(st[:, EgoIndex.VX], st[:, EgoIndex.VY])


def _located(scene: Scene, waypoint_steps: np.ndarray) -> tuple[list[str], list[int]]:
    """Route element ids and stages of the waypoints that lie on the route."""
    stages = route_stages(scene.route, scene.map)
    ids, where = [], []
    for k in waypoint_steps:
        e, _ = locate_on_route(scene.route, scene.map, scene.ego.states[k, :2])
        if e >= 0:
            ids.append(scene.route[e])
            where.append(int(stages[e]))
    return ids, where


def sample_flags(scene: Scene, t: int, waypoint_steps: np.ndarray,
                 rules: SubsetRules = SubsetRules()) -> dict[str, bool]:
    """The rules of the module docstring for the sample at log step t with waypoints at log
    steps `waypoint_steps` (T,)."""
    dt = scene.dt
    window = np.arange(t, int(waypoint_steps[-1]) + 1)
    speed = _speed(scene, window)
    n = max(1, int(round(rules.brake_window / dt)))
    decel = (speed[:-n] - speed[n:]) / (n * dt) if len(speed) > n else np.zeros(0)
    braking = bool(decel.max(initial=0.0) > rules.brake_decel)

    heading = scene.ego.states[:, EgoIndex.HEADING]
    turned = np.abs(wrap_angle(heading[waypoint_steps] - heading[t])).max(initial=0.0)
    ids, stages = _located(scene, np.concatenate([[t], waypoint_steps]))
    connectors = {c.id for c in scene.map.connectors}
    junction_turn = bool(turned > np.deg2rad(rules.turn_deg)) and any(i in connectors for i in ids)
    lanes: dict[int, str] = {}
    lane_change = False
    for element, stage in zip(ids, stages):
        if element in connectors:
            continue
        lane_change |= lanes.setdefault(stage, element) != element

    lead = speed[: int(round(rules.yield_lead / dt)) + 1]
    route_conns = [j for j, c in enumerate(scene.map.connectors) if c.id in set(scene.route)]
    lights = scene.light_states[np.ix_(window, route_conns)] if route_conns else np.zeros((1, 0))
    signal = bool(np.isin(lights, (int(LightState.RED), int(LightState.YELLOW))).any())
    yielding = bool(lead.max() >= rules.yield_from and speed.min() <= rules.yield_to
                    and not signal)
    flags = {"braking": braking, "junction_turn": junction_turn, "lane_change": bool(lane_change),
             "yield": yielding}
    flags["hard"] = any(flags.values())
    return flags


def sample_subsets(dataset, rules: SubsetRules = SubsetRules()) -> dict[str, np.ndarray]:
    """name -> (S,) bool over the samples of a `MomWorldDataset` in its order, for `SUBSETS`."""
    rows = []
    for i in range(len(dataset)):
        scene_index, t = dataset.sample_key(i)
        flags = sample_flags(dataset.scene(scene_index), t, dataset.waypoint_steps(i), rules)
        flags["turning"] = dataset.turning(i, rules.turn_deg)
        rows.append(flags)
    return {name: np.array([r[name] for r in rows], bool) for name in SUBSETS}
