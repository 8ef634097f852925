"""Ego and agent tracks of one nuScenes scene, keyframes only (2 Hz), through the devkit.

Frames and reference points (the choice the converter's docstring states):
- ego: `ego_pose` is the pose of the vehicle frame (rear axle, x forward) of the keyframe's
  LIDAR_TOP sample_data. The ego track holds the LIDAR_TOP origin on the ground plane with the
  vehicle's yaw: the point whose future the peers' ground-truth plan follows (UniAD / VAD /
  SparseDrive / MomAD build `ego_fut_trajs` from the lidar-to-global poses of the future
  keyframes, expressed in the current lidar frame, and place the ego box 0.5 m ahead of it).
  Its velocity, acceleration and yaw rate come from the CAN bus where the scene has it
  (`can_bus`), else from differences of the keyframe poses.
- agents: `sample_annotation` boxes are global box centres; `size` is (width, length,
  height); yaw from the rotation quaternion (w, x, y, z); velocities are `box_velocity`
  (centred difference over the neighbouring annotations, NaN past the devkit's time limit:
  stored as 0 with the agent still valid).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from momworld.data.nuscenes.can_bus import can_bus_dynamics
from momworld.data.schema import AgentIndex, AgentType, EgoIndex

__all__ = ["SceneTracks", "agent_type", "quaternion_yaw", "scene_tracks"]


def quaternion_yaw(rotation: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (...) yaw about +z in radians."""
    w, x, y, z = np.moveaxis(np.asarray(rotation, np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def agent_type(category: str) -> AgentType:
    """nuScenes category name -> `AgentType` (bicycles and motorcycles ride like bicycles,
    animals walk like pedestrians, movable and static objects are static)."""
    if category in ("vehicle.bicycle", "vehicle.motorcycle"):
        return AgentType.BICYCLE
    if category.startswith("vehicle."):
        return AgentType.VEHICLE
    if category.startswith("human.") or category == "animal":
        return AgentType.PEDESTRIAN
    return AgentType.STATIC


@dataclass
class SceneTracks:
    """times: (T,) seconds from the first keyframe; ego: (T, 8) `EgoIndex`; agents: (T, A, 7)
    `AgentIndex`; valid: (T, A); types: (A,); ids: instance tokens; sample_tokens: T."""

    times: np.ndarray
    timestamps_us: np.ndarray
    ego: np.ndarray
    agents: np.ndarray
    valid: np.ndarray
    types: np.ndarray
    ids: list[str]
    sample_tokens: list[str]
    lidar_offset: np.ndarray
    dynamics: str = "finite_difference"  # of the ego's velocities: or "can_bus"


def _derivative(values: np.ndarray, times: np.ndarray) -> np.ndarray:
    """d values / d t along axis 0 (central inside, one-sided at the ends); (T, ...)."""
    if len(times) < 2:
        return np.zeros_like(values)
    return np.gradient(values, times, axis=0)


def keyframe_tokens(nusc, scene: dict) -> list[str]:
    tokens, token = [], scene["first_sample_token"]
    while token:
        tokens.append(token)
        token = nusc.get("sample", token)["next"]
    return tokens


def _ego_states(nusc, samples: list[dict], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    poses, offsets = [], []
    for sample in samples:
        lidar = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        pose = nusc.get("ego_pose", lidar["ego_pose_token"])
        calib = nusc.get("calibrated_sensor", lidar["calibrated_sensor_token"])
        poses.append([*pose["translation"][:2], quaternion_yaw(np.array(pose["rotation"]))])
        offsets.append(calib["translation"][:2])
    pose = np.asarray(poses, np.float64)  # (T, 3) rear axle x, y, yaw
    offset = np.asarray(offsets, np.float64)  # (T, 2) lidar in the vehicle frame
    cos, sin = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    states = np.zeros((len(samples), len(EgoIndex)))
    states[:, EgoIndex.X] = pose[:, 0] + cos * offset[:, 0] - sin * offset[:, 1]
    states[:, EgoIndex.Y] = pose[:, 1] + sin * offset[:, 0] + cos * offset[:, 1]
    states[:, EgoIndex.HEADING] = pose[:, 2]
    velocity = _derivative(states[:, :2], times)  # (T, 2)
    states[:, EgoIndex.VX: EgoIndex.VY + 1] = velocity
    states[:, EgoIndex.AX: EgoIndex.AY + 1] = _derivative(velocity, times)
    states[:, EgoIndex.YAW_RATE] = _derivative(np.unwrap(pose[:, 2]), times)
    return states, offset.mean(axis=0)


def _agents(nusc, samples: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    column: dict[str, int] = {}
    rows = []  # (t, column, x, y, yaw, vx, vy, length, width)
    types: list[int] = []
    for t, sample in enumerate(samples):
        for token in sample["anns"]:
            ann = nusc.get("sample_annotation", token)
            instance = ann["instance_token"]
            if instance not in column:
                column[instance] = len(column)
                types.append(int(agent_type(ann["category_name"])))
            velocity = np.nan_to_num(nusc.box_velocity(token)[:2], nan=0.0)
            width, length = ann["size"][0], ann["size"][1]
            rows.append((t, column[instance], *ann["translation"][:2],
                         quaternion_yaw(np.array(ann["rotation"])), *velocity, length, width))
    agents = np.zeros((len(samples), len(column), len(AgentIndex)))
    valid = np.zeros((len(samples), len(column)), bool)
    if rows:
        table = np.asarray(rows, np.float64)  # (n, 9)
        t, a = table[:, 0].astype(int), table[:, 1].astype(int)
        agents[t, a] = table[:, 2:]
        valid[t, a] = True
    return agents, valid, np.asarray(types, np.int64), list(column)


def scene_tracks(nusc, scene: dict) -> SceneTracks:
    """The keyframe tracks of one scene record."""
    tokens = keyframe_tokens(nusc, scene)
    samples = [nusc.get("sample", t) for t in tokens]
    stamps = np.array([s["timestamp"] for s in samples], np.int64)
    times = (stamps - stamps[0]) * 1e-6
    ego, offset = _ego_states(nusc, samples, times)
    dynamics = can_bus_dynamics(Path(nusc.dataroot), scene["name"], stamps,
                                ego[:, EgoIndex.HEADING], offset)
    if dynamics is not None:  # (T, 5) vx, vy, ax, ay, yaw rate
        ego[:, EgoIndex.VX:] = dynamics
    agents, valid, types, ids = _agents(nusc, samples)
    return SceneTracks(times, stamps, ego, agents, valid, types, ids, tokens, offset,
                       "can_bus" if dynamics is not None else "finite_difference")
