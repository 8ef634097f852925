"""3D agent detection from the scene queries and its set loss (the Det part of L_percep).

Each of the Q scene queries predicts one box relative to its bird's-eye anchor and a class
among the agent types plus "no object" (DETR / SparseDrive style). Predictions and the
observation's agents (the ground truth, ego frame) are matched one to one by the Hungarian
algorithm on a cost of class probability and centre distance; the loss is the cross-entropy
of every query's class (unmatched queries: "no object", down-weighted) and an L1 on the
matched boxes. Glossary: B batch, Q queries, A agent slots, C agent types.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import nn

from momworld.data.schema import AgentIndex, AgentType
from momworld.model.encoder import mlp

__all__ = ["BoxIndex", "DetectionHead", "DetectionOutput", "detection_loss", "encode_boxes",
           "hungarian_match"]

NO_OBJECT = len(AgentType)  # the extra class
XY_SCALE = 10.0  # m: the centre and velocity errors are measured in units of 10 m (m/s)


class BoxIndex(IntEnum):
    """Last dimension of a predicted or encoded box (ego frame)."""

    X = 0
    Y = 1
    SIN = 2
    COS = 3
    LOG_LENGTH = 4
    LOG_WIDTH = 5
    VX = 6
    VY = 7


@dataclass
class DetectionOutput:
    """boxes: (B, Q, 8) see `BoxIndex` (x, y in metres); logits: (B, Q, C + 1)."""

    boxes: torch.Tensor
    logits: torch.Tensor


def encode_boxes(agents: torch.Tensor) -> torch.Tensor:
    """Agent states (..., 7) in `AgentIndex` order -> boxes (..., 8) in `BoxIndex` order."""
    heading = agents[..., AgentIndex.HEADING]
    size = agents[..., AgentIndex.LENGTH: AgentIndex.WIDTH + 1].clamp_min(0.1).log()
    return torch.cat([agents[..., :2], heading.sin()[..., None], heading.cos()[..., None], size,
                      agents[..., AgentIndex.VX: AgentIndex.VY + 1]], dim=-1)


class DetectionHead(nn.Module):
    """Scene queries (B, Q, D) and their anchors (Q, 2) -> `DetectionOutput`."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.box = mlp(dim, dim, len(BoxIndex))
        self.cls = nn.Linear(dim, len(AgentType) + 1)

    def forward(self, queries: torch.Tensor, anchors: torch.Tensor) -> DetectionOutput:
        raw = self.box(queries)  # (B, Q, 8)
        xy = anchors + XY_SCALE * raw[..., :2]
        rest = raw[..., 2:].clone()
        rest[..., BoxIndex.VX - 2:] = rest[..., BoxIndex.VX - 2:] * XY_SCALE
        return DetectionOutput(torch.cat([xy, rest], dim=-1), self.cls(queries))


def _box_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-pair L1 (..., 8) x (..., 8) -> (...): centre and velocity in units of XY_SCALE."""
    scale = pred.new_tensor([XY_SCALE, XY_SCALE, 1, 1, 1, 1, XY_SCALE, XY_SCALE])
    return ((pred - target).abs() / scale).sum(-1)


def hungarian_match(out: DetectionOutput, targets: torch.Tensor, types: torch.Tensor,
                    mask: torch.Tensor, class_weight: float = 1.0,
                    centre_weight: float = 1.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """For each sample: (query indices, agent slot indices) of the one-to-one assignment of
    minimum cost = -class_weight p(agent's type) + centre_weight |xy - xy*|_1 / XY_SCALE.

    targets (B, A, 8) encoded boxes, types (B, A) int64, mask (B, A) bool."""
    with torch.no_grad():
        prob = out.logits.softmax(-1)  # (B, Q, C + 1)
        matches = []
        for b in range(targets.shape[0]):
            slots = torch.nonzero(mask[b]).flatten()
            if not len(slots):
                matches.append((np.zeros(0, np.int64), np.zeros(0, np.int64)))
                continue
            cls_cost = -prob[b][:, types[b, slots]]  # (Q, A')
            centre = torch.cdist(out.boxes[b, :, :2], targets[b, slots, :2], p=1) / XY_SCALE
            cost = (class_weight * cls_cost + centre_weight * centre).double().cpu().numpy()
            q, a = linear_sum_assignment(cost)
            matches.append((q.astype(np.int64), slots.cpu().numpy()[a].astype(np.int64)))
    return matches


def detection_loss(out: DetectionOutput, agents: torch.Tensor, types: torch.Tensor,
                   mask: torch.Tensor, no_object_weight: float = 0.1,
                   box_weight: float = 1.0) -> dict[str, torch.Tensor]:
    """Set loss of `out` against agents (B, A, 7) (`AgentIndex`), types (B, A), mask (B, A).

    det_cls: class cross-entropy over all B x Q queries (unmatched -> no object, weight
    `no_object_weight`), averaged with those weights; det_box: L1 of matched boxes, mean over
    matches (0 without any). det = det_cls + box_weight det_box."""
    targets = encode_boxes(agents)
    matches = hungarian_match(out, targets, types, mask)
    b, q = out.logits.shape[:2]
    labels = torch.full((b, q), NO_OBJECT, dtype=torch.long, device=out.logits.device)
    pred_boxes, gt_boxes = [], []
    for i, (qi, ai) in enumerate(matches):
        qi_t, ai_t = torch.as_tensor(qi, device=labels.device), torch.as_tensor(ai,
                                                                                device=labels.device)
        labels[i, qi_t] = types[i, ai_t]
        pred_boxes.append(out.boxes[i, qi_t])
        gt_boxes.append(targets[i, ai_t])
    weight = out.logits.new_ones(len(AgentType) + 1)
    weight[NO_OBJECT] = no_object_weight
    cls = nn.functional.cross_entropy(out.logits.flatten(0, 1), labels.flatten(), weight=weight)
    pred, gt = torch.cat(pred_boxes), torch.cat(gt_boxes)
    box = _box_l1(pred, gt).mean() if len(pred) else out.boxes.sum() * 0.0
    return {"det_cls": cls, "det_box": box, "det": cls + box_weight * box}
