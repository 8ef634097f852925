"""Observations of the live simulation, made by the code that makes training samples.

Each step the loop pushes the ego as it was driven and its place on the route; SUMO's raw rows
(agents' front bumpers and angles, signal states) are the `Recorder`'s, exactly as when a scene
is logged for the dataset. `window_scene()` turns the last `window` steps into a `Scene` with
the dataset's own conversions (`Recorder._agent_tracks`: box centres by the trailing-pose rule;
the ego's motion by `ego_motion`; `route_commands` on the planned route) and `inputs` encodes
the current step and the step one history interval earlier with `encode_observations` and the
map arrays of `build_map_arrays` (built once per drive), as `MomWorldDataset` does for a sample.
v_t = 1 once the history step exists, 0 before.

Replay traffic: the agents are taken from the expert's log of the route (already box centres)
at the same step.

Glossary: W window steps, S steps of the whole drive, A agents (columns).
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from momworld.data.batch import PlannerInputs
from momworld.data.collate import stack_observations
from momworld.data.config import DataConfig
from momworld.data.features import ObservationArrays, encode_observations
from momworld.data.map_features import MapArrays, build_map_arrays
from momworld.data.schema import AgentTracks, EgoIndex, EgoTrack, Scene, SceneMetadata
from momworld.data.sumo.kinematics import ego_motion
from momworld.data.sumo.recorder import Recorder
from momworld.data.sumo.routing import RouteCommandTable
from momworld.sim.simulation import EgoState

__all__ = ["LiveObserver", "ego_track"]

DT = 0.1


def ego_track(states: np.ndarray, length: float, width: float) -> EgoTrack:
    """EgoTrack of driven ego states (W, 4) x, y, heading, speed, its velocity, acceleration
    and yaw rate by the dataset's `ego_motion`."""
    vel, acc, yaw_rate = ego_motion(states[:, :2], states[:, 2], states[:, 3], DT)
    out = np.zeros((len(states), len(EgoIndex)))
    out[:, EgoIndex.X: EgoIndex.HEADING + 1] = states[:, :3]
    out[:, EgoIndex.VX: EgoIndex.VY + 1] = vel
    out[:, EgoIndex.AX: EgoIndex.AY + 1] = acc
    out[:, EgoIndex.YAW_RATE] = yaw_rate
    return EgoTrack(out, float(length), float(width))


def _slice_agents(agents: AgentTracks, lo: int, hi: int) -> AgentTracks:
    """Steps lo..hi-1 of logged agents; steps past the log's end hold no agents."""
    n = agents.states.shape[0]
    states = np.zeros((hi - lo, agents.num_agents, agents.states.shape[2]))
    valid = np.zeros((hi - lo, agents.num_agents), bool)
    a, b = min(lo, n), min(hi, n)
    states[: b - a], valid[: b - a] = agents.states[a:b], agents.valid[a:b]
    return AgentTracks(states, valid, agents.types, list(agents.ids))


