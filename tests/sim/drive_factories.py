"""Hand-built `DriveLog`s on the synthetic straight road (`straight_road_scene`): lanes `in_k`
from x=-50 to 150, a junction (connectors `j_k`) to 170, lanes `out_k` to 400; lane k centred
at y = -3.5 k, speed limit 15 m/s. The ego track and the agents are scripted."""

from __future__ import annotations

import numpy as np
import shapely

from momworld.data.schema import AgentIndex, AgentTracks, AgentType, EgoTrack, LightState
from momworld.data.synthetic import ego_states_from_xy, straight_road_scene
from momworld.sim.drive_log import DriveLog, Termination

__all__ = ["ROUTE", "agent", "constant_speed", "drive_log", "stop_at"]

ROUTE = ["in_0", "j_0", "out_0"]
DT = 0.1


def constant_speed(speed: float, seconds: float, x0: float = 0.0, y: float = 0.0) -> np.ndarray:
    """(S, 2) positions along +x (negative speed: along -x)."""
    t = np.arange(int(round(seconds / DT))) * DT
    return np.stack([x0 + speed * t, np.full_like(t, y)], -1)


def stop_at(x_stop: float, speed: float, seconds: float, decel: float = 3.0) -> np.ndarray:
    """(S, 2) driving along +x at `speed`, braking at `decel` so as to stand at `x_stop`."""
    t = np.arange(int(round(seconds / DT))) * DT
    brake_dist = speed ** 2 / (2 * decel)
    t_brake = max((x_stop - brake_dist) / speed, 0.0)
    tb = np.clip(t - t_brake, 0.0, speed / decel)
    x = speed * np.minimum(t, t_brake) + speed * tb - 0.5 * decel * tb ** 2
    return np.stack([x, np.zeros_like(x)], -1)


def agent(xy: np.ndarray, kind: AgentType = AgentType.VEHICLE, length: float = 4.5,
          width: float = 1.8) -> dict:
    return {"xy": np.asarray(xy, float), "kind": kind, "length": length, "width": width}


def _agent_tracks(agents: list[dict], steps: int) -> AgentTracks:
    if not agents:
        return AgentTracks.empty(steps)
    states = np.zeros((steps, len(agents), len(AgentIndex)))
    for k, a in enumerate(agents):
        xy = a["xy"]
        vel = np.gradient(xy, DT, axis=0)
        moving = np.linalg.norm(vel, axis=1) > 1e-6
        heading = np.where(moving, np.arctan2(vel[:, 1], vel[:, 0]), 0.0)
        states[:, k, AgentIndex.X], states[:, k, AgentIndex.Y] = xy[:, 0], xy[:, 1]
        states[:, k, AgentIndex.HEADING] = heading
        states[:, k, AgentIndex.VX], states[:, k, AgentIndex.VY] = vel[:, 0], vel[:, 1]
        states[:, k, AgentIndex.LENGTH], states[:, k, AgentIndex.WIDTH] = a["length"], a["width"]
    return AgentTracks(states, np.ones((steps, len(agents)), bool),
                       np.array([int(a["kind"]) for a in agents], np.int64),
                       [f"agent{k}" for k in range(len(agents))])


def _route_state(scene, xy: np.ndarray, route: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """ego_element (S,) and progress (S,) along `route` from x = 0 (monotone)."""
    m = scene.map
    elems = {e.id: e for e in list(m.lanes) + list(m.connectors)}
    element = np.full(len(xy), -1, np.int64)
    for j, rid in enumerate(route):
        e = elems[rid]
        poly = shapely.Polygon(np.concatenate([e.left_boundary, e.right_boundary[::-1]], 0))
        inside = shapely.intersects_xy(poly, xy[:, 0], xy[:, 1]) & (element < 0)
        element[inside] = j
    progress = np.maximum.accumulate(np.clip(xy[:, 0], 0.0, None))
    return element, progress


def drive_log(ego_xy: np.ndarray, agents: list[dict] = (), red: bool = False,
              route: list[str] = ROUTE, route_length: float | None = None,
              termination: Termination = Termination.COMPLETED, reason: str = "",
              ego_heading: np.ndarray | None = None) -> DriveLog:
    """A drive of the ego along `ego_xy` (S, 2) with scripted `agents`; lights all red when
    `red`. The route starts at x = 0; its length defaults to the farthest x driven."""
    steps = len(ego_xy)
    scene = straight_road_scene(num_steps=steps, num_agents=0, num_lanes=2, red_light=red)
    states = ego_states_from_xy(np.asarray(ego_xy, float), DT)
    still = np.hypot(states[:, 3], states[:, 4]) < 1e-6
    states[still, 2] = 0.0  # standing still: facing along the road
    if ego_heading is not None:
        states[:, 2] = ego_heading
    scene.ego = EgoTrack(states, 4.6, 1.9)
    scene.agents = _agent_tracks(list(agents), steps)
    scene.light_states = np.full((steps, len(scene.map.connectors)),
                                 int(LightState.RED if red else LightState.GREEN), np.int64)
    scene.route = list(route)
    element, progress = _route_state(scene, np.asarray(ego_xy, float), list(route))
    length = route_length or max(float(progress[-1]), 1.0)
    return DriveLog(scene, "r-test", "scripted", "replay", length, np.minimum(progress, length),
                    element, np.arange(0, steps, 5) * DT, np.zeros(len(range(0, steps, 5))),
                    termination, reason)
