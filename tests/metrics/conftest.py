"""Hand-built scenes for the PDM scorer tests: a straight road along +x with a signalised
junction (x 150..170), the ego driving at constant speed, agents at constant velocity."""

from __future__ import annotations

import numpy as np
import pytest

from momworld.data.schema import (AgentIndex, AgentTracks, AgentType, Command, EgoTrack,
                                  Junction, Lane, LaneConnector, LightState, MapData, Scene,
                                  SceneMetadata)
from momworld.data.synthetic import ego_states_from_xy


def _lane(lane_id, y, x0, x1, width=3.5, edge=None, reverse=False):
    xs = np.linspace(x0, x1, 21)[::-1] if reverse else np.linspace(x0, x1, 21)
    c = np.stack([xs, np.full_like(xs, y)], -1)
    left = c + ([0, -width / 2] if reverse else [0, width / 2])
    right = c - ([0, -width / 2] if reverse else [0, width / 2])
    return Lane(lane_id, c, left, right, width, 15.0, edge or lane_id[:-2])


def road_scene(ego_x=0.0, ego_y=0.0, ego_speed=10.0, agents=(), red=False, opposite=False,
               num_steps=80, dt=0.1) -> Scene:
    """agents: (x, y, heading, speed, type) at step 0, moving along their heading."""
    lanes = [_lane("in_0", 0.0, -50, 150), _lane("out_0", 0.0, 170, 400)]
    if opposite:
        lanes.append(_lane("opp_0", 3.5, -50, 400, reverse=True))
    base = _lane("j_0", 0.0, 150, 170)
    conn = LaneConnector("j_0", base.centerline, base.left_boundary, base.right_boundary, 3.5,
                         15.0, "j", incoming="in_0", outgoing="out_0", junction_id="J0")
    top = 5.25 if opposite else 1.75
    junction = Junction("J0", np.array([[150, -1.75], [170, -1.75], [170, top], [150, top]]))
    t = np.arange(num_steps) * dt
    ego = EgoTrack(ego_states_from_xy(np.stack([ego_x + ego_speed * t,
                                                np.full_like(t, ego_y)], -1), dt))
    states = np.zeros((num_steps, len(agents), len(AgentIndex)))
    for a, (x, y, h, v, _) in enumerate(agents):
        states[:, a, AgentIndex.X] = x + v * np.cos(h) * t
        states[:, a, AgentIndex.Y] = y + v * np.sin(h) * t
        states[:, a, AgentIndex.HEADING] = h
        states[:, a, AgentIndex.VX] = v * np.cos(h)
        states[:, a, AgentIndex.VY] = v * np.sin(h)
        states[:, a, AgentIndex.LENGTH] = 4.5
        states[:, a, AgentIndex.WIDTH] = 1.8
    tracks = AgentTracks(states, np.ones(states.shape[:2], bool),
                         np.array([int(x[4]) for x in agents], np.int64),
                         [f"a{i}" for i in range(len(agents))])
    lights = np.full((num_steps, 1), int(LightState.RED if red else LightState.GREEN), np.int64)
    return Scene(SceneMetadata("test", "test-road", 0, dt, "test"), ego, tracks,
                 MapData(lanes, [conn], [junction], "test-road"), lights,
                 ["in_0", "j_0", "out_0"], np.full(num_steps, int(Command.STRAIGHT), np.int64))


def straight_plan(speed=10.0, y=0.0, steps=40, dt=0.1, ramp=None) -> np.ndarray:
    """(steps, 3) plan along +x at constant speed; lateral offset y (reached over `ramp` s)."""
    t = np.arange(1, steps + 1) * dt
    lat = np.full_like(t, y) if ramp is None else y * np.clip(t / ramp, 0, 1)
    heading = np.arctan2(np.gradient(lat, dt), speed if speed > 0 else 1.0)
    return np.stack([speed * t, lat, heading if speed > 0 else 0 * t], -1)


@pytest.fixture
def vehicle():
    return int(AgentType.VEHICLE)
