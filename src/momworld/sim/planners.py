"""The planners that drive in closed loop, behind one interface.

A `DrivePlanner` is called every `interval` seconds of simulation with the live observer and
the ego; it returns a plan (T, 3) of box-centre poses in the ego frame at that moment and the
plan's waypoint interval in seconds. `sumo_drives` marks the expert (SUMO's own driver: the
planner is never called, the drive is only logged).

- `momworld` / `base`: a trained run (MomWorld, or the base planner run) behind the public
  `StreamingPlanner`; observations made by the dataset's own code (`LiveObserver.current`),
  the refined plan, called at the preset's history interval (2 Hz for the 0.5 s presets)
  unless a rate is given; a `corruptor` (`LiveCorruptor`, `--corrupt`) changes what it sees,
  and a dropped frame resets its history.
- `pdm-closed`: PDM-Closed (15 IDM proposals scored by the PDM scorer) on the live window, the
  other agents forecast at constant velocity over its 4 s horizon (the closed-loop future is not
  known), signals held at their current state.
- `constant-velocity`: keep the current speed along the current heading.
- `expert`: SUMO drives the ego.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from momworld.data.schema import AgentIndex, AgentTracks, EgoTrack, MapData, Scene
from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan
from momworld.metrics.pdm.scene import SIM_DT, world_map
from momworld.sim.observe import LiveObserver
from momworld.sim.simulation import EgoState

__all__ = ["PLANNERS", "ConstantVelocityDrivePlanner", "DrivePlanner", "ExpertDrivePlanner",
           "ModelDrivePlanner", "PDMClosedDrivePlanner", "PlannerSpec", "closed_loop_problem",
           "MapCrop", "crop_map", "forecast_scene",
           "load_streaming", "make_planner"]

PLANNERS = ("momworld", "base", "pdm-closed", "constant-velocity", "expert")


class DrivePlanner:
    """Base of the closed-loop planners (see the module docstring)."""

    name = "planner"
    interval = 0.5
    sumo_drives = False
    history_steps = 5
    corruptor = None  # a `LiveCorruptor` of what the planner sees (model planners), reset per route
    compensation = 0  # rounds of tracker compensation the controller gives its plans

    def reset(self) -> None:
        """A new route begins."""

    def plan(self, observer: LiveObserver, ego: EgoState) -> tuple[np.ndarray, float]:
        raise NotImplementedError


@dataclass(frozen=True)
class PlannerSpec:
    """What a worker needs to build a planner: name, run folder or weights (momworld, base),
    planning rate in Hz (0: the preset's), or a factory `module:callable` (called with no
    arguments) for a planner of one's own."""

    name: str
    checkpoint: str = ""
    rate: float = 0.0
    factory: str = ""  # "module:callable" returning a DrivePlanner (one's own planner)
    # momworld, base: "key=value" overrides of the run's inference settings
    # (`momworld.model.io.INFERENCE_KEYS`), e.g. model.scorer.score_weights
    inference: tuple[str, ...] = ()


class ExpertDrivePlanner(DrivePlanner):
    name, sumo_drives, interval = "expert", True, 0.5


class ConstantVelocityDrivePlanner(DrivePlanner):
    """Current speed along the current heading for `horizon` s at `step` s waypoints."""

    name = "constant-velocity"

    def __init__(self, interval: float = 0.5, horizon: float = 6.0, step: float = 0.5) -> None:
        self.interval, self.step = interval, step
        self.times = step * np.arange(1, int(round(horizon / step)) + 1)

    def plan(self, observer: LiveObserver, ego: EgoState) -> tuple[np.ndarray, float]:
        out = np.zeros((len(self.times), 3))
        out[:, 0] = ego.speed * self.times
        return out, self.step


def forecast_scene(scene: Scene, t: int, horizon_steps: int) -> Scene:
    """`scene` cut at step t and extended by `horizon_steps` steps in which the agents valid at
    t move on at constant velocity, the signals hold and the ego stands (it is not read)."""
    k = np.arange(1, horizon_steps + 1) * scene.dt  # (H,)
    a = scene.agents
    now = a.states[t]  # (A, 7)
    future = np.repeat(now[None], horizon_steps, 0)  # (H, A, 7)
    future[..., AgentIndex.X] += k[:, None] * now[None, :, AgentIndex.VX]
    future[..., AgentIndex.Y] += k[:, None] * now[None, :, AgentIndex.VY]
    states = np.concatenate([a.states[: t + 1], future])
    valid = np.concatenate([a.valid[: t + 1], np.repeat(a.valid[t][None], horizon_steps, 0)])
    ego = np.concatenate([scene.ego.states[: t + 1],
                          np.repeat(scene.ego.states[t][None], horizon_steps, 0)])
    lights = np.concatenate([scene.light_states[: t + 1],
                             np.repeat(scene.light_states[t][None], horizon_steps, 0)])
    commands = np.concatenate([scene.commands[: t + 1],
                               np.repeat(scene.commands[t], horizon_steps)])
    return Scene(scene.metadata, EgoTrack(ego, scene.ego.length, scene.ego.width),
                 AgentTracks(states, valid, a.types, list(a.ids)), scene.map, lights,
                 scene.route, commands)


