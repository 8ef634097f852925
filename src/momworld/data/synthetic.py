"""Hand-built scenes for tests and benchmarks: a straight multi-lane road with a signalised
junction, the ego driving along lane 0, other vehicles at constant speed."""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import wrap_angle
from momworld.data.schema import (
    AgentIndex,
    AgentTracks,
    AgentType,
    Command,
    EgoIndex,
    EgoTrack,
    Junction,
    Lane,
    LaneConnector,
    LightState,
    MapData,
    Scene,
    SceneMetadata,
    TurnDirection,
)

__all__ = ["ego_states_from_xy", "straight_road_scene"]


def ego_states_from_xy(xy: np.ndarray, dt: float) -> np.ndarray:
    """(T, 2) positions -> (T, 8) `EgoIndex` states by finite differences."""
    vel = np.gradient(xy, dt, axis=0) if len(xy) > 1 else np.zeros_like(xy)
    acc = np.gradient(vel, dt, axis=0) if len(xy) > 1 else np.zeros_like(xy)
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    yaw_rate = np.gradient(np.unwrap(heading), dt) if len(xy) > 1 else np.zeros(len(xy))
    out = np.zeros((len(xy), len(EgoIndex)))
    out[:, EgoIndex.X], out[:, EgoIndex.Y] = xy[:, 0], xy[:, 1]
    out[:, EgoIndex.HEADING] = wrap_angle(heading)
    out[:, EgoIndex.VX], out[:, EgoIndex.VY] = vel[:, 0], vel[:, 1]
    out[:, EgoIndex.AX], out[:, EgoIndex.AY] = acc[:, 0], acc[:, 1]
    out[:, EgoIndex.YAW_RATE] = yaw_rate
    return out


def _lane(lane_id: str, y: float, x0: float, x1: float, width: float, speed: float) -> Lane:
    xs = np.linspace(x0, x1, 11)
    c = np.stack([xs, np.full_like(xs, y)], -1)
    return Lane(lane_id, c, c + [0, width / 2], c - [0, width / 2], width, speed, lane_id[:-2])


def straight_road_scene(num_steps: int = 120, num_agents: int = 8, dt: float = 0.1,
                        num_lanes: int = 2, ego_speed: float = 10.0, seed: int = 0,
                        red_light: bool = False) -> Scene:
    """A road along +x: lanes `in_0..` from x=-50 to 150, a junction from 150 to 170, lanes
    `out_0..` from 170 to 400. Lane k is centred at y = -3.5 k. The ego starts at x=0 in lane 0.
    """
    rng = np.random.default_rng(seed)
    width, speed_limit = 3.5, 15.0
    lanes, connectors = [], []
    for k in range(num_lanes):
        y = -width * k
        lanes.append(_lane(f"in_{k}", y, -50.0, 150.0, width, speed_limit))
        lanes.append(_lane(f"out_{k}", y, 170.0, 400.0, width, speed_limit))
        base = _lane(f"j_{k}", y, 150.0, 170.0, width, speed_limit)
        connectors.append(LaneConnector(f"j_{k}", base.centerline, base.left_boundary,
                                        base.right_boundary, width, speed_limit, "j",
                                        incoming=f"in_{k}", outgoing=f"out_{k}",
                                        turn=TurnDirection.STRAIGHT, junction_id="J0"))
    top, bottom = width / 2, -width * (num_lanes - 0.5)
    junction = Junction("J0", np.array([[150, bottom], [170, bottom], [170, top], [150, top]],
                                       float))
    t = np.arange(num_steps) * dt
    ego_xy = np.stack([ego_speed * t, np.zeros_like(t)], -1)
    ego = EgoTrack(ego_states_from_xy(ego_xy, dt), 4.6, 1.9)

    states = np.zeros((num_steps, num_agents, len(AgentIndex)))
    valid = np.ones((num_steps, num_agents), bool)
    for a in range(num_agents):
        lane = a % num_lanes
        x0 = rng.uniform(-40.0, 120.0)
        if abs(x0) < 8 and lane == 0:
            x0 += 20.0
        v = rng.uniform(4.0, 14.0)
        states[:, a, AgentIndex.X] = x0 + v * t
        states[:, a, AgentIndex.Y] = -width * lane
        states[:, a, AgentIndex.VX] = v
        states[:, a, AgentIndex.LENGTH] = 4.5
        states[:, a, AgentIndex.WIDTH] = 1.8
    agents = AgentTracks(states, valid, np.full(num_agents, AgentType.VEHICLE, np.int64),
                         [f"veh{a}" for a in range(num_agents)])
    light = LightState.RED if red_light else LightState.GREEN
    lights = np.full((num_steps, len(connectors)), int(light), np.int64)
    return Scene(
        metadata=SceneMetadata(f"synthetic-{seed}", "synthetic-straight", seed, dt, "synthetic"),
        ego=ego, agents=agents,
        map=MapData(lanes, connectors, [junction], "synthetic-straight"),
        light_states=lights,
        route=["in_0", "j_0", "out_0"],
        commands=np.full(num_steps, int(Command.STRAIGHT), np.int64),
    )
