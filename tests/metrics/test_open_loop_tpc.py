"""TPC: aligned (transform, shift, reset) against legacy, on a perfectly consistent planner."""

from __future__ import annotations

import numpy as np
import pytest

from momworld.data.geometry import pose_to_local
from momworld.metrics import (
    aligned_tpc_distances,
    evaluate_open_loop,
    legacy_tpc_distances,
    tpc_at_horizon,
)
from momworld.metrics.tpc import predecessor_index

K = 12  # 6 s at 2 Hz
TICKS = 5  # 0.5 s at a 0.1 s log step


def _arc(s: np.ndarray, radius: float = 40.0) -> np.ndarray:
    """Global poses (..., 3) on a circle, by arc length s."""
    ang = s / radius
    return np.stack([radius * np.sin(ang), radius * (1 - np.cos(ang)), ang], -1)


def _consistent_scene(num_frames: int, speed: float = 8.0, offset: float = 0.0):
    """A planner whose plan at every t is the same absolute future (an accelerating drive on
    an arc), expressed in the ego frame at t. Returns plans (B, K, 2), ego poses (B, 3), time
    indices (B,)."""
    def arc_length(t):
        return offset + speed * t + 0.5 * 1.5 * t ** 2

    times = np.arange(num_frames) * 0.5
    poses = _arc(arc_length(times))  # (B, 3)
    future = arc_length(times[:, None] + 0.5 * np.arange(1, K + 1))  # (B, K)
    plans = np.stack([pose_to_local(_arc(future[i]), poses[i])[:, :2]
                      for i in range(num_frames)])
    return plans, poses, np.arange(num_frames) * TICKS


def test_consistent_planner_aligned_is_zero_legacy_is_not():
    plans, poses, times = _consistent_scene(6)
    aligned = aligned_tpc_distances(plans, np.zeros(6), times, poses, TICKS)
    assert np.isnan(aligned[0]).all()  # the first frame of a scene is skipped
    assert np.isnan(aligned[:, -1]).all()  # the last waypoint has no counterpart
    np.testing.assert_allclose(aligned[1:, :-1], 0.0, atol=1e-9)
    legacy = legacy_tpc_distances(plans)
    assert np.nanmean(legacy[1:]) > 0.5  # the plans change shape as the ego speeds up


def test_through_evaluator_at_horizons():
    plans, poses, times = _consistent_scene(5)
    gt = plans.copy()
    res = evaluate_open_loop(plans, gt, np.zeros((5, K, 1, 5)), np.zeros((5, K, 1), bool),
                             np.zeros(5, np.int64), times, poses)
    for h in (4.0, 5.0, 6.0):
        assert res.tpc_at(h, "aligned") == pytest.approx(0.0, abs=1e-9)
        assert res.tpc_at(h, "legacy") > 1.0
    s = res.summary()
    assert set(k for k in s if k.startswith("tpc_aligned")) == {
        *(f"tpc_aligned_{h}s" for h in range(1, 7)), "tpc_aligned_avg_evaluator",
        "tpc_aligned_avg_shown"}
    assert s["tpc_legacy_avg_shown"] == pytest.approx(np.mean([s[f"tpc_legacy_{h}s"]
                                                               for h in (4, 5, 6)]))
    assert s["tpc_legacy_avg_evaluator"] == pytest.approx(np.mean([s[f"tpc_legacy_{h}s"]
                                                                   for h in (1, 2, 3)]))


def test_scene_reset_gaps_and_order():
    a_plans, a_poses, a_times = _consistent_scene(4)
    b_plans, b_poses, b_times = _consistent_scene(4, offset=300.0)
    plans = np.concatenate([a_plans, b_plans])
    poses = np.concatenate([a_poses, b_poses])
    scenes = np.repeat([3, 7], 4)
    times = np.concatenate([a_times, b_times])
    aligned = aligned_tpc_distances(plans, scenes, times, poses, TICKS)
    has = np.isfinite(aligned[:, 0])
    np.testing.assert_array_equal(has, [0, 1, 1, 1, 0, 1, 1, 1])  # both scenes reset
    legacy = legacy_tpc_distances(plans)
    assert np.isfinite(legacy[4]).all()  # legacy runs straight across the boundary
    np.testing.assert_allclose(legacy[4], np.linalg.norm(plans[4] - plans[3], axis=-1))
    # a gap (a missing frame) means no predecessor: skipped, not compared over 1 s
    keep = np.array([1, 1, 0, 1, 1, 1, 1, 1], bool)
    gapped = aligned_tpc_distances(plans[keep], scenes[keep], times[keep], poses[keep], TICKS)
    np.testing.assert_array_equal(np.isfinite(gapped[:, 0]), [0, 1, 0, 0, 1, 1, 1])
    # aligned values do not depend on the dataset order
    perm = np.random.default_rng(0).permutation(8)
    shuffled = aligned_tpc_distances(plans[perm], scenes[perm], times[perm], poses[perm], TICKS)
    np.testing.assert_array_equal(np.isfinite(shuffled), np.isfinite(aligned[perm]))
    np.testing.assert_allclose(np.nan_to_num(shuffled), np.nan_to_num(aligned[perm]))


def test_aligned_hand_computation_with_a_turned_predecessor():
    # previous frame: ego at the origin heading +90 deg; current: at (0, 1) heading +90 deg.
    poses = np.array([[0.0, 0.0, np.pi / 2], [0.0, 1.0, np.pi / 2]])
    prev = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])  # along its own x: global (0, 1..3)
    cur = np.array([[1.0, 0.5], [2.0, 0.0], [3.0, 0.0]])
    d = aligned_tpc_distances(np.stack([prev, cur]), np.zeros(2), np.array([0, 5]), poses, 5)
    # prev waypoints 2, 3 in the current frame: (1, 0), (2, 0)
    np.testing.assert_allclose(d[1], [0.5, 0.0, np.nan], atol=1e-12)
    np.testing.assert_allclose(tpc_at_horizon(d, np.array([0.5, 1.0, 1.5]), 1.5), [np.nan, 0.25])


def test_predecessor_index_basic():
    idx = predecessor_index(np.array([0, 0, 1, 0, 1]), np.array([10, 5, 5, 15, 0]), 5)
    np.testing.assert_array_equal(idx, [1, -1, 4, 0, -1])
    assert predecessor_index(np.zeros(0), np.zeros(0), 5).shape == (0,)