class MapCrop:
    """What `crop_map` keeps of one map, for any ego position: every lane, connector and
    junction vertex in one array, so one distance computation per call decides them all (the
    same comparison `hypot(...) <= radius` per vertex as one element at a time)."""

    def __init__(self, m: MapData) -> None:
        self.map = m
        groups = [[x.centerline for x in m.lanes], [c.centerline for c in m.connectors],
                  [j.polygon for j in m.junctions]]
        self.sizes = [len(g) for g in groups]
        parts = [np.asarray(p, np.float64).reshape(-1, 2) for g in groups for p in g]
        lengths = np.array([len(p) for p in parts], np.int64)
        self.points = np.concatenate(parts, 0) if parts else np.zeros((0, 2))
        self.starts = np.r_[0, np.cumsum(lengths)[:-1]].astype(np.int64)
        self.empty = lengths == 0
        self.ids = [x.id for x in m.lanes] + [c.id for c in m.connectors]

    def keep(self, xy: np.ndarray, route: list[str], radius: float
             ) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
        """Indices of the lanes, connectors and junctions `crop_map` keeps around `xy`."""
        within = np.hypot(*(self.points - xy).T) <= radius
        near = (np.logical_or.reduceat(within, self.starts) if len(self.starts)
                else np.zeros(0, bool))
        near &= ~self.empty
        on_route = set(route)
        lanes, conns, _ = self.sizes
        element = near[: lanes + conns] | np.array([i in on_route for i in self.ids], bool)
        return (tuple(np.nonzero(element[:lanes])[0].tolist()),
                tuple(np.nonzero(element[lanes:])[0].tolist()),
                tuple(np.nonzero(near[lanes + conns:])[0].tolist()))

    def crop(self, scene: Scene, keep: tuple) -> Scene:
        """`scene` (on this map) with only the elements `keep` names, the light columns cut
        to match."""
        m = self.map
        lanes, conns, junctions = keep
        cropped = MapData([m.lanes[i] for i in lanes], [m.connectors[i] for i in conns],
                          [m.junctions[i] for i in junctions], m.name)
        return replace(scene, map=cropped, light_states=scene.light_states[:, list(conns)])


def crop_map(scene: Scene, t: int, radius: float) -> Scene:
    """`scene` with only the lanes, connectors and junctions within `radius` of the ego at
    step t (and every route element), the light columns cut to match."""
    crop = MapCrop(scene.map)
    return crop.crop(scene, crop.keep(scene.ego.states[t, :2], scene.route, radius))


class PDMClosedDrivePlanner(DrivePlanner):
    """PDM-Closed on the live window (see the module docstring); plans at 10 Hz. The map is
    cut to `map_radius` around the ego and agents beyond `agent_radius` are left out (the
    horizon's reach at the speed limits is well inside both).

    The network does not change during a drive, so its geometry is built once per route and
    reused (`reuse_map`): each element's repaired world-frame outline once, the world-frame
    map of a cut (its unions) once per set of kept elements (the cut changes only when an
    element enters or leaves the radius), moved to the ego frame per call as for a logged
    scene. Plans are bitwise those of rebuilding it every call (`reuse_map=False`)."""

    name = "pdm-closed"
    MAPS_KEPT = 8  # world-frame maps of recent cuts kept per route

    def __init__(self, interval: float = 0.5, horizon: float = 4.0, map_radius: float = 120.0,
                 agent_radius: float = 100.0, reuse_map: bool = True) -> None:
        self.interval, self.horizon = interval, horizon
        self.map_radius, self.agent_radius = map_radius, agent_radius
        self.reuse_map = reuse_map
        self.reset()

    def reset(self) -> None:
        self._crop: MapCrop | None = None
        self._outlines: dict = {}
        self._worlds: OrderedDict = OrderedDict()
        self.map_builds = 0  # world-frame maps built this route (cache misses)

    def _world(self, scene: Scene, key: tuple):
        world = self._worlds.get(key)
        if world is None:
            world = self._worlds[key] = world_map(scene, self._outlines)
            self.map_builds += 1
            while len(self._worlds) > self.MAPS_KEPT:
                self._worlds.popitem(last=False)
        self._worlds.move_to_end(key)
        return world

    def plan(self, observer: LiveObserver, ego: EgoState) -> tuple[np.ndarray, float]:
        scene, t = observer.window_scene(self.agent_radius)
        steps = int(round(self.horizon / SIM_DT))
        scene = forecast_scene(scene, t, steps)
        if not self.reuse_map:
            scene = crop_map(scene, t, self.map_radius)
            self.map_builds += 1
            return pdm_closed_plan(build_pdm_scene(scene, t, horizon=self.horizon)), SIM_DT
        if self._crop is None or self._crop.map is not scene.map:
            self.reset()
            self._crop = MapCrop(scene.map)
        keep = self._crop.keep(scene.ego.states[t, :2], scene.route, self.map_radius)
        scene = self._crop.crop(scene, keep)
        world = self._world(scene, (keep, tuple(scene.route)))
        pdm = build_pdm_scene(scene, t, horizon=self.horizon, world=world)
        return pdm_closed_plan(pdm), SIM_DT


