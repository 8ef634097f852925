"""Frame-by-frame planning for deployment and closed loop.

The streaming planner keeps the Scene Queries of its recent calls, keyed by time, for one
history interval (`data.history_interval`, the spacing of the training samples' history frame).
At a call at time t it uses, as Q_{t-1}, the queries of the call made exactly one interval
earlier (within `tolerance`), with v_t = 1; it sets v_t = 0 when no such call exists: after
`reset()`, during the first interval, after a gap, or when the batch size changed
(Eq. app_temporal_fallback). A planner called at 10 Hz with a 0.5 s interval thus uses the
queries of five calls back; called at 2 Hz, those of the previous call. Latent state, momentum
and Future World Memory are rebuilt every frame, never carried over.

Inputs are checked like `MomWorld.forward` checks a batch (shapes against the config, finite
values); numpy arrays and float64 tensors are converted to the model's dtype and device.
"""

from __future__ import annotations

from collections import deque
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch

from momworld.data.batch import Observation, PlannerInputs
from momworld.model.planner import MomWorld, MomWorldOutput
from momworld.model.validation import ModelInputError, check_inputs

__all__ = ["StreamingPlanner", "as_observation", "load_planner"]

_INTEGER_FIELDS = ("agent_types", "command")
_BOOL_FIELDS = ("agent_mask", "map_mask")


def _field_tensor(name: str, value, dtype: torch.dtype, device) -> torch.Tensor:
    if isinstance(value, np.ndarray) and value.dtype == object:
        raise ModelInputError(f"observation.{name}: expected a numeric array, got dtype object")
    t = torch.as_tensor(value, device=device)
    if name in _BOOL_FIELDS:
        if t.dtype != torch.bool:
            raise ModelInputError(f"observation.{name}: expected a bool mask, got {t.dtype}")
        return t
    if name in _INTEGER_FIELDS:
        if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
            raise ModelInputError(f"observation.{name}: expected integer ids, got {t.dtype}")
        return t.to(torch.int64)
    if t.is_complex() or t.dtype == torch.bool:
        raise ModelInputError(f"observation.{name}: expected real numbers, got {t.dtype}")
    return t.to(dtype)


def as_observation(obs, dtype: torch.dtype = torch.float32,
                   device: str | torch.device = "cpu") -> Observation:
    """An `Observation` (or its numpy twin `ObservationArrays`, or anything with the same
    fields) as tensors on `device`: floats in `dtype` (float64 is converted), ids int64, masks
    bool. Leading dims are kept; raises ModelInputError naming a field of the wrong kind."""
    missing = [f.name for f in fields(Observation) if not hasattr(obs, f.name)]
    if missing:
        raise ModelInputError(f"observation: {type(obs).__name__} lacks fields {missing}")
    return Observation(**{f.name: _field_tensor(f.name, getattr(obs, f.name), dtype, device)
                          for f in fields(Observation)})


class StreamingPlanner:
    def __init__(self, model: MomWorld, interval: float | None = None,
                 tolerance: float = 1e-3) -> None:
        """interval: seconds between a frame and its history frame (default
        data.history_interval); tolerance: seconds a call may miss that spacing by."""
        if interval is not None and not interval > 0:
            raise ModelInputError(f"interval: must be positive, got {interval}")
        self.model = model.eval()
        self.interval = model.config.data.history_interval if interval is None else interval
        self.tolerance = tolerance
        self.last_output: MomWorldOutput | None = None
        self.reset()

    @classmethod
    def from_run(cls, path: str | Path, interval: float | None = None,
                 map_location: str | torch.device = "cpu",
                 inference: tuple[str, ...] = ()) -> StreamingPlanner:
        """The planner of a run folder (its best, else last, checkpoint) or a `.safetensors`
        checkpoint; raises CheckpointError naming the file when there is none. inference:
        "key=value" overrides of its inference settings (`momworld.model.io.INFERENCE_KEYS`,
        e.g. the weights of the score S_i; ValueError for any other key)."""
        from momworld.model.io import load_weights

        return cls(load_weights(path, map_location, inference), interval)

    @property
    def config(self):
        return self.model.config

    def reset(self) -> None:
        """Forget every earlier call (a scene boundary)."""
        self._calls: deque[tuple[float, torch.Tensor]] = deque()  # (time, Q (B, Q, D))
        self.last_valid = torch.zeros(0)
        self.last_time: float | None = None

    def _history(self, time: float, queries: torch.Tensor) -> torch.Tensor | None:
        """The queries of the call one interval before `time` (None: there is none), after
        dropping calls too old to be anyone's history."""
        while self._calls and self._calls[0][0] < time - self.interval - self.tolerance:
            self._calls.popleft()
        for then, prev in self._calls:
            if abs(time - then - self.interval) <= self.tolerance \
                    and prev.shape == queries.shape:
                return prev
        return None

    def _clock(self, time: float | None) -> float:
        """time, or (None) one interval after the previous call; a clock that goes backwards
        or stands still starts a new scene."""
        if time is None:
            return 0.0 if self.last_time is None else self.last_time + self.interval
        time = float(time)
        if not np.isfinite(time):
            raise ModelInputError(f"time: must be finite, got {time}")
        if self.last_time is not None and time <= self.last_time:
            self.reset()
        return time

    def _prepare(self, observation) -> Observation:
        device = self.model.vocab.device
        obs = as_observation(observation, self.model.vocab.dtype, device)
        if obs.command.dim() == 0:
            obs = Observation(**{f.name: getattr(obs, f.name).unsqueeze(0)
                                 for f in fields(Observation)})
        inputs = PlannerInputs(obs, obs, torch.zeros(obs.command.shape[:1], device=device))
        check_inputs(inputs, self.model.config)  # the check MomWorld.forward makes
        return obs

    @torch.no_grad()
    def step(self, observation, time: float | None = None) -> torch.Tensor:
        """observation: an `Observation` (or `ObservationArrays`) with leading dims (B,), or
        unbatched (a leading 1 is added); time: seconds on the caller's clock (None: one
        interval after the previous call). Returns the refined plan (B, T, 3) in the current
        ego frame (x forward, y left, heading counter-clockwise)."""
        obs = self._prepare(observation)
        time = self._clock(time)
        queries = self.model.encode(obs)  # (B, Q, D)
        prev = self._history(time, queries)
        valid = torch.full((queries.shape[0],), float(prev is not None), device=queries.device)
        out = self.model.plan(obs, queries, queries if prev is None else prev, valid)
        self._calls.append((time, queries))
        self.last_time, self.last_valid, self.last_output = time, valid, out
        return out.refined_plan


def load_planner(path: str | Path, interval: float | None = None,
                 map_location: str | torch.device = "cpu",
                 inference: tuple[str, ...] = ()) -> StreamingPlanner:
    """`StreamingPlanner.from_run`: a ready streaming planner of a run folder or checkpoint."""
    return StreamingPlanner.from_run(path, interval, map_location, inference)
