"""Navigation commands.

Two conventions exist (PROTOCOLS.md section 1):

- the route command of a SUMO log (`momworld.data.sumo.routing.route_commands`): the next
  turn on the ego's route within a look-ahead distance;
- the nuScenes-style command: left / right / straight from the lateral offset of the future
  endpoint in the current ego frame, threshold 2 m (`endpoint_command`).
"""

from __future__ import annotations

import numpy as np

from momworld.data.schema import Command

__all__ = ["ENDPOINT_THRESHOLD", "endpoint_command", "endpoint_commands"]

ENDPOINT_THRESHOLD = 2.0


def endpoint_command(future_xy_local: np.ndarray, threshold: float = ENDPOINT_THRESHOLD) -> Command:
    """The nuScenes-style command of one ego future.

    future_xy_local: (T, 2) future ego positions in the current ego frame (x forward, y left);
    only the last one (the endpoint) counts. LEFT if its lateral offset y >= threshold, RIGHT if
    y <= -threshold, STRAIGHT otherwise.
    """
    xy = np.asarray(future_xy_local, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[-1] != 2 or xy.shape[0] == 0:
        raise ValueError(f"future_xy_local: expected shape (T, 2) with T >= 1, got {xy.shape}")
    return Command(int(endpoint_commands(xy[None], threshold)[0]))


def endpoint_commands(future_xy_local: np.ndarray,
                      threshold: float = ENDPOINT_THRESHOLD) -> np.ndarray:
    """Batched `endpoint_command`: (B, T, 2) -> (B,) int64 `Command` values."""
    lateral = np.asarray(future_xy_local, dtype=np.float64)[:, -1, 1]  # (B,)
    out = np.full(lateral.shape, int(Command.STRAIGHT), np.int64)
    out[lateral >= threshold] = int(Command.LEFT)
    out[lateral <= -threshold] = int(Command.RIGHT)
    return out
