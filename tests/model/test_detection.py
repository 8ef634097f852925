"""Detection head and its Hungarian-matched set loss on hand-built cases."""

from __future__ import annotations

import math

import pytest
import torch

from momworld.data.schema import AgentType
from momworld.model.detection import (NO_OBJECT, XY_SCALE, DetectionHead, DetectionOutput,
                                      detection_loss, encode_boxes, hungarian_match)

BIG = 20.0  # logit of a confident class


def _agents() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One sample, three slots: a car at (10, 2), a pedestrian at (-5, 4), an empty slot."""
    agents = torch.zeros(1, 3, 7)
    agents[0, 0] = torch.tensor([10.0, 2.0, 0.3, 5.0, 0.0, 4.5, 1.8])
    agents[0, 1] = torch.tensor([-5.0, 4.0, -1.2, 0.0, 1.0, 0.6, 0.6])
    types = torch.tensor([[AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.VEHICLE]])
    return agents, types, torch.tensor([[True, True, False]])


def _perfect(agents: torch.Tensor, types: torch.Tensor) -> DetectionOutput:
    """Three queries: query 2 is the car, query 0 the pedestrian, query 1 nothing."""
    boxes = encode_boxes(agents)[0]
    pred = torch.stack([boxes[1], torch.tensor([30.0, -30, 0, 1, 0, 0, 0, 0]), boxes[0]])[None]
    logits = torch.zeros(1, 3, len(AgentType) + 1)
    logits[0, 0, types[0, 1]] = BIG
    logits[0, 1, NO_OBJECT] = BIG
    logits[0, 2, types[0, 0]] = BIG
    return DetectionOutput(pred, logits)


def test_hungarian_finds_the_permutation():
    agents, types, mask = _agents()
    (queries, slots), = hungarian_match(_perfect(agents, types), encode_boxes(agents), types,
                                        mask)
    assert sorted(zip(queries.tolist(), slots.tolist())) == [(0, 1), (2, 0)]


def test_perfect_predictions_cost_nothing_and_errors_cost_their_l1():
    agents, types, mask = _agents()
    out = _perfect(agents, types)
    terms = detection_loss(out, agents, types, mask)
    assert terms["det_box"] == pytest.approx(0.0, abs=1e-6)
    assert terms["det_cls"] < 1e-6
    shifted = DetectionOutput(out.boxes.clone(), out.logits)
    shifted.boxes[0, 2, 0] += 3.0  # the car 3 m too far ahead: 0.3 on one of two matches
    assert detection_loss(shifted, agents, types, mask)["det_box"] == pytest.approx(
        3.0 / XY_SCALE / 2, rel=1e-5)


def test_unmatched_queries_learn_no_object_and_classes_count():
    agents, types, mask = _agents()
    out = _perfect(agents, types)
    wrong = DetectionOutput(out.boxes, out.logits.clone())
    wrong.logits[0, 1] = 0.0
    wrong.logits[0, 1, AgentType.VEHICLE] = BIG  # a false positive
    cls = detection_loss(wrong, agents, types, mask)["det_cls"]
    # one query of weight 0.1 with CE ~ BIG, averaged over weights 1 + 0.1 + 1
    assert cls == pytest.approx(0.1 * BIG / 2.1, rel=1e-3)


def test_empty_scenes_give_a_finite_loss_with_a_graph():
    agents, types, mask = _agents()
    head = DetectionHead(16)
    out = head(torch.randn(1, 3, 16, requires_grad=True), torch.zeros(3, 2))
    terms = detection_loss(out, agents, types, torch.zeros_like(mask))
    assert terms["det_box"] == 0 and math.isfinite(terms["det"].item())
    terms["det"].backward()
    assert head.cls.weight.grad.abs().sum() > 0


def test_head_predicts_around_its_anchors():
    head = DetectionHead(8)
    for p in head.box.parameters():
        torch.nn.init.zeros_(p)
    anchors = torch.tensor([[5.0, -3.0], [0.0, 12.0]])
    out = head(torch.randn(2, 2, 8), anchors)
    assert torch.equal(out.boxes[..., :2], anchors.expand(2, -1, -1))
