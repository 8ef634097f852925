"""A 2 Hz navsim scene resampled to a finer step (10 Hz for the `navsim` preset's 40 waypoints
at 0.1 s), by linear interpolation between logged frames.

Positions, velocities, accelerations and yaw rates are interpolated linearly, headings along
the shorter arc; an agent exists at a new step only when it exists at both logged frames
around it; light states and commands hold the earlier frame's value. The logged frames stay
where they were (`metadata.extra["logged_steps"]`), the current frame too (`sample_step`).
This is what navsim does to a submitted 2 Hz plan before scoring it at 10 Hz; the ground truth
between logged frames is an interpolation, not a measurement.
"""

from __future__ import annotations

import numpy as np

from momworld.data.camera_refs import CAMERAS_KEY
from momworld.data.sampling import STEP_TIMES_KEY
from momworld.data.schema import AgentIndex, AgentTracks, EgoIndex, EgoTrack, Scene, SceneMetadata

__all__ = ["resample_scene"]


def _lerp(values: np.ndarray, lo: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """(T, ...) values at fractional steps lo + frac (lo: (S,) ints, frac: (S,))."""
    hi = np.minimum(lo + 1, len(values) - 1)
    shape = (-1,) + (1,) * (values.ndim - 1)
    return values[lo] * (1 - frac.reshape(shape)) + values[hi] * frac.reshape(shape)


def _lerp_angle(angles: np.ndarray, lo: np.ndarray, frac: np.ndarray) -> np.ndarray:
    hi = np.minimum(lo + 1, len(angles) - 1)
    delta = np.angle(np.exp(1j * (angles[hi] - angles[lo])))
    shape = (-1,) + (1,) * (angles.ndim - 1)
    return np.angle(np.exp(1j * (angles[lo] + delta * frac.reshape(shape))))


def resample_scene(scene: Scene, factor: int) -> Scene:
    """The scene with `factor` steps per logged step (factor 1: the scene itself)."""
    if factor == 1:
        return scene
    steps = (scene.num_steps - 1) * factor + 1
    position = np.arange(steps) / factor  # (S,) in logged steps
    lo = np.minimum(np.floor(position).astype(np.int64), scene.num_steps - 1)
    frac = position - lo
    ego = _lerp(scene.ego.states, lo, frac)
    ego[:, EgoIndex.HEADING] = _lerp_angle(scene.ego.heading, lo, frac)
    agents = scene.agents
    states = _lerp(agents.states, lo, frac)  # (S, A, 7)
    states[..., AgentIndex.HEADING] = _lerp_angle(agents.states[..., AgentIndex.HEADING], lo,
                                                  frac)
    hi = np.minimum(lo + 1, scene.num_steps - 1)
    valid = agents.valid[lo] & np.where(frac[:, None] > 0, agents.valid[hi], True)
    states[~valid] = 0.0
    extra = dict(scene.metadata.extra)
    times = np.asarray(extra.get(STEP_TIMES_KEY, np.arange(scene.num_steps) * scene.dt))
    extra[STEP_TIMES_KEY] = np.round(_lerp(times, lo, frac), 6).tolist()
    extra["logged_steps"] = (np.arange(scene.num_steps) * factor).tolist()
    if isinstance(extra.get(CAMERAS_KEY), dict):  # images only at the logged frames
        frames = extra[CAMERAS_KEY]["frames"]
        extra[CAMERAS_KEY] = {**extra[CAMERAS_KEY], "frames": [
            frames[k // factor] if k % factor == 0 else {} for k in range(steps)]}
    if "sample_step" in extra:
        extra["sample_step"] = int(extra["sample_step"]) * factor
    meta = scene.metadata
    metadata = SceneMetadata(meta.scene_id, meta.network, meta.seed, meta.dt / factor,
                             meta.source, extra)
    return Scene(metadata=metadata, ego=EgoTrack(ego, scene.ego.length, scene.ego.width),
                 agents=AgentTracks(states, valid, agents.types.copy(), list(agents.ids)),
                 map=scene.map, light_states=scene.light_states[lo].copy(), route=scene.route,
                 commands=scene.commands[lo].copy())
