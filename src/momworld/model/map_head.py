"""Online map from the scene queries and its set loss (the Map part of L_percep).

Each scene query predicts one lane centreline of M points (ego frame, around its anchor) and
a lane / no-lane logit (a MapTR-style vector map, one polyline per query). The observation's
polylines (resampled to M points) are the ground truth: Hungarian matching on the mean point
distance, then an L1 on the matched points and a binary cross-entropy on every query's logit.
Glossary: B batch, Q queries, L polylines, P points of a ground-truth polyline, M predicted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import nn

from momworld.model.encoder import mlp

__all__ = ["MapHead", "MapOutput", "map_loss", "resample_polylines"]

XY_SCALE = 10.0  # m


@dataclass
class MapOutput:
    """points: (B, Q, M, 2) metres; logits: (B, Q) lane present."""

    points: torch.Tensor
    logits: torch.Tensor


def resample_polylines(points: torch.Tensor, num: int) -> torch.Tensor:
    """(..., P, 2) polylines with evenly spaced points -> (..., num, 2), linear in the index."""
    p = points.shape[-2]
    pos = torch.linspace(0, p - 1, num, device=points.device, dtype=points.dtype)
    lo = pos.floor().long().clamp(max=p - 2) if p > 1 else pos.long()
    if p == 1:
        return points.expand(*points.shape[:-2], num, 2)
    frac = (pos - lo.to(pos.dtype)).unsqueeze(-1)  # (num, 1)
    return points[..., lo, :] * (1 - frac) + points[..., lo + 1, :] * frac


class MapHead(nn.Module):
    """Scene queries (B, Q, D) and anchors (Q, 2) -> `MapOutput` with M points a polyline."""

    def __init__(self, dim: int, num_points: int) -> None:
        super().__init__()
        self.num_points = num_points
        self.points = mlp(dim, dim, 2 * num_points)
        self.present = nn.Linear(dim, 1)

    def forward(self, queries: torch.Tensor, anchors: torch.Tensor) -> MapOutput:
        raw = self.points(queries).unflatten(-1, (self.num_points, 2))  # (B, Q, M, 2)
        return MapOutput(anchors[:, None, :] + XY_SCALE * raw, self.present(queries)[..., 0])


def _match(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor):
    """Per sample (query indices, polyline indices) minimising the mean point distance."""
    out = []
    with torch.no_grad():
        for b in range(pred.shape[0]):
            lines = torch.nonzero(mask[b]).flatten()
            if not len(lines):
                out.append((np.zeros(0, np.int64), np.zeros(0, np.int64)))
                continue
            diff = pred[b][:, None] - target[b, lines][None]  # (Q, L', M, 2)
            cost = diff.abs().sum(-1).mean(-1).double().cpu().numpy()  # (Q, L')
            q, line = linear_sum_assignment(cost)
            out.append((q.astype(np.int64), lines.cpu().numpy()[line].astype(np.int64)))
    return out


def map_loss(out: MapOutput, map_points: torch.Tensor, map_mask: torch.Tensor,
             point_weight: float = 1.0) -> dict[str, torch.Tensor]:
    """Set loss against map_points (B, L, P, 2) and map_mask (B, L).

    map_cls: BCE over all B x Q presence logits (matched queries: 1); map_pts: mean L1 per
    point of the matched polylines in units of XY_SCALE (0 without any); map = sum."""
    target = resample_polylines(map_points, out.points.shape[-2])  # (B, L, M, 2)
    matches = _match(out.points, target, map_mask)
    labels = torch.zeros_like(out.logits)
    pred, gt = [], []
    for b, (q, line) in enumerate(matches):
        labels[b, torch.as_tensor(q, device=labels.device)] = 1.0
        pred.append(out.points[b, torch.as_tensor(q, device=labels.device)])
        gt.append(target[b, torch.as_tensor(line, device=labels.device)])
    cls = nn.functional.binary_cross_entropy_with_logits(out.logits, labels)
    pred_t, gt_t = torch.cat(pred), torch.cat(gt)
    pts = ((pred_t - gt_t).abs().sum(-1).mean() / XY_SCALE if len(pred_t)
           else out.points.sum() * 0.0)
    return {"map_cls": cls, "map_pts": pts, "map": cls + point_weight * pts}
