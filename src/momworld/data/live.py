"""Planner observations from live state: for the closed loop and for your own simulator.

There is no second feature path: the arrays you pass become a one-frame `Scene`, and the
observation is what the dataset's own `encode_observations` makes of it (nearest agents, map
polylines with route and light attributes, ego status, route command), exactly as for a
training sample.

Frames and handedness. Inputs are in one global, right-handed map frame: x and y in metres
(e.g. east and north), headings in radians counter-clockwise from +x, box positions at box
centres, velocities and accelerations as global (x, y) vectors. The observation comes out in
the ego frame of the frame: x forward, y left, headings counter-clockwise from the ego's
heading; so does the plan a planner returns.

Typical use, once per route then once per planner call:

    live = LiveMap.build(map_data, route)  # route: e.g. `planned_route_elements(...)`
    obs = observation_from_arrays(live, ego, agents, agent_types, lights, config.data)
    plan = planner.step(obs, time=t)  # (1, T, 3), ego frame

Glossary: A agents, C connectors (`map.connectors` order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from momworld.data.config import DataConfig
from momworld.data.features import ObservationArrays, encode_observations
from momworld.data.map_features import MapArrays, build_map_arrays_of
from momworld.data.route import locate_on_route
from momworld.data.schema import (AgentIndex, AgentTracks, EgoIndex, EgoTrack, LightState,
                                  MapData, Scene, SceneMetadata, SchemaError)
from momworld.data.sumo.routing import route_commands

__all__ = ["LiveMap", "ego_state", "observation_from_arrays", "route_command",
           "scene_from_arrays"]


@dataclass
class LiveMap:
    """A map and the planned route (ids of lanes and connectors of the navigation route, in
    driving order, see `momworld.data.route`), with the map's polylines prepared once."""

    map: MapData
    route: list[str]
    arrays: MapArrays

    @classmethod
    def build(cls, map_data: MapData, route: list[str]) -> LiveMap:
        known = set(map_data.lane_index) | set(map_data.connector_index)
        unknown = [r for r in route if r not in known]
        if unknown:
            raise SchemaError(f"route: ids {unknown[:3]} are not lanes or connectors of the map")
        return cls(map_data, list(route), build_map_arrays_of(map_data, route))


def ego_state(x: float, y: float, heading: float, speed: float, acceleration: float = 0.0,
              yaw_rate: float = 0.0) -> np.ndarray:
    """(8,) `EgoIndex` state of an ego moving along its heading: velocity speed * (cos h,
    sin h), acceleration (longitudinal, m/s^2) along the heading, yaw rate (rad/s, CCW)."""
    axis = np.array([np.cos(heading), np.sin(heading)])
    state = np.zeros(len(EgoIndex))
    state[[EgoIndex.X, EgoIndex.Y, EgoIndex.HEADING]] = x, y, heading
    state[EgoIndex.VX:EgoIndex.VY + 1] = speed * axis
    state[EgoIndex.AX:EgoIndex.AY + 1] = acceleration * axis
    state[EgoIndex.YAW_RATE] = yaw_rate
    return state


NEAREST_ROUTE_RADIUS = 12.0  # m: the closed loop's off-route distance (`DriveConfig`)


def route_command(live: LiveMap, xy: np.ndarray) -> int:
    """The route `Command` at a global position (2,): the next turn on the route ahead
    (`route_commands`). A position on no route element is commanded from the nearest one if
    within half its width plus `NEAREST_ROUTE_RADIUS` m of its centre line, as the closed loop
    does (no training sample holds UNKNOWN: the expert is always on its route); UNKNOWN
    beyond that."""
    xy = np.asarray(xy, np.float64)
    element, position = locate_on_route(live.route, live.map, xy)
    if element < 0:
        element, position = locate_on_route(live.route, live.map, xy,
                                            margin=NEAREST_ROUTE_RADIUS)
    return int(route_commands(live.route, np.array([element]), np.array([position]),
                              live.map)[0])


def _array(name: str, value, shape: tuple) -> np.ndarray:
    arr = np.asarray(value, np.float64)
    if arr.shape != shape:
        raise SchemaError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def scene_from_arrays(live: LiveMap, ego: np.ndarray, agents: np.ndarray,
                      agent_types: np.ndarray, light_states: np.ndarray | None = None,
                      command: int | None = None, ego_size: tuple[float, float] = (4.6, 1.9),
                      agent_ids: list[str] | None = None, dt: float = 0.1) -> Scene:
    """A one-step `Scene` of live state (global frame, see the module docstring).

    ego: (8,) `EgoIndex` state (see `ego_state`); agents: (A, 7) `AgentIndex` boxes;
    agent_types: (A,) `AgentType`; light_states: (C,) `LightState` per connector of the map
    (None: all green); command: a `Command` (None: from the ego's place on the route).
    """
    ego = _array("ego", ego, (len(EgoIndex),))
    agents = np.asarray(agents, np.float64).reshape(-1, len(AgentIndex)) \
        if np.size(agents) else np.zeros((0, len(AgentIndex)))
    count = len(agents)
    types = np.asarray(agent_types, np.int64).reshape(-1)
    num_conns = len(live.map.connectors)
    lights = np.full(num_conns, int(LightState.GREEN), np.int64) if light_states is None \
        else np.asarray(light_states, np.int64).reshape(-1)
    if command is None:
        command = route_command(live, ego[:2])
    ids = list(agent_ids) if agent_ids is not None else [str(k) for k in range(count)]
    tracks = AgentTracks(agents[None], np.ones((1, count), bool), types, ids)
    metadata = SceneMetadata("live", live.map.name, 0, dt, "live")
    return Scene(metadata, EgoTrack(ego[None], *ego_size), tracks, live.map, lights[None],
                 live.route, np.array([int(command)], np.int64))


def observation_from_arrays(live: LiveMap, ego: np.ndarray, agents: np.ndarray,
                            agent_types: np.ndarray, light_states: np.ndarray | None,
                            config: DataConfig, command: int | None = None,
                            **scene_kwargs) -> ObservationArrays:
    """The planner's observation of live state (unbatched, leading dims ()), built by the
    dataset's `encode_observations` from `scene_from_arrays(...)`; feed it to
    `StreamingPlanner.step`."""
    scene = scene_from_arrays(live, ego, agents, agent_types, light_states, command,
                              **scene_kwargs)
    obs, _ = encode_observations(scene, live.arrays, np.zeros(1, np.int64), config)
    return obs[0]
