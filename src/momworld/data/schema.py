"""The typed scene format every part of momworld speaks.

Conventions (all fields): SI units, global frame in metres, heading in radians
counter-clockwise from +x, wrapped to (-pi, pi]. Box positions are box centres.

Glossary of shapes: T time steps of a scene log, A agents, L lanes, C lane connectors,
J junctions, P points of a polyline.

Optional metadata fields (`SceneMetadata.extra`, JSON): scenes converted from real datasets may
carry `extra["cameras"]`, a reference per step to that step's camera image files with their
calibration: {"root", "root_hint", "frames": [{channel: {"file", "timestamp_us", "width",
"height", "intrinsics" (3 x 3), "cam_to_ego" (4 x 4, camera pose in the ego frame at that
step: x forward, y left, z up on the ground at the ego reference point; camera axes x right,
y down, z optical)}}]} with one dict per step ({} where a step has no image). Written by the
nuScenes and NAVSIM converters; `momworld.data.camera_refs` documents and reads it. Scenes
without it (generated worlds, older files) are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

__all__ = [
    "AgentIndex",
    "AgentTracks",
    "AgentType",
    "Command",
    "EgoIndex",
    "EgoTrack",
    "Junction",
    "Lane",
    "LaneConnector",
    "LightState",
    "MapData",
    "Scene",
    "SceneMetadata",
    "SchemaError",
    "TurnDirection",
]


class SchemaError(ValueError):
    """A scene field has the wrong shape, dtype or value."""


class AgentType(IntEnum):
    VEHICLE = 0
    PEDESTRIAN = 1
    BICYCLE = 2
    STATIC = 3


class LightState(IntEnum):
    """Traffic-light state of a lane connector. Connectors without a signal are GREEN."""

    GREEN = 0
    YELLOW = 1
    RED = 2


class Command(IntEnum):
    """Navigation command (both the route-based and the nuScenes-style endpoint command)."""

    LEFT = 0
    STRAIGHT = 1
    RIGHT = 2
    UNKNOWN = 3


class TurnDirection(IntEnum):
    STRAIGHT = 0
    LEFT = 1
    RIGHT = 2
    UTURN = 3


class EgoIndex(IntEnum):
    """Last dimension of `EgoTrack.states`: global frame, velocity/acceleration in the global frame."""

    X = 0
    Y = 1
    HEADING = 2
    VX = 3
    VY = 4
    AX = 5
    AY = 6
    YAW_RATE = 7


class AgentIndex(IntEnum):
    """Last dimension of `AgentTracks.states`: box centre and velocity in the global frame."""

    X = 0
    Y = 1
    HEADING = 2
    VX = 3
    VY = 4
    LENGTH = 5
    WIDTH = 6


def _check(cond: bool, name: str, msg: str) -> None:
    if not cond:
        raise SchemaError(f"{name}: {msg}")


def _check_array(a: np.ndarray, name: str, ndim: int, last: int | None = None) -> None:
    _check(isinstance(a, np.ndarray), name, f"expected a numpy array, got {type(a).__name__}")
    _check(a.ndim == ndim, name, f"expected {ndim} dimensions, got shape {a.shape}")
    if last is not None:
        _check(a.shape[-1] == last, name, f"expected last dimension {last}, got shape {a.shape}")
    if np.issubdtype(a.dtype, np.floating):
        _check(bool(np.isfinite(a).all()), name, "contains NaN or inf")


@dataclass
class EgoTrack:
    """The ego vehicle over a log.

    states: (T, 8) float64, see `EgoIndex`.
    length, width: box size in metres.
    """

    states: np.ndarray
    length: float = 4.6
    width: float = 1.9

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        _check_array(self.states, "ego.states", 2, len(EgoIndex))
        _check(self.length > 0 and self.width > 0, "ego.length/width", "must be positive")

    @property
    def xy(self) -> np.ndarray:  # (T, 2)
        return self.states[:, : EgoIndex.Y + 1]

    @property
    def heading(self) -> np.ndarray:  # (T,)
        return self.states[:, EgoIndex.HEADING]

    @property
    def speed(self) -> np.ndarray:  # (T,)
        return np.hypot(self.states[:, EgoIndex.VX], self.states[:, EgoIndex.VY])

    @property
    def num_steps(self) -> int:
        return self.states.shape[0]


@dataclass
class AgentTracks:
    """Other traffic participants over a log, one column per agent id.

    states: (T, A, 7) float64, see `AgentIndex`; undefined where `valid` is False (zeros).
    valid:  (T, A) bool, the agent exists at that step.
    types:  (A,) int64, see `AgentType`.
    ids:    A strings, the simulator's ids.
    """

    states: np.ndarray
    valid: np.ndarray
    types: np.ndarray
    ids: list[str]

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        _check_array(self.states, "agents.states", 3, len(AgentIndex))
        _check(self.valid.shape == self.states.shape[:2], "agents.valid",
               f"shape {self.valid.shape} does not match states {self.states.shape[:2]}")
        _check(self.valid.dtype == bool, "agents.valid", "must be bool")
        _check(self.types.shape == (self.states.shape[1],), "agents.types",
               f"expected shape ({self.states.shape[1]},), got {self.types.shape}")
        _check(len(self.ids) == self.states.shape[1], "agents.ids", "one id per agent column")
        if self.types.size:
            _check(int(self.types.min()) >= 0 and int(self.types.max()) < len(AgentType),
                   "agents.types", "unknown agent type")

    @property
    def num_agents(self) -> int:
        return self.states.shape[1]

    @classmethod
    def empty(cls, num_steps: int) -> AgentTracks:
        return cls(np.zeros((num_steps, 0, len(AgentIndex))), np.zeros((num_steps, 0), bool),
                   np.zeros((0,), np.int64), [])


@dataclass
class Lane:
    """A driving lane outside junctions.

    centerline, left_boundary, right_boundary: (P, 2) float64, in driving direction.
    width: metres; speed_limit: m/s.
    """

    id: str
    centerline: np.ndarray
    left_boundary: np.ndarray
    right_boundary: np.ndarray
    width: float
    speed_limit: float
    edge_id: str = ""

    def __post_init__(self) -> None:
        for name in ("centerline", "left_boundary", "right_boundary"):
            arr = getattr(self, name)
            _check_array(arr, f"lane {self.id}.{name}", 2, 2)
            _check(arr.shape[0] >= 2, f"lane {self.id}.{name}", "needs at least 2 points")
        _check(self.width > 0, f"lane {self.id}.width", "must be positive")
        _check(self.speed_limit > 0, f"lane {self.id}.speed_limit", "must be positive")


@dataclass
class LaneConnector(Lane):
    """A lane inside a junction joining `incoming` to `outgoing` (lane ids)."""

    incoming: str = ""
    outgoing: str = ""
    turn: TurnDirection = TurnDirection.STRAIGHT
    junction_id: str = ""


@dataclass
class Junction:
    """polygon: (K, 2) float64, the junction's outline."""

    id: str
    polygon: np.ndarray

    def __post_init__(self) -> None:
        _check_array(self.polygon, f"junction {self.id}.polygon", 2, 2)
        _check(self.polygon.shape[0] >= 3, f"junction {self.id}.polygon", "needs 3 points")


