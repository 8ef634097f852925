"""Perception metrics of the camera path: detection mAP at centre-distance thresholds
(nuScenes-style) and online-map AP at Chamfer-distance thresholds (MapTR-style).

Both rank the predictions of all frames by score and match each, greedily in that order, to the
closest still unmatched ground truth of its frame (and class) within the threshold; AP is the
area under the all-point interpolated precision-recall curve. Glossary: K predictions, G ground
truths of one frame, M points of a polyline.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DETECTION_THRESHOLDS", "MAP_THRESHOLDS", "FrameDetections", "FrameMap",
           "average_precision", "chamfer_distance", "detection_frames", "detection_map",
           "map_ap", "map_frames"]

DETECTION_THRESHOLDS = (0.5, 1.0, 2.0, 4.0)  # m, nuScenes' centre distances
MAP_THRESHOLDS = (0.5, 1.0, 1.5)  # m, MapTR's Chamfer distances


@dataclass
class FrameDetections:
    """One frame: predicted centres (K, 2), scores (K,), classes (K,); ground truth centres
    (G, 2) and classes (G,)."""

    centres: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    gt_centres: np.ndarray
    gt_classes: np.ndarray


@dataclass
class FrameMap:
    """One frame: predicted polylines (K, M, 2) and scores (K,); ground truth (G, M', 2)."""

    lines: np.ndarray
    scores: np.ndarray
    gt_lines: np.ndarray


def average_precision(scores: np.ndarray, hits: np.ndarray, num_gt: int) -> float:
    """All-point interpolated AP of predictions scores (K,) with hits (K,) bool; nan without
    ground truth."""
    if num_gt == 0:
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    tp = np.cumsum(hits[order])
    precision = tp / np.arange(1, len(order) + 1)
    recall = tp / num_gt
    precision = np.maximum.accumulate(precision[::-1])[::-1]  # the envelope
    steps = np.diff(np.concatenate([[0.0], recall]))
    return float(np.sum(steps * precision))


def _greedy_hits(scores: np.ndarray, frame_ids: np.ndarray, dist: list[np.ndarray],
                 threshold: float) -> np.ndarray:
    """hits (K,): in decreasing score, each prediction takes the nearest free ground truth of
    its frame within threshold. dist[k]: distances (G_frame,) of prediction k."""
    hits = np.zeros(len(scores), bool)
    taken: dict[int, np.ndarray] = {}
    for k in np.argsort(-scores, kind="stable"):
        d = dist[k]
        if not len(d):
            continue
        free = taken.setdefault(int(frame_ids[k]), np.zeros(len(d), bool))
        d = np.where(free, np.inf, d)
        best = int(np.argmin(d))
        if d[best] <= threshold:
            hits[k], free[best] = True, True
    return hits


def _ap_over_frames(dists: list[np.ndarray], scores: list[np.ndarray], num_gt: int,
                    threshold: float) -> float:
    """One AP over all frames: dists[f] (K_f, G_f) distances, scores[f] (K_f,)."""
    if num_gt == 0:
        return float("nan")
    all_scores = np.concatenate([np.zeros(0), *scores])
    frame_ids = np.concatenate([np.zeros(0, int), *(np.full(len(s), f)
                                                    for f, s in enumerate(scores))])
    dist = [row for d in dists for row in d]
    return average_precision(all_scores, _greedy_hits(all_scores, frame_ids, dist, threshold),
                             num_gt)


def detection_map(frames: Sequence[FrameDetections],
                  thresholds: Sequence[float] = DETECTION_THRESHOLDS) -> dict[str, float]:
    """mAP (mean over classes with ground truth and thresholds) and AP per class and
    threshold ("ap/<class>/<threshold>")."""
    classes = sorted({int(c) for f in frames for c in f.gt_classes})
    out: dict[str, float] = {}
    for c in classes:
        dists, scores, num_gt = [], [], 0
        for f in frames:
            pred, gt = f.classes == c, f.gt_classes == c
            d = np.linalg.norm(f.centres[pred][:, None] - f.gt_centres[gt][None], axis=-1)
            dists.append(d.reshape(int(pred.sum()), int(gt.sum())))
            scores.append(f.scores[pred])
            num_gt += int(gt.sum())
        for t in thresholds:
            out[f"ap/{c}/{t:g}"] = _ap_over_frames(dists, scores, num_gt, t)
    values = [v for v in out.values() if not np.isnan(v)]
    out["mAP"] = float(np.mean(values)) if values else float("nan")
    return out


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Symmetric mean Chamfer distance between polylines a (K, M, 2) and b (G, M', 2) -> (K, G)
    (points as samples; resample polylines densely for a curve distance)."""
    d = np.linalg.norm(a[:, None, :, None] - b[None, :, None], axis=-1)  # (K, G, M, M')
    return 0.5 * (d.min(axis=3).mean(axis=2) + d.min(axis=2).mean(axis=2))


def map_ap(frames: Sequence[FrameMap],
           thresholds: Sequence[float] = MAP_THRESHOLDS) -> dict[str, float]:
    """Lane AP per Chamfer threshold ("ap/<threshold>") and their mean ("mAP")."""
    dists = [chamfer_distance(f.lines, f.gt_lines).reshape(len(f.lines), len(f.gt_lines))
             for f in frames]
    scores = [f.scores for f in frames]
    num_gt = sum(len(f.gt_lines) for f in frames)
    out = {f"ap/{t:g}": _ap_over_frames(dists, scores, num_gt, t) for t in thresholds}
    values = [v for v in out.values() if not np.isnan(v)]
    out["mAP"] = float(np.mean(values)) if values else float("nan")
    return out


def detection_frames(boxes, logits, agents, types, mask) -> list[FrameDetections]:
    """Model outputs and observations (tensors) -> frames. boxes (B, Q, >= 2) centres first,
    logits (B, Q, C + 1) with the last class "no object"; agents (B, A, >= 2), types (B, A),
    mask (B, A). A query's score is its best object class probability."""
    prob = logits.detach().float().softmax(-1)[..., :-1].cpu().numpy()  # (B, Q, C)
    centres = boxes.detach()[..., :2].cpu().numpy()
    gt, gt_types, valid = (agents[..., :2].cpu().numpy(), types.cpu().numpy(),
                           mask.cpu().numpy())
    return [FrameDetections(centres[b], prob[b].max(-1), prob[b].argmax(-1), gt[b][valid[b]],
                            gt_types[b][valid[b]]) for b in range(len(prob))]


def map_frames(points, logits, map_points, map_mask) -> list[FrameMap]:
    """Model outputs (B, Q, M, 2), logits (B, Q), observed polylines (B, L, P, 2), mask (B, L)
    (tensors) -> frames; a polyline's score is sigmoid(logit)."""
    score = logits.detach().float().sigmoid().cpu().numpy()
    lines, gt, valid = (points.detach().cpu().numpy(), map_points.cpu().numpy(),
                        map_mask.cpu().numpy())
    return [FrameMap(lines[b], score[b], gt[b][valid[b]]) for b in range(len(score))]
