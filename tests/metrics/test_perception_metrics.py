"""Detection mAP and map Chamfer AP on hand-built frames."""

from __future__ import annotations

import numpy as np
import pytest

from momworld.metrics.perception import (FrameDetections, FrameMap, average_precision,
                                         chamfer_distance, detection_frames, detection_map,
                                         map_ap, map_frames)


def test_average_precision_by_hand():
    # two ground truths; ranked hit, miss, hit: precision 1 at recall 0.5, 2/3 at recall 1
    ap = average_precision(np.array([0.9, 0.8, 0.7]), np.array([True, False, True]), 2)
    assert ap == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)
    assert np.isnan(average_precision(np.zeros(0), np.zeros(0, bool), 0))


def _frame(centres, scores, classes, gt, gt_classes):
    return FrameDetections(np.asarray(centres, float).reshape(-1, 2), np.asarray(scores, float),
                           np.asarray(classes), np.asarray(gt, float).reshape(-1, 2),
                           np.asarray(gt_classes))


def test_detection_map_thresholds_and_classes():
    gt = [[10.0, 0.0], [0.0, 5.0]]
    exact = _frame(gt, [0.9, 0.8], [0, 1], gt, [0, 1])
    assert detection_map([exact])["mAP"] == pytest.approx(1.0)
    # the car 1.5 m off: found at 2 m and 4 m only; the pedestrian exact
    off = _frame([[11.5, 0.0], [0.0, 5.0]], [0.9, 0.8], [0, 1], gt, [0, 1])
    res = detection_map([off])
    assert [res[f"ap/0/{t}"] for t in ("0.5", "1", "2", "4")] == [0.0, 0.0, 1.0, 1.0]
    assert res["mAP"] == pytest.approx((2 + 4) / 8)
    wrong_class = _frame(gt, [0.9, 0.8], [1, 0], gt, [0, 1])
    assert detection_map([wrong_class])["mAP"] == 0.0


def test_one_prediction_takes_one_ground_truth_across_frames():
    a = _frame([[0.0, 0.0], [0.1, 0.0]], [0.9, 0.8], [0, 0], [[0.0, 0.0]], [0])
    b = _frame([], [], [], [[3.0, 3.0]], [0])  # a missed car in another frame
    res = detection_map([a, b], thresholds=(1.0,))
    assert res["ap/0/1"] == pytest.approx(0.5)  # recall 1/2 at precision 1; the duplicate misses


def test_chamfer_and_map_ap():
    line = np.stack([np.linspace(0, 10, 11), np.zeros(11)], axis=-1)
    shifted = line + [0.0, 1.2]
    assert chamfer_distance(line[None], shifted[None])[0, 0] == pytest.approx(1.2)
    res = map_ap([FrameMap(np.stack([shifted]), np.array([0.9]), line[None])])
    assert res["ap/0.5"] == 0.0 and res["ap/1"] == 0.0 and res["ap/1.5"] == 1.0
    assert res["mAP"] == pytest.approx(1 / 3)


def test_frames_from_model_outputs_score_exact_heads_as_perfect():
    import torch

    from momworld.model.detection import encode_boxes
    from momworld.model.map_head import resample_polylines

    agents = torch.zeros(1, 3, 7)
    agents[0, :2, :2] = torch.tensor([[8.0, 1.0], [-4.0, 3.0]])
    types, mask = torch.tensor([[0, 1, 0]]), torch.tensor([[True, True, False]])
    logits = torch.full((1, 3, 5), -20.0)
    logits[0, 0, 0] = logits[0, 1, 1] = logits[0, 2, 4] = 20.0  # query 2: no object
    boxes = encode_boxes(agents)
    frames = detection_frames(boxes, logits, agents, types, mask)
    assert detection_map(frames)["mAP"] == pytest.approx(1.0)
    lines = torch.stack([torch.linspace(0, 9, 4), torch.zeros(4)], -1)[None, None]  # (1, 1, 4, 2)
    pred = resample_polylines(lines, 4)
    res = map_ap(map_frames(pred, torch.tensor([[5.0]]), lines, torch.tensor([[True]])))
    assert res["mAP"] == pytest.approx(1.0)