class LiveObserver:
    """Planner inputs from a running drive (see the module docstring).

    recorder: the simulation's Recorder; route: planned route element ids; map_data: the
    network's map; history_steps: steps of one history interval; window: steps converted per
    observation (more than the history interval: the trailing-pose rule looks one body length
    back along each path)."""

    def __init__(self, recorder: Recorder, route: list[str], map_data, scene_id: str,
                 network: str, history_steps: int = 5, window: int = 21,
                 replay_agents: AgentTracks | None = None) -> None:
        self.recorder, self.route, self.map = recorder, list(route), map_data
        self.scene_id, self.network = scene_id, network
        self.history_steps, self.window = history_steps, max(window, history_steps + 1)
        self.replay = replay_agents
        self.states: list[tuple[float, float, float, float]] = []
        self.element: list[int] = []
        self.position: list[float] = []
        self.row_end: list[int] = []  # recorder.agent_rows length after each step
        self._map_arrays: MapArrays | None = None
        self._commands = RouteCommandTable.of(self.route, map_data)  # the route's, once

    def push(self, ego: EgoState, element: int, position: float) -> None:
        """Log the ego of the step just recorded, the route element its command comes from
        (-1: none; the loop passes the nearest one when the ego is on none) and its metres
        from that element's start."""
        self.states.append((ego.x, ego.y, ego.heading, ego.speed))
        self.element.append(int(element))
        self.position.append(float(position))
        self.row_end.append(len(self.recorder.agent_rows))

    @property
    def num_steps(self) -> int:
        return len(self.states)

    def _agents(self, lo: int, hi: int, radius: float | None,
                steps: np.ndarray | None = None) -> AgentTracks:
        if self.replay is not None:
            return _slice_agents(self.replay, lo, hi)
        rec = self.recorder
        first = self.row_end[lo - 1] if lo > 0 else 0
        window = copy.copy(rec)
        rows = rec.agent_rows[first: self.row_end[hi - 1]]
        if radius is not None:  # only agents near the ego at the last step are converted
            x, y = self.states[hi - 1][:2]
            near = {r[1] for r in rows if r[0] >= hi - 1 - self.history_steps
                    and (r[2] - x) ** 2 + (r[3] - y) ** 2 <= radius * radius}
            rows = [r for r in rows if r[1] in near]
        window.agent_rows = [(r[0] - lo, *r[1:]) for r in rows]
        return window._agent_tracks(hi - lo, steps)

    def scene(self, lo: int = 0, hi: int | None = None, radius: float | None = None,
              agent_steps: np.ndarray | None = None) -> Scene:
        """Steps lo..hi-1 of the drive as a `Scene` (hi: all steps so far); radius: keep only
        the agents within this distance of the ego in the last history interval (all agent
        columns stay, the others never valid); agent_steps: only these steps (of the Scene)
        hold agents, the same as without it (the other steps' rows still make each agent's
        driven path; for an observation of a few steps, the conversion's cost)."""
        hi = self.num_steps if hi is None else hi
        states = np.asarray(self.states[lo:hi], np.float64)  # (W, 4)
        length, width = self.recorder.ego_size
        lights = np.stack(self.recorder.lights[lo:hi])  # (W, C)
        element = np.asarray(self.element[lo:hi], np.int64)
        commands = self._commands.commands(element, np.asarray(self.position[lo:hi]))
        meta = SceneMetadata(self.scene_id, self.network, 0, DT, "sumo-closed-loop",
                             {"first_step": lo})
        return Scene(meta, ego_track(states, length, width),
                     self._agents(lo, hi, radius, agent_steps), self.map, lights, self.route,
                     commands)

    def window_scene(self, radius: float | None = None, history: bool | None = None
                     ) -> tuple[Scene, int]:
        """The last `window` steps as a Scene and the index of the current step in it.
        history: None, the agents of every step; True, of the current step and the one a
        history interval earlier only; False, of the current step only (what an observation
        reads: the same values)."""
        hi = self.num_steps
        lo = max(0, hi - self.window)
        t = hi - 1 - lo
        steps = None if history is None else np.array([t, t - self.history_steps] if history
                                                      else [t])
        return self.scene(lo, hi, radius, steps), t

    def _radius(self, config: DataConfig) -> float:
        """Agents farther than this from the ego cannot enter an observation (the encoder's
        radius, plus what the ego and an agent cover in one history interval)."""
        return float(config.agent_radius) + 40.0

    def map_arrays(self, scene: Scene) -> MapArrays:
        if self._map_arrays is None:  # depends on the map and the route only
            self._map_arrays = build_map_arrays(scene)
        return self._map_arrays

    def arrays(self, config: DataConfig) -> tuple[ObservationArrays, ObservationArrays, float]:
        """(current, history, v_t) observations of the current step, the dataset's way."""
        scene, t = self.window_scene(self._radius(config), history=True)
        valid = t - self.history_steps >= 0
        frames = np.array([t, t - self.history_steps if valid else t])
        obs, _ = encode_observations(scene, self.map_arrays(scene), frames, config)
        return obs[0], obs[1], float(valid)

    def current(self, config: DataConfig) -> ObservationArrays:
        """The observation of the current step alone (for the streaming planner, which keeps
        the history itself)."""
        scene, t = self.window_scene(self._radius(config), history=False)
        obs, _ = encode_observations(scene, self.map_arrays(scene), np.array([t]), config)
        return obs[0]

    @property
    def time(self) -> float:
        """Seconds since the drive began at the current step."""
        return round((self.num_steps - 1) * DT, 6)

    def inputs(self, config: DataConfig) -> PlannerInputs:
        """The planner's inputs with a batch of one (float32, as `collate` makes them)."""
        current, history, valid = self.arrays(config)
        return PlannerInputs(stack_observations([current]), stack_observations([history]),
                             torch.tensor([valid], dtype=torch.float32))