class ModelDrivePlanner(DrivePlanner):
    """A trained MomWorld or base-planner run behind the public streaming API
    (`StreamingPlanner`: the history is the queries of the call one history interval earlier,
    v_t = 1 once it exists); the refined plan."""

    def __init__(self, name: str, streaming, rate: float = 0.0) -> None:
        self.name, self.streaming = name, streaming
        data = streaming.model.config.data
        self.config = data
        self.interval = 1.0 / rate if rate > 0 else float(data.history_interval)
        self.history_steps = int(round(data.history_interval / SIM_DT))
        self.waypoint_interval = float(data.waypoint_interval)
        self.compensation = int(streaming.model.config.model.control.compensation)
        self.history_valid: list[float] = []

    def reset(self) -> None:
        self.streaming.reset()
        self.history_valid = []

    def plan(self, observer: LiveObserver, ego: EgoState) -> tuple[np.ndarray, float]:
        with torch.inference_mode():  # no autograd bookkeeping at all (cheaper than no_grad)
            obs = observer.current(self.config)
            if self.corruptor is not None:
                obs, drop = self.corruptor.current(obs)
                if drop:  # a dropped frame: no history for this call (v_t = 0)
                    self.streaming.reset()
            plan = self.streaming.step(obs, time=observer.time)
        self.history_valid.append(float(self.streaming.last_valid.reshape(-1)[0]))
        return plan[0].double().cpu().numpy(), self.waypoint_interval


def _multiple_of_step(seconds: float) -> bool:
    steps = seconds / SIM_DT
    return abs(steps - round(steps)) < 1e-6 and round(steps) >= 1


def closed_loop_problem(config, rate: float = 0.0) -> str | None:
    """Why a checkpoint of `config` (a `MomWorldConfig`) cannot drive here at `rate` Hz (0:
    its preset's), or None. The loop builds vector observations on the simulator's 0.1 s grid
    and follows each plan until the next call, so the preset must plan on that grid, encode
    vectors (the loop renders no camera images), plan at least one planning interval ahead,
    and be called at a rate whose interval divides its history interval (else no call ever
    finds the call one history interval earlier, and v_t stays 0 all route)."""
    from momworld.model.config import EncoderKind

    data, model = config.data, config.model
    for field_name in ("history_interval", "waypoint_interval"):
        value = float(getattr(data, field_name))
        if not _multiple_of_step(value):
            return (f"its preset's data.{field_name} = {value} s is not a whole number of "
                    f"simulator steps ({SIM_DT} s); closed-loop driving needs a preset planned "
                    "on a 0.1 s grid")
    if model.encoder.kind != EncoderKind.VECTOR:
        return (f"its preset encodes {model.encoder.kind.value} images (model.encoder.kind); "
                "the closed loop builds vector observations only")
    interval = 1.0 / rate if rate > 0 else float(data.history_interval)
    if data.horizon + 1e-9 < interval:
        return (f"its plans cover {data.horizon:g} s, less than the {interval:g} s between "
                "planning calls")
    calls = float(data.history_interval) / interval
    if abs(calls - round(calls)) > 1e-6 or round(calls) < 1:
        return (f"planning every {interval:g} s never meets its history interval "
                f"(data.history_interval = {data.history_interval:g} s): choose a rate whose "
                "interval divides it")
    return None


def load_streaming(checkpoint: str | Path, rate: float = 0.0, inference: tuple[str, ...] = ()):
    """The streaming planner of a run folder or `.safetensors` file with `inference` overrides
    (CheckpointError, or ValueError for a preset that cannot drive here at `rate`:
    `closed_loop_problem`, or for an override that is not an inference setting)."""
    from momworld.model import load_planner

    streaming = load_planner(Path(checkpoint), inference=tuple(inference))
    problem = closed_loop_problem(streaming.model.config, rate)
    if problem is not None:
        raise ValueError(f"{checkpoint}: {problem}")
    return streaming


def make_planner(spec: PlannerSpec) -> DrivePlanner:
    """Build the planner named by `spec` (ValueError for an unknown name or missing run)."""
    interval = 1.0 / spec.rate if spec.rate > 0 else 0.5
    if spec.factory:
        import importlib

        module, _, attr = spec.factory.partition(":")
        return getattr(importlib.import_module(module), attr)()
    if spec.name == "expert":
        return ExpertDrivePlanner()
    if spec.name == "constant-velocity":
        return ConstantVelocityDrivePlanner(interval)
    if spec.name == "pdm-closed":
        return PDMClosedDrivePlanner(interval)
    if spec.name in ("momworld", "base"):
        if not spec.checkpoint:
            raise ValueError(f"planner {spec.name} needs --checkpoint RUN (a trained run folder)")
        return ModelDrivePlanner(spec.name, load_streaming(spec.checkpoint, spec.rate,
                                                           spec.inference), spec.rate)
    raise ValueError(f"unknown planner {spec.name!r}; choose one of {', '.join(PLANNERS)}")
