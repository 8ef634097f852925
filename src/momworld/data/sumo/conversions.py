"""SUMO's conventions to momworld's, as small pure functions.

SUMO reports a vehicle's (and a person's) position at the centre of its FRONT edge, and its
angle in degrees clockwise from north (+y). momworld uses box centres and radians
counter-clockwise from +x.
"""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import wrap_angle
from momworld.data.schema import AgentType, LightState, TurnDirection

__all__ = ["front_to_centre", "heading_to_sumo_angle", "light_state_from_char",
           "light_states_from_string", "sumo_angle_to_heading", "turn_from_direction",
           "agent_type_from_vclass"]


def sumo_angle_to_heading(angle_deg: np.ndarray | float) -> np.ndarray:
    """SUMO angle (degrees clockwise from north) -> heading (radians CCW from +x), wrapped."""
    return wrap_angle(np.radians(90.0 - np.asarray(angle_deg, dtype=np.float64)))


def heading_to_sumo_angle(heading: np.ndarray | float) -> np.ndarray:
    """Inverse of `sumo_angle_to_heading`, in [0, 360)."""
    return np.mod(90.0 - np.degrees(np.asarray(heading, dtype=np.float64)), 360.0)


def front_to_centre(front_xy: np.ndarray, heading: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Front-bumper centre (..., 2) -> box centre (..., 2): move back by length/2 along heading."""
    half = np.asarray(length, dtype=np.float64) / 2.0
    heading = np.asarray(heading, dtype=np.float64)
    back = np.stack([np.cos(heading), np.sin(heading)], axis=-1) * half[..., None]
    return np.asarray(front_xy, dtype=np.float64) - back


_LIGHT = {"g": LightState.GREEN, "G": LightState.GREEN, "o": LightState.GREEN,
          "O": LightState.GREEN, "s": LightState.GREEN, "y": LightState.YELLOW,
          "Y": LightState.YELLOW, "r": LightState.RED, "R": LightState.RED, "u": LightState.RED}


def light_state_from_char(char: str) -> LightState:
    """One character of a SUMO signal state: g/G (and o/O, off; s, stop sign: you may go after
    stopping) green, y/Y yellow, r/R and u (red-yellow, about to turn green) red."""
    try:
        return _LIGHT[char]
    except KeyError:
        raise ValueError(f"unknown SUMO signal state character {char!r}") from None


_LIGHT_LUT = np.full(128, int(LightState.GREEN), np.int64)
for _c, _s in _LIGHT.items():
    _LIGHT_LUT[ord(_c)] = int(_s)


def light_states_from_string(state: str, link_index: np.ndarray) -> np.ndarray:
    """A tls state string, gathered at (C,) link indices -> (C,) int64 `LightState` values."""
    codes = _LIGHT_LUT[np.frombuffer(state.encode("ascii"), np.uint8)]
    return codes[np.asarray(link_index, dtype=np.int64)]


_TURN = {"s": TurnDirection.STRAIGHT, "l": TurnDirection.LEFT, "L": TurnDirection.LEFT,
         "r": TurnDirection.RIGHT, "R": TurnDirection.RIGHT, "t": TurnDirection.UTURN}


def turn_from_direction(direction: str) -> TurnDirection:
    """SUMO connection `dir` (s, l, L partial left, r, R partial right, t turnaround) -> turn.
    Anything else (invalid) counts as straight."""
    return _TURN.get(direction, TurnDirection.STRAIGHT)


def agent_type_from_vclass(vclass: str, is_person: bool = False) -> AgentType:
    """SUMO vehicle class -> agent type (persons are pedestrians)."""
    if is_person or vclass == "pedestrian":
        return AgentType.PEDESTRIAN
    if vclass == "bicycle":
        return AgentType.BICYCLE
    return AgentType.VEHICLE
