"""Ego dynamics from the nuScenes CAN bus expansion, where a scene has it.

The `pose` messages (50 Hz in the real data) give the vehicle's velocity, acceleration and
rotation rate in the vehicle frame (rear axle, x forward). They are interpolated at the
keyframe times and moved to the ego's reference point `r` (the LIDAR_TOP origin) as a rigid
body: v + w x r, a - w^2 r (the angular acceleration term is dropped: the bus has no yaw
acceleration), then rotated into the global frame with the keyframe's heading. Scenes without
CAN data (the devkit's blacklist, or no file) keep the finite differences of the poses.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

__all__ = ["can_bus_dynamics", "pose_message", "rear_axle_motion"]


def _messages(dataroot: Path, scene_name: str) -> list[dict] | None:
    if not (dataroot / "can_bus" / f"{scene_name}_pose.json").is_file():
        return None
    from nuscenes.can_bus.can_bus_api import NuScenesCanBus

    with contextlib.redirect_stdout(io.StringIO()):
        bus = NuScenesCanBus(dataroot=str(dataroot))
    if int(scene_name[-4:]) in bus.can_blacklist:
        return None
    messages = bus.get_messages(scene_name, "pose", print_warnings=False)
    return messages or None


def can_bus_dynamics(dataroot: Path, scene_name: str, timestamps_us: np.ndarray,
                     heading: np.ndarray, offset: np.ndarray) -> np.ndarray | None:
    """(T, 5) global vx, vy, ax, ay and yaw rate of the reference point `offset` (2,) (vehicle
    frame) at the keyframe times (T,) us with headings (T,); None without CAN data."""
    messages = _messages(Path(dataroot), scene_name)
    if messages is None:
        return None
    times = np.array([m["utime"] for m in messages], np.float64)
    order = np.argsort(times)
    rows = np.array([[*m["vel"][:2], *m["accel"][:2], m["rotation_rate"][2]]
                     for m in messages], np.float64)[order]  # (M, 5)
    at = np.asarray(timestamps_us, np.float64)
    value = np.stack([np.interp(at, times[order], rows[:, k]) for k in range(5)], axis=1)
    omega = value[:, 4]
    rx, ry = offset
    v = np.stack([value[:, 0] - omega * ry, value[:, 1] + omega * rx], axis=1)  # (T, 2)
    a = value[:, 2:4] - (omega ** 2)[:, None] * np.array([rx, ry])
    cos, sin = np.cos(heading), np.sin(heading)

    def rotate(xy: np.ndarray) -> np.ndarray:
        return np.stack([cos * xy[:, 0] - sin * xy[:, 1], sin * xy[:, 0] + cos * xy[:, 1]], 1)

    return np.concatenate([rotate(v), rotate(a), omega[:, None]], axis=1)


def rear_axle_motion(velocity: np.ndarray, accel: np.ndarray, heading: np.ndarray,
                     omega: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `can_bus_dynamics`' move: global (T, 2) velocity and acceleration of the
    reference point -> vehicle-frame (T, 2) velocity and acceleration of the rear axle."""
    cos, sin = np.cos(heading), np.sin(heading)

    def unrotate(xy: np.ndarray) -> np.ndarray:
        return np.stack([cos * xy[:, 0] + sin * xy[:, 1], -sin * xy[:, 0] + cos * xy[:, 1]], 1)

    rx, ry = offset
    v, a = unrotate(velocity), unrotate(accel)
    v_rear = np.stack([v[:, 0] + omega * ry, v[:, 1] - omega * rx], axis=1)
    a_rear = a + (omega ** 2)[:, None] * np.array([rx, ry])
    return v_rear, a_rear


def pose_message(utime: int, xy: np.ndarray, heading: float, v_rear: np.ndarray,
                 a_rear: np.ndarray, omega: float) -> dict:
    """One CAN bus `pose` message (the fields the converter and the devkit read)."""
    return {"utime": int(utime), "pos": [float(xy[0]), float(xy[1]), 0.0],
            "orientation": [float(np.cos(heading / 2)), 0.0, 0.0, float(np.sin(heading / 2))],
            "vel": [float(v_rear[0]), float(v_rear[1]), 0.0],
            "accel": [float(a_rear[0]), float(a_rear[1]), 0.0],
            "rotation_rate": [0.0, 0.0, float(omega)]}
