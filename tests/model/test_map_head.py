"""Online-map head and its Hungarian-matched set loss on hand-built cases."""

from __future__ import annotations

import pytest
import torch

from momworld.model.map_head import XY_SCALE, MapHead, MapOutput, map_loss, resample_polylines

M = 5


def _lines() -> tuple[torch.Tensor, torch.Tensor]:
    """One sample: a lane along +x at y = 0 and one along +y at x = 10 (P = 3), one padding."""
    pts = torch.zeros(1, 3, 3, 2)
    pts[0, 0] = torch.tensor([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    pts[0, 1] = torch.tensor([[10.0, 0.0], [10.0, 5.0], [10.0, 10.0]])
    return pts, torch.tensor([[True, True, False]])


def test_resample_keeps_ends_and_spacing():
    pts, _ = _lines()
    five = resample_polylines(pts, M)
    assert five.shape == (1, 3, M, 2)
    assert torch.allclose(five[0, 0, :, 0], torch.tensor([0.0, 5.0, 10.0, 15.0, 20.0]))
    assert torch.allclose(five[0, 1, -1], torch.tensor([10.0, 10.0]))


def test_matched_exact_lines_cost_nothing_and_shifts_cost_their_l1():
    pts, mask = _lines()
    target = resample_polylines(pts, M)[0]
    pred = torch.stack([target[1], torch.full((M, 2), 50.0), target[0]])[None]  # (1, 3, M, 2)
    logits = torch.tensor([[30.0, -30.0, 30.0]])
    terms = map_loss(MapOutput(pred, logits), pts, mask)
    assert terms["map_pts"] == pytest.approx(0.0, abs=1e-6) and terms["map_cls"] < 1e-6
    shifted = pred.clone()
    shifted[0, 2, :, 1] += 2.0  # the +x lane 2 m to the left: 0.2 per point on one of two
    terms = map_loss(MapOutput(shifted, logits), pts, mask)
    assert terms["map_pts"] == pytest.approx(2.0 / XY_SCALE / 2, rel=1e-5)
    # a missed lane: the query meant for it says "no lane"
    missed = map_loss(MapOutput(pred, torch.tensor([[30.0, -30.0, -30.0]])), pts, mask)
    assert missed["map_cls"] == pytest.approx(30.0 / 3, rel=1e-3)


def test_map_head_gradient_and_empty_maps():
    head = MapHead(8, M)
    pts, mask = _lines()
    out = head(torch.randn(1, 3, 8), torch.zeros(3, 2))
    assert out.points.shape == (1, 3, M, 2) and out.logits.shape == (1, 3)
    empty = map_loss(out, pts, torch.zeros_like(mask))
    assert empty["map_pts"] == 0
    map_loss(out, pts, mask)["map"].backward()
    assert head.points[0].weight.grad.abs().sum() > 0
