"""Trajectory prediction consistency (TPC) between consecutive plans, two conventions.

PROTOCOLS.md section 1 and paper Eq. app_tpc. Plans are (B, K, 2) ego-frame waypoints at the
2 Hz protocol steps (waypoint k at time t + 0.5 (k + 1) s, 0-based k).

- "aligned" (`aligned_tpc_distances`): the plan of the previous planning step of the same scene
  is moved from the ego frame at t-1 into the ego frame at t (global poses from
  `SampleMeta.ego_pose`), its first waypoint dropped, so that its waypoint k + 1 and the current
  waypoint k refer to the same absolute time; compared over the K - 1 overlapping waypoints.
  "Previous planning step" means the sample of the same scene whose log step is exactly one
  planning step (`step_ticks` log steps = 0.5 s) earlier. A sample without one (the first
  frame of a scene, a gap, a different sampling interval) has no aligned value: NaN.
- "legacy" (`legacy_tpc_distances`): MomAD's released "Consist" (`planning_eval_roboAD_6s.py`,
  `compute_Consist`), reproduced exactly: L2 between the plans of consecutive COUNTED samples
  as they come in dataset order, no frame transform, no time shift, no scene reset. A sample
  whose GT future is incomplete is skipped (NaN) and does not become the previous plan; the
  first counted sample is compared with an all-zero plan and counted, so its value is |plan|.

Both return per-waypoint distances (B, K) with NaN where there is no counterpart; TPC@T is the
mean over the waypoints up to T (`tpc_at_horizon`).
"""

from __future__ import annotations

import numpy as np

from momworld.data.geometry import rotate

__all__ = ["aligned_tpc_distances", "legacy_tpc_distances", "predecessor_index",
           "tpc_at_horizon", "transform_plans"]


def predecessor_index(scene_index: np.ndarray, time_index: np.ndarray,
                      step_ticks: int) -> np.ndarray:
    """For each sample, the index of the sample of the same scene at `time_index - step_ticks`,
    or -1 where there is none. (B,) int64 each. Duplicate keys: the first occurrence wins."""
    scene_index = np.asarray(scene_index, dtype=np.int64)
    time_index = np.asarray(time_index, dtype=np.int64)
    if step_ticks < 1:
        raise ValueError(f"step_ticks must be >= 1, got {step_ticks}")
    if len(time_index) == 0:
        return np.zeros(0, np.int64)
    t0 = int(time_index.min()) - step_ticks
    span = int(time_index.max()) - t0 + 1
    keys = (scene_index - int(scene_index.min())) * span + (time_index - t0)  # (B,) unique code
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    wanted = keys - step_ticks  # same scene: the time part stays >= 0 by the choice of t0
    pos = np.minimum(np.searchsorted(sorted_keys, wanted), len(keys) - 1)
    found = (sorted_keys[pos] == wanted) & (time_index - step_ticks >= int(time_index.min()))
    return np.where(found, order[pos], -1).astype(np.int64)


def transform_plans(xy: np.ndarray, from_pose: np.ndarray, to_pose: np.ndarray) -> np.ndarray:
    """Move (B, K, 2) points from the frame of global poses `from_pose` (B, 3) into the frame of
    `to_pose` (B, 3). Returns a new array."""
    from_pose = np.asarray(from_pose, dtype=np.float64)
    to_pose = np.asarray(to_pose, dtype=np.float64)
    world = rotate(np.asarray(xy, dtype=np.float64), from_pose[:, None, 2]) + from_pose[:, None, :2]
    return rotate(world - to_pose[:, None, :2], -to_pose[:, None, 2])  # (B, K, 2)


def aligned_tpc_distances(plans_xy: np.ndarray, scene_index: np.ndarray, time_index: np.ndarray,
                          ego_pose: np.ndarray, step_ticks: int) -> np.ndarray:
    """Aligned TPC per waypoint (B, K): column k compares waypoint k of the plan at t with
    waypoint k + 1 of the plan at t-1 in the frame at t; the last column and samples without a
    predecessor are NaN."""
    plans_xy = np.asarray(plans_xy, dtype=np.float64)
    b, k = plans_xy.shape[:2]
    prev = predecessor_index(scene_index, time_index, step_ticks)
    out = np.full((b, k), np.nan)
    has = prev >= 0
    if not has.any() or k < 2:
        return out
    pose = np.asarray(ego_pose, dtype=np.float64)
    prev_plans = transform_plans(plans_xy[prev[has]], pose[prev[has]], pose[has])  # (B', K, 2)
    out[has, :-1] = np.linalg.norm(plans_xy[has, :-1] - prev_plans[:, 1:], axis=-1)
    return out


def legacy_tpc_distances(plans_xy: np.ndarray, counted: np.ndarray | None = None) -> np.ndarray:
    """Legacy (MomAD "Consist") TPC per waypoint (B, K): plain L2 to the plan of the previous
    counted row in dataset order (same waypoint index, no transform, no reset), the first
    counted row against zeros. counted: (B,) bool (default all), e.g. the complete-GT rows;
    rows not counted are NaN."""
    plans_xy = np.asarray(plans_xy, dtype=np.float64)
    counted = np.ones(len(plans_xy), bool) if counted is None else np.asarray(counted, bool)
    if counted.shape != plans_xy.shape[:1]:
        raise ValueError(f"counted: expected shape {plans_xy.shape[:1]}, got {counted.shape}")
    out = np.full(plans_xy.shape[:2], np.nan)
    rows = np.flatnonzero(counted)
    kept = plans_xy[rows]  # (C, K, 2)
    previous = np.concatenate([np.zeros_like(kept[:1]), kept[:-1]])  # the row before, zeros first
    out[rows] = np.linalg.norm(kept - previous, axis=-1)
    return out


def tpc_at_horizon(distances: np.ndarray, step_times: np.ndarray, horizon: float) -> np.ndarray:
    """Per-sample TPC@T (B,): mean of the available per-waypoint distances at times <= T
    (Eq. app_tpc); NaN for a sample with none."""
    cols = np.asarray(step_times) <= horizon + 1e-9
    d = np.asarray(distances)[:, cols]
    n = np.isfinite(d).sum(-1)
    total = np.where(np.isfinite(d), d, 0.0).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)
