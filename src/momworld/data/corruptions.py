"""Corrupted observations: seeded, pure functions on what the planner sees (never the targets).

A corruption is a kind and a level (`agent_dropout:0.3`). Per-observation kinds change one
`ObservationArrays` (leading dims `*S`); frame kinds change the (current, history, v_t) triple
that a planning call receives. Every random draw comes from a stream named by (seed, kind,
frame role, sample key), so a sample is corrupted alike whatever batch it is in, and levels of one
kind share their draws (the agents hidden at p = 0.2 are among those hidden at p = 0.5; noise at
sigma = 2 is the noise at sigma = 1 doubled): a degradation curve compares like with like.

Kinds and levels:
  agent_dropout    p in [0, 1]: each agent slot hidden with probability p (slots repacked).
  position_noise   sigma in metres: Gaussian noise on every agent's x and y.
  heading_noise    sigma in degrees: Gaussian noise on every agent's heading.
  false_positives  rate >= 0: a Poisson(rate) number of ghost vehicles per frame, uniform in the
                   ring 5..30 m around the ego, random heading and speed 0..10 m/s; slots are
                   re-sorted nearest first and the farthest dropped when they overflow.
  map_dropout      p in [0, 1]: each map polyline dropped with probability p (slots repacked).
  lights_unknown   p in [0, 1]: each polyline showing a light state loses it (all light
                   columns zero, as a connector without a signal) with probability p.
  dropped_frame    p in [0, 1]: the frame's history is missing with probability p (v_t = 0,
                   history = a copy of the current observation, as the dataset pads it).
  frozen_frame     p in [0, 1]: with probability p the planner receives the previous
                   observation again instead of the current one.

Glossary: A agent slots, L polylines, P points per polyline, B batch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from enum import Enum

import numpy as np
import torch

from momworld.data.batch import MapAttrIndex, Observation, PlannerInputs
from momworld.data.features import ObservationArrays
from momworld.data.geometry import wrap_angle
from momworld.data.schema import AgentIndex, AgentType

__all__ = [
    "Corruption",
    "CorruptionError",
    "CorruptionKind",
    "LiveCorruptor",
    "corrupt_arrays",
    "corrupt_frame",
    "corrupt_inputs",
    "corrupt_observation",
    "drop_agents",
    "drop_frame",
    "drop_polylines",
    "false_positive_agents",
    "freeze_frame",
    "heading_noise",
    "parse_corruptions",
    "position_noise",
    "unknown_lights",
]

GHOST_RING = (5.0, 30.0)  # m, where false-positive agents appear around the ego
GHOST_MAX_SPEED = 10.0  # m/s
GHOST_SIZE = (4.5, 1.9)  # m, length and width of a ghost vehicle
ROLE_CURRENT, ROLE_HISTORY, ROLE_FRAME = 0, 1, 2


class CorruptionError(ValueError):
    """A corruption string names an unknown kind or an impossible level."""


class CorruptionKind(str, Enum):
    AGENT_DROPOUT = "agent_dropout"
    POSITION_NOISE = "position_noise"
    HEADING_NOISE = "heading_noise"
    FALSE_POSITIVES = "false_positives"
    MAP_DROPOUT = "map_dropout"
    LIGHTS_UNKNOWN = "lights_unknown"
    DROPPED_FRAME = "dropped_frame"
    FROZEN_FRAME = "frozen_frame"

    @property
    def is_probability(self) -> bool:
        return self not in (CorruptionKind.POSITION_NOISE, CorruptionKind.HEADING_NOISE,
                            CorruptionKind.FALSE_POSITIVES)

    @property
    def is_frame(self) -> bool:
        return self in (CorruptionKind.DROPPED_FRAME, CorruptionKind.FROZEN_FRAME)

    @property
    def code(self) -> int:
        return list(CorruptionKind).index(self)


@dataclass(frozen=True)
class Corruption:
    """One corruption: `kind` at `level` (see the module docstring for each level's unit)."""

    kind: CorruptionKind
    level: float

    def __post_init__(self) -> None:
        level = float(self.level)
        if not np.isfinite(level) or level < 0:
            raise CorruptionError(f"{self.label}: the level must be a finite number >= 0")
        if self.kind.is_probability and level > 1:
            raise CorruptionError(f"{self.label}: {self.kind.value} is a probability in [0, 1]")

    @property
    def label(self) -> str:
        return f"{self.kind.value}:{self.level:g}"

    @classmethod
    def parse(cls, text: str) -> Corruption:
        """`KIND:LEVEL`, e.g. `agent_dropout:0.3`."""
        kind, sep, level = text.strip().partition(":")
        names = ", ".join(k.value for k in CorruptionKind)
        if not sep:
            raise CorruptionError(f"--corrupt {text!r}: expected KIND:LEVEL (kinds: {names})")
        try:
            parsed_kind = CorruptionKind(kind.strip().lower())
        except ValueError:
            raise CorruptionError(f"--corrupt {text!r}: unknown kind {kind!r} (kinds: {names})") \
                from None
        try:
            value = float(level)
        except ValueError:
            raise CorruptionError(f"--corrupt {text!r}: the level {level!r} is not a number") \
                from None
        return cls(parsed_kind, value)


def parse_corruptions(text: str) -> tuple[Corruption, ...]:
    """Corruptions applied together: `KIND:LEVEL[+KIND:LEVEL...]`."""
    return tuple(Corruption.parse(part) for part in text.split("+"))


def _rng(seed: int, kind: CorruptionKind, role: int, key: Sequence[int]) -> np.random.Generator:
    return np.random.default_rng([int(seed), kind.code, role, *(int(k) for k in key)])


def _copy(obs: ObservationArrays) -> ObservationArrays:
    return ObservationArrays(**{f.name: np.array(getattr(obs, f.name)) for f in fields(obs)})


def _repack(obs: ObservationArrays, agents: bool) -> ObservationArrays:
    """Move the filled slots to the front in their order (agents or polylines); the emptied
    ones are zero, as the dataset pads them."""
    if agents:
        order = np.argsort(~obs.agent_mask, axis=-1, kind="stable")  # (*S, A)
        obs.agent_mask = np.take_along_axis(obs.agent_mask, order, -1)
        obs.agent_types = np.take_along_axis(obs.agent_types, order, -1) * obs.agent_mask
        keep = obs.agent_mask[..., None]
        obs.agents = np.take_along_axis(obs.agents, order[..., None], -2) * keep
    else:
        order = np.argsort(~obs.map_mask, axis=-1, kind="stable")  # (*S, L)
        obs.map_mask = np.take_along_axis(obs.map_mask, order, -1)
        keep = obs.map_mask[..., None]
        obs.map_attrs = np.take_along_axis(obs.map_attrs, order[..., None], -2) * keep
        obs.map_points = (np.take_along_axis(obs.map_points, order[..., None, None], -3)
                          * keep[..., None])
    return obs


def drop_agents(obs: ObservationArrays, p: float, rng: np.random.Generator) -> ObservationArrays:
    """Each filled agent slot hidden with probability p; the rest stay nearest first."""
    out = _copy(obs)
    out.agent_mask &= rng.random(out.agent_mask.shape) >= p
    return _repack(out, agents=True)


def position_noise(obs: ObservationArrays, sigma: float,
                   rng: np.random.Generator) -> ObservationArrays:
    """N(0, sigma^2) metres added to each agent's x and y (filled slots only)."""
    out = _copy(obs)
    noise = rng.standard_normal(out.agents.shape[:-1] + (2,)) * sigma  # (*S, A, 2)
    out.agents[..., AgentIndex.X: AgentIndex.Y + 1] += noise * out.agent_mask[..., None]
    return out


def heading_noise(obs: ObservationArrays, sigma_deg: float,
                  rng: np.random.Generator) -> ObservationArrays:
    """N(0, sigma^2) degrees added to each agent's heading (filled slots only), wrapped."""
    out = _copy(obs)
    noise = np.deg2rad(sigma_deg) * rng.standard_normal(out.agent_mask.shape)  # (*S, A)
    heading = out.agents[..., AgentIndex.HEADING] + noise
    out.agents[..., AgentIndex.HEADING] = np.where(out.agent_mask, wrap_angle(heading), 0.0)
    return out


def false_positive_agents(obs: ObservationArrays, rate: float,
                          rng: np.random.Generator) -> ObservationArrays:
    """A Poisson(rate) number of ghost vehicles per frame (see the module docstring)."""
    out = _copy(obs)
    lead, a = out.agent_mask.shape[:-1], out.agent_mask.shape[-1]
    count = rng.poisson(rate, lead)  # (*S,)
    m = max(int(count.max(initial=0)), 1)
    radius = np.sqrt(rng.uniform(GHOST_RING[0] ** 2, GHOST_RING[1] ** 2, lead + (m,)))
    bearing, heading = rng.uniform(-np.pi, np.pi, (2,) + lead + (m,))
    speed = rng.uniform(0.0, GHOST_MAX_SPEED, lead + (m,))
    ghosts = np.zeros(lead + (m, out.agents.shape[-1]))  # (*S, M, 7)
    ghosts[..., AgentIndex.X], ghosts[..., AgentIndex.Y] = (radius * np.cos(bearing),
                                                          radius * np.sin(bearing))
    ghosts[..., AgentIndex.HEADING] = heading
    ghosts[..., AgentIndex.VX], ghosts[..., AgentIndex.VY] = (speed * np.cos(heading),
                                                            speed * np.sin(heading))
    ghosts[..., AgentIndex.LENGTH], ghosts[..., AgentIndex.WIDTH] = GHOST_SIZE
    ghost_mask = np.arange(m) < count[..., None]  # (*S, M)
    agents = np.concatenate([out.agents, ghosts], -2)  # (*S, A + M, 7)
    mask = np.concatenate([out.agent_mask, ghost_mask], -1)
    types = np.concatenate([out.agent_types,
                            np.full(lead + (m,), int(AgentType.VEHICLE), np.int64)], -1)
    dist = np.where(mask, np.hypot(agents[..., 0], agents[..., 1]), np.inf)
    order = np.argsort(dist, axis=-1, kind="stable")[..., :a]  # (*S, A) nearest first
    out.agent_mask = np.take_along_axis(mask, order, -1)
    out.agent_types = np.take_along_axis(types, order, -1) * out.agent_mask
    out.agents = np.take_along_axis(agents, order[..., None], -2) * out.agent_mask[..., None]
    return out


def drop_polylines(obs: ObservationArrays, p: float,
                   rng: np.random.Generator) -> ObservationArrays:
    """Each map polyline dropped with probability p; the rest keep their order."""
    out = _copy(obs)
    out.map_mask &= rng.random(out.map_mask.shape) >= p
    return _repack(out, agents=False)


def unknown_lights(obs: ObservationArrays, p: float,
                   rng: np.random.Generator) -> ObservationArrays:
    """Each polyline that shows a light state loses it with probability p."""
    out = _copy(obs)
    cols = slice(MapAttrIndex.LIGHT_GREEN, MapAttrIndex.LIGHT_RED + 1)
    lit = out.map_mask & (out.map_attrs[..., cols] > 0).any(-1)  # (*S, L)
    flip = lit & (rng.random(lit.shape) < p)
    out.map_attrs[..., cols] = np.where(flip[..., None], 0.0, out.map_attrs[..., cols])
    return out


_OBSERVATION_FNS = {
    CorruptionKind.AGENT_DROPOUT: drop_agents,
    CorruptionKind.POSITION_NOISE: position_noise,
    CorruptionKind.HEADING_NOISE: heading_noise,
    CorruptionKind.FALSE_POSITIVES: false_positive_agents,
    CorruptionKind.MAP_DROPOUT: drop_polylines,
    CorruptionKind.LIGHTS_UNKNOWN: unknown_lights,
}


def drop_frame(current: ObservationArrays, history: ObservationArrays, valid: float, p: float,
               rng: np.random.Generator) -> tuple[ObservationArrays, ObservationArrays, float]:
    """With probability p the history is missing: v_t = 0 and history = current."""
    if rng.random() < p:
        return current, _copy(current), 0.0
    return current, history, valid


def freeze_frame(current: ObservationArrays, previous: ObservationArrays, p: float,
                 rng: np.random.Generator) -> ObservationArrays:
    """With probability p the observation is `previous` repeated instead of `current`."""
    return _copy(previous) if rng.random() < p else current


def corrupt_observation(obs: ObservationArrays, corruptions: Sequence[Corruption], seed: int,
                        key: Sequence[int], role: int = ROLE_CURRENT) -> ObservationArrays:
    """The per-observation corruptions of `corruptions` applied in order (frame kinds skipped;
    a level of 0 is the identity)."""
    for c in corruptions:
        if not c.kind.is_frame and c.level > 0:
            obs = _OBSERVATION_FNS[c.kind](obs, float(c.level), _rng(seed, c.kind, role, key))
    return obs


def corrupt_frame(current: ObservationArrays, history: ObservationArrays, valid: float,
                  corruptions: Sequence[Corruption], seed: int, key: Sequence[int],
                  previous: ObservationArrays | None = None
                  ) -> tuple[ObservationArrays, ObservationArrays, float]:
    """The frame corruptions in order. A frozen frame repeats `previous` (default: the history
    observation, the one the planner saw one interval earlier)."""
    for c in corruptions:
        rng = _rng(seed, c.kind, ROLE_FRAME, key)
        if c.kind is CorruptionKind.DROPPED_FRAME:
            current, history, valid = drop_frame(current, history, valid, c.level, rng)
        elif c.kind is CorruptionKind.FROZEN_FRAME:
            before = history if previous is None else previous
            current = freeze_frame(current, before, c.level, rng)
    return current, history, valid


def corrupt_arrays(current: ObservationArrays, history: ObservationArrays, valid: float,
                   corruptions: Sequence[Corruption], seed: int, key: Sequence[int]
                   ) -> tuple[ObservationArrays, ObservationArrays, float]:
    """One planning call's (current, history, v_t) corrupted: each observation by the
    per-observation kinds (independent draws), then the frame kinds."""
    current = corrupt_observation(current, corruptions, seed, key, ROLE_CURRENT)
    history = corrupt_observation(history, corruptions, seed, key, ROLE_HISTORY)
    return corrupt_frame(current, history, valid, corruptions, seed, key)


def _arrays(obs: Observation, b: int) -> ObservationArrays:
    return ObservationArrays(**{f.name: getattr(obs, f.name)[b].detach().cpu().numpy()
                                for f in fields(ObservationArrays)})


def _stack(obs: list[ObservationArrays], like: Observation) -> Observation:
    out = {}
    for f in fields(ObservationArrays):
        ref = getattr(like, f.name)
        out[f.name] = torch.as_tensor(np.stack([getattr(o, f.name) for o in obs])).to(
            dtype=ref.dtype, device=ref.device)
    return Observation(**out)


def corrupt_inputs(inputs: PlannerInputs, corruptions: Sequence[Corruption], seed: int,
                   keys: np.ndarray) -> PlannerInputs:
    """A batch's planner inputs corrupted sample by sample; keys (B, k) int name each sample
    (e.g. scene index and log step) so that its draws do not depend on the batch."""
    if not corruptions:
        return inputs
    currents, histories, valids = [], [], []
    for b in range(inputs.batch_size):
        cur, hist, v = corrupt_arrays(_arrays(inputs.current, b), _arrays(inputs.history, b),
                                      float(inputs.history_valid[b]), corruptions, seed,
                                      np.asarray(keys[b]).tolist())
        currents.append(cur), histories.append(hist), valids.append(v)
    valid = torch.tensor(valids, dtype=inputs.history_valid.dtype,
                         device=inputs.history_valid.device)
    return replace(inputs, current=_stack(currents, inputs.current),
                   history=_stack(histories, inputs.history), history_valid=valid)


class LiveCorruptor:
    """Corruptions of a closed-loop drive, called once per planning step with that step's
    (current, history, v_t) arrays (e.g. `LiveObserver.arrays`). Draws are keyed by (seed, step);
    a frozen frame repeats the observation this corruptor last handed out."""

    def __init__(self, corruptions: Sequence[Corruption], seed: int = 0) -> None:
        self.corruptions, self.seed = tuple(corruptions), int(seed)
        self.step = 0
        self.previous: ObservationArrays | None = None

    def reset(self) -> None:
        self.step, self.previous = 0, None

    def __call__(self, current: ObservationArrays, history: ObservationArrays, valid: float
                 ) -> tuple[ObservationArrays, ObservationArrays, float]:
        key = (self.step,)
        current = corrupt_observation(current, self.corruptions, self.seed, key, ROLE_CURRENT)
        history = corrupt_observation(history, self.corruptions, self.seed, key, ROLE_HISTORY)
        previous = self.previous if self.previous is not None else current
        out = corrupt_frame(current, history, valid, self.corruptions, self.seed, key, previous)
        self.previous, self.step = out[0], self.step + 1
        return out

    def current(self, obs: ObservationArrays) -> tuple[ObservationArrays, bool]:
        """For a planner that keeps its history itself (`StreamingPlanner`): the corrupted
        current observation and whether this frame's history is dropped (the caller then
        calls the planner's `reset()` before `step`, so that v_t = 0 for this call)."""
        valid = 1.0
        out, _, valid = self(obs, obs, valid)
        return out, valid == 0.0