@dataclass
class MapData:
    """The road network: lanes, connectors (inside junctions) and junction outlines.

    The drivable area is the union of lane polygons (between their boundaries),
    connector polygons and junction polygons: see `momworld.data.map_api`.
    """

    lanes: list[Lane]
    connectors: list[LaneConnector]
    junctions: list[Junction]
    name: str = ""

    def __post_init__(self) -> None:
        ids = [x.id for x in self.lanes] + [x.id for x in self.connectors]
        _check(len(ids) == len(set(ids)), "map", "lane and connector ids must be unique")

    @property
    def lane_index(self) -> dict[str, int]:
        return {lane.id: i for i, lane in enumerate(self.lanes)}

    @property
    def connector_index(self) -> dict[str, int]:
        return {c.id: i for i, c in enumerate(self.connectors)}


@dataclass
class SceneMetadata:
    scene_id: str
    network: str
    seed: int
    dt: float
    source: str = "sumo"
    extra: dict = field(default_factory=dict)


@dataclass
class Scene:
    """One logged drive.

    ego:            the expert's track, T steps at `metadata.dt`.
    agents:         everyone else, T steps.
    map:            static map.
    light_states:   (T, C) int64, `LightState` of each connector at each step.
    route:          ids of the lanes and connectors the ego drives, in order.
    commands:       (T,) int64, navigation `Command` from the next turn on the route.
    """

    metadata: SceneMetadata
    ego: EgoTrack
    agents: AgentTracks
    map: MapData
    light_states: np.ndarray
    route: list[str]
    commands: np.ndarray

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        steps = self.ego.num_steps
        _check(steps >= 1, "ego.states", "a scene needs at least one step")
        _check(self.agents.states.shape[0] == steps, "agents.states",
               f"{self.agents.states.shape[0]} steps, ego has {steps}")
        _check(self.light_states.shape == (steps, len(self.map.connectors)), "light_states",
               f"expected ({steps}, {len(self.map.connectors)}), got {self.light_states.shape}")
        _check(self.commands.shape == (steps,), "commands",
               f"expected ({steps},), got {self.commands.shape}")
        known = set(self.map.lane_index) | set(self.map.connector_index)
        unknown = [r for r in self.route if r not in known]
        _check(not unknown, "route", f"unknown lane ids {unknown[:3]}")
        _check(self.metadata.dt > 0, "metadata.dt", "must be positive")

    @property
    def num_steps(self) -> int:
        return self.ego.num_steps

    @property
    def dt(self) -> float:
        return self.metadata.dt
