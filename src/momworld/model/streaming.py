"""Frame-by-frame planning for deployment and closed loop.

The streaming planner keeps only the previous frame's Scene Queries Q_{t-1} (and its time).
It sets v_t = 0 after `reset()`, when no predecessor exists, or when the time since the
previous frame is not the expected interval (Eq. app_temporal_fallback). Latent state,
momentum and Future World Memory are rebuilt every frame, never carried over.
"""

from __future__ import annotations

import torch

from momworld.data.batch import Observation
from momworld.model.planner import MomWorld, MomWorldOutput

__all__ = ["StreamingPlanner"]


class StreamingPlanner:
    def __init__(self, model: MomWorld, interval: float | None = None,
                 tolerance: float = 1e-3) -> None:
        """interval: expected seconds between frames (default data.history_interval)."""
        self.model = model
        self.interval = model.config.data.history_interval if interval is None else interval
        self.tolerance = tolerance
        self.last_output: MomWorldOutput | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the previous frame (a scene boundary)."""
        self._prev_queries: torch.Tensor | None = None
        self._prev_time: float | None = None
        self.last_valid = torch.zeros(0)

    def _history_valid(self, time: float | None, batch: int) -> torch.Tensor:
        valid = self._prev_queries is not None and self._prev_queries.shape[0] == batch
        if valid and (time is not None or self._prev_time is not None):
            valid = (time is not None and self._prev_time is not None
                     and abs(time - self._prev_time - self.interval) <= self.tolerance)
        return torch.full((batch,), float(valid))

    @torch.no_grad()
    def step(self, observation: Observation, time: float | None = None) -> torch.Tensor:
        """observation with leading dims (B,) (or unbatched: a leading 1 is added); time in
        seconds (None: frames are assumed to arrive at the expected interval). Returns the
        refined plan (B, T, 3) in the current ego frame."""
        if observation.command.dim() == 0:
            observation = Observation(**{k: v.unsqueeze(0) for k, v in vars(observation).items()})
        observation.validate("observation")
        self.model.eval()
        queries = self.model.encode(observation)
        valid = self._history_valid(time, queries.shape[0]).to(queries.device)
        prev = queries if self._prev_queries is None or not bool(valid.any()) \
            else self._prev_queries
        out = self.model.plan(observation, queries, prev, valid)
        self._prev_queries, self._prev_time = queries, time
        self.last_valid, self.last_output = valid, out
        return out.refined_plan
