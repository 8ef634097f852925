"""Open-loop L2 / collision against hand computations, both conventions; yaw rule; SAT."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from shapely.geometry import Polygon

from momworld.data.geometry import box_corners
from momworld.data.schema import Command
from momworld.metrics import (
    boxes_overlap,
    ego_box_corners,
    evaluate_open_loop,
    open_loop_markdown,
    protocol_step_indices,
    waypoint_yaw,
)


def _meta(b: int):
    return dict(scene_index=np.zeros(b, np.int64), time_index=np.arange(b) * 5,
                ego_pose=np.zeros((b, 3)))


def _no_boxes(b: int, t: int):
    return np.zeros((b, t, 1, 5)), np.zeros((b, t, 1), bool)


def _l2_case():
    gt = np.stack([np.linspace(5, 20, 4), np.zeros(4)], -1)[None].repeat(2, 0)  # (2, 4, 2)
    err = np.array([[1.0, 2.0, 3.0, 4.0], [1.0, 0.0, 1.0, 2.0]])  # per-step L2 by design
    pred = gt + err[..., None] * np.array([0.6, 0.8])  # 3-4-5: Euclidean, not per axis
    return pred, gt


def test_l2_both_conventions_match_hand_computation():
    pred, gt = _l2_case()
    res = evaluate_open_loop(pred, gt, *_no_boxes(2, 4), **_meta(2))
    # per-step means over samples: [1, 1, 2, 3]; horizons 1 s (step 2) and 2 s (step 4)
    assert res.horizons == (1.0, 2.0)
    assert res.l2_at(1.0, "uniad") == pytest.approx(1.0)
    assert res.l2_at(2.0, "uniad") == pytest.approx(3.0)
    assert res.l2_at(1.0, "stp3") == pytest.approx(1.0)
    assert res.l2_at(2.0, "stp3") == pytest.approx(1.75)
    s = res.summary()
    assert s["l2_uniad_avg_shown"] == pytest.approx(2.0)
    assert s["l2_stp3_avg_shown"] == pytest.approx(1.375)
    assert s["l2_stp3_avg_evaluator"] == pytest.approx(1.375)  # 1-3 s: only 1 and 2 s here
    np.testing.assert_allclose(res.l2, [[1, 2, 3, 4], [1, 0, 1, 2]], atol=1e-12)


def test_10hz_input_uses_the_protocol_steps():
    pred2, gt2 = _l2_case()
    rng = np.random.default_rng(0)
    pred = rng.normal(size=(2, 20, 3)) * 50
    gt = rng.normal(size=(2, 20, 3)) * 50
    idx = protocol_step_indices(20, 0.1)
    np.testing.assert_array_equal(idx, [4, 9, 14, 19])
    pred[:, idx, :2], gt[:, idx, :2] = pred2, gt2
    res = evaluate_open_loop(pred, gt, *_no_boxes(2, 20), **_meta(2), waypoint_interval=0.1)
    assert res.l2_at(2.0, "stp3") == pytest.approx(1.75)
    assert res.l2_at(2.0, "uniad") == pytest.approx(3.0)
    with pytest.raises(ValueError, match="protocol step"):
        protocol_step_indices(10, 0.3)


def test_future_mask_excludes_samples():
    pred, gt = _l2_case()
    res = evaluate_open_loop(pred, gt, *_no_boxes(2, 4), **_meta(2),
                             future_mask=np.array([[1, 1, 1, 1], [1, 1, 1, 0]]))
    assert res.num_samples == 1
    assert res.l2_at(2.0, "uniad") == pytest.approx(4.0)
    assert res.l2_at(2.0, "stp3") == pytest.approx(2.5)


def test_waypoint_yaw_central_differences_and_straight_ahead_rule():
    xy = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(waypoint_yaw(xy), [np.pi / 4, 3 * np.pi / 4, np.pi])
    short = np.array([[0.1, 0.2], [0.2, 0.3], [0.3, 0.1]])  # first-last 0.22 m apart
    np.testing.assert_array_equal(waypoint_yaw(short), [0.0, 0.0, 0.0])
    # a lateral creep with first and last waypoints 0.4 m apart: straight ahead, not 90 deg
    creep = np.array([[0.0, 0.1], [0.0, 0.3], [0.0, 0.5]])
    np.testing.assert_array_equal(waypoint_yaw(creep), [0.0, 0.0, 0.0])


def test_ego_box_is_shifted_half_a_metre_ahead():
    corners = ego_box_corners(np.array([[5.0, 0.0], [10.0, 0.0]]))
    assert corners.shape == (2, 4, 2)
    np.testing.assert_allclose(corners[0, :, 0].max(), 5.5 + 2.042)
    np.testing.assert_allclose(corners[0, :, 0].min(), 5.5 - 2.042)
    np.testing.assert_allclose(corners[0, :, 1].max(), 0.925)


def test_collision_touching_counts_and_gt_collisions_are_excluded():
    gt = np.array([[[5.0, 0.0], [10.0, 0.0]]] * 3)  # (3, 2, 2)
    pred = gt.copy()
    gt[0] = [[5.0, -3.0], [10.0, -3.0]]  # the expert keeps clear of sample 0's boxes
    pred[2] = [[5.0, 5.0], [10.0, 10.0]]  # yaw 45 deg at both steps
    boxes = np.zeros((3, 2, 2, 5))
    mask = np.zeros((3, 2, 2), bool)
    boxes[0, 0, 0], mask[0, 0, 0] = [5.5, 0.925 + 1.0, 0.0, 2.0, 2.0], True  # touches: collides
    boxes[0, 1, 0], mask[0, 1, 0] = [10.5, 0.935 + 1.0, 0.0, 2.0, 2.0], True  # 1 cm gap: no
    boxes[2, 0, 0], mask[2, 0, 0] = [5.0, 5.0, 0.3, 4.0, 2.0], True  # on the prediction
    boxes[2, 1, 0], mask[2, 1, 0] = [10.5, 0.0, 0.0, 4.0, 2.0], True  # on the GT: step excluded
    boxes[2, 1, 1], mask[2, 1, 1] = [10.0, 10.0, 0.0, 4.0, 2.0], True  # hit, but not counted
    boxes[1, :, 1] = [5.5, 0.0, 0.0, 4.0, 2.0]  # masked out: ignored
    res = evaluate_open_loop(pred, gt, boxes, mask, **_meta(3))
    np.testing.assert_array_equal(res.collided, [[True, False], [False, False], [True, True]])
    np.testing.assert_array_equal(res.counted, [[True, True], [True, True], [True, False]])
    # momworld rate (GT-clear samples): 2/3 and 0/2; sparsedrive rate (all samples): 2/3, 0/3
    assert res.collision_at(1.0, "uniad", "momworld") == pytest.approx(0.0)
    assert res.collision_at(1.0, "stp3", "momworld") == pytest.approx(100.0 / 3.0)
    assert res.collision_at(0.5, "uniad") == pytest.approx(200.0 / 3.0)
    assert res.collision_at(1.0, "stp3", "sparsedrive") == pytest.approx(100.0 / 3.0)
    assert res.obj_col_at(1.0, "uniad") == pytest.approx(100.0 / 3.0)  # sample 2's GT at 1 s


def test_sat_agrees_with_shapely_on_random_boxes():
    rng = np.random.default_rng(1)
    n = 400
    params = [rng.uniform(-4, 4, (2, n)), rng.uniform(-4, 4, (2, n)), rng.uniform(-3.2, 3.2, (2, n)),
              rng.uniform(0.5, 5, (2, n)), rng.uniform(0.5, 3, (2, n))]
    a = box_corners(*(p[0] for p in params))  # (n, 4, 2)
    b = box_corners(*(p[1] for p in params))
    fast = boxes_overlap(a, b)
    slow = np.array([Polygon(a[i]).intersects(Polygon(b[i])) for i in range(n)])
    np.testing.assert_array_equal(fast, slow)
    assert 0.2 < fast.mean() < 0.8  # both outcomes exercised


def test_inputs_are_not_mutated_and_torch_is_accepted():
    pred, gt = _l2_case()
    boxes, mask = _no_boxes(2, 4)
    boxes[:, :, 0] = [30.0, 30.0, 0.0, 4.0, 2.0]
    args = [torch.tensor(pred), torch.tensor(gt), torch.tensor(boxes), torch.tensor(mask)]
    before = [a.clone() for a in args]
    meta = {k: torch.tensor(v) for k, v in _meta(2).items()}
    res = evaluate_open_loop(*args, **meta)
    for a, b in zip(args, before):
        assert torch.equal(a, b)
    np_args = [pred, gt, boxes, mask]
    copies = [x.copy() for x in np_args]
    evaluate_open_loop(*np_args, **_meta(2))
    for a, b in zip(np_args, copies):
        np.testing.assert_array_equal(a, b)
    assert res.l2_at(2.0, "uniad") == pytest.approx(3.0)


def test_subset_by_command_and_table_labels():
    gt = np.zeros((2, 12, 2))
    gt[:, :, 0] = np.arange(1, 13) * 2.0
    gt[1, :, 1] = np.linspace(0, 4.0, 12)  # ends 4 m to the left: a left turn
    pred = gt + np.array([[[0.0, 1.0]], [[0.0, 3.0]]])
    res = evaluate_open_loop(pred, gt, *_no_boxes(2, 12), **_meta(2))
    np.testing.assert_array_equal(res.command, [Command.STRAIGHT, Command.LEFT])
    turning = res.subset(res.command != Command.STRAIGHT)
    assert turning.num_samples == 1
    assert turning.l2_at(6.0, "uniad") == pytest.approx(3.0)
    assert res.horizons == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert res.tpc_horizons == (4.0, 5.0, 6.0)
    text = open_loop_markdown(res, "val")
    for label in ("L2 (m), stp3 prefix-mean", "L2 (m), uniad at T", "Collision (%), stp3",
                  "sparsedrive rate", "momworld rate", "obj_col", "point_col",
                  "TPC (m), aligned", "TPC (m), legacy", "Avg 1-6 s (shown)",
                  "Avg 4-6 s (shown)", "Avg 1-3 s (evaluator)"):
        assert label in text


def test_bad_input_is_named():
    pred, gt = _l2_case()
    pred[0, 1, 0] = np.nan
    with pytest.raises(ValueError, match="plans"):
        evaluate_open_loop(pred, gt, *_no_boxes(2, 4), **_meta(2))
    with pytest.raises(ValueError, match="must both be"):
        evaluate_open_loop(pred[:, :3], gt, *_no_boxes(2, 4), **_meta(2))


def test_collision_per_step_agrees_with_shapely_brute_force():
    from momworld.metrics import collision_per_step

    rng = np.random.default_rng(2)
    b, k, e = 6, 4, 10
    xy = np.cumsum(rng.normal([2.0, 0.0], 1.0, (b, k, 2)), 1)
    boxes = np.concatenate([rng.uniform(-4, 12, (b, k, e, 2)), rng.uniform(-3, 3, (b, k, e, 1)),
                            rng.uniform(0.5, 6, (b, k, e, 2))], -1)
    mask = rng.random((b, k, e)) < 0.7
    fast = collision_per_step(xy, boxes, mask)
    ego = ego_box_corners(xy)
    other = box_corners(*np.moveaxis(boxes, -1, 0))
    slow = np.array([[any(mask[i, j, n] and Polygon(ego[i, j]).intersects(Polygon(other[i, j, n]))
                          for n in range(e)) for j in range(k)] for i in range(b)])
    np.testing.assert_array_equal(fast, slow)
    assert 0.1 < fast.mean() < 0.9
