"""OpenScene log pickles: read, checked, and turned into arrays.

An OpenScene log (`<log name>.pkl`) is a plain pickle of a list of frame dicts at 2 Hz, in
time order. The fields read here, with the meaning navsim's dataloader gives them
(`navsim/common/dataclasses.py`, `Scene._build_ego_status` / `_build_annotations`):
- `token`, `timestamp` (microseconds), `log_name`, `map_location`, `roadblock_ids` (the route);
- `ego2global_translation` (3,) and `ego2global_rotation` (w, x, y, z): the ego's rear axle in
  the map's projected frame; the heading is the quaternion's yaw;
- `ego_dynamic_state` (vx, vy, ax, ay): rear-axle velocity and acceleration in the ego frame;
- `driving_command` (4,) one-hot: left, straight, right, unknown (momworld's `Command` order);
- `traffic_lights`: (lane connector id, is_red) pairs;
- `anns`: `gt_boxes` (N, 7) x, y, z, length, width, height, yaw, relative to the ego rear axle
  with the yaw relative to the ego heading; `gt_velocity_3d` (N, 3) in the ego's axes (navsim's
  metric cache rotates it by the rear-axle heading into the map frame); `gt_names`,
  `track_tokens`, `instance_tokens`.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.errors import DataError

__all__ = ["FRAME_KEYS", "LOG_DT", "LogFrames", "NavsimError", "check_log", "frame_poses",
           "read_log"]

LOG_DT = 0.5  # OpenScene logs: 2 Hz
_GAP_TOLERANCE = 0.25  # a step may differ from 0.5 s by this fraction
FRAME_KEYS = ("token", "timestamp", "log_name", "map_location", "roadblock_ids",
              "ego2global_translation", "ego2global_rotation", "ego_dynamic_state",
              "driving_command", "traffic_lights", "anns")
ANN_KEYS = ("gt_boxes", "gt_names", "gt_velocity_3d", "track_tokens")


class NavsimError(DataError):
    """An OpenScene log, a scene filter or a nuPlan map is unusable (one line, names the file)."""


@dataclass
class LogFrames:
    """A log's frames (dicts, as stored) and its file."""

    path: Path
    frames: list[dict]

    @property
    def name(self) -> str:
        return self.path.name.removesuffix(".pkl")


def read_log(path: Path) -> LogFrames:
    """Load and check one log pickle; raises `NavsimError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise NavsimError(f"{path}: no such log file")
    try:
        with open(path, "rb") as handle:
            frames = pickle.load(handle)
    except Exception as exc:  # a truncated or foreign file: any unpickling error
        raise NavsimError(f"{path}: not a readable log pickle ({type(exc).__name__})") from None
    log = LogFrames(path, frames)
    check_log(log)
    return log


def check_log(log: LogFrames) -> None:
    """Every frame has the fields above, annotations align, steps are 0.5 s apart."""
    frames = log.frames
    if not isinstance(frames, list) or not frames:
        raise NavsimError(f"{log.path}: expected a non-empty list of frame dicts")
    for k, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise NavsimError(f"{log.path}: frame {k} is a {type(frame).__name__}, not a dict")
        missing = [key for key in FRAME_KEYS if key not in frame]
        if missing:
            raise NavsimError(f"{log.path}: frame {k} has no {', '.join(missing)}")
        anns = frame["anns"]
        lost = [key for key in ANN_KEYS if key not in anns]
        if lost:
            raise NavsimError(f"{log.path}: frame {k} annotations have no {', '.join(lost)}")
        count = len(anns["gt_boxes"])
        if any(len(anns[key]) != count for key in ANN_KEYS):
            raise NavsimError(f"{log.path}: frame {k} annotations differ in length")
    times = np.array([f["timestamp"] for f in frames], np.float64) * 1e-6
    steps = np.diff(times)
    bad = np.flatnonzero(np.abs(steps - LOG_DT) > _GAP_TOLERANCE * LOG_DT)
    if bad.size:
        k = int(bad[0])
        raise NavsimError(f"{log.path}: time gap of {steps[k]:.3f} s between frames {k} and "
                          f"{k + 1} (token {frames[k + 1]['token']}); OpenScene logs are 2 Hz")


def _yaw(quaternion) -> float:
    w, x, y, z = (float(q) for q in quaternion)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def frame_poses(frames: list[dict]) -> np.ndarray:
    """(F, 3) rear-axle poses x, y, heading in the map frame."""
    return np.array([[f["ego2global_translation"][0], f["ego2global_translation"][1],
                      _yaw(f["ego2global_rotation"])] for f in frames], np.float64)
