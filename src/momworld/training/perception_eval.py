"""Perception metrics of a camera-encoder MomWorld on a dataset split: detection mAP at
centre-distance thresholds and lane AP at Chamfer thresholds (`momworld.metrics.perception`),
from the heads on the current frame's scene queries against the observation's agents and
polylines (ego frame)."""

from __future__ import annotations

import torch

from momworld.data.collate import collate
from momworld.metrics.perception import detection_frames, detection_map, map_ap, map_frames

__all__ = ["evaluate_perception", "perception_markdown"]


@torch.no_grad()
def evaluate_perception(model, dataset, views, batch_size: int = 16) -> dict[str, float]:
    """{"detection mAP", "map mAP", and every per-class / per-threshold AP} over `dataset`;
    `views` is the dataset's `CameraViews`, model.encoder a `CameraSceneEncoder`."""
    model.eval()
    det, lanes = [], []
    for start in range(0, len(dataset), batch_size):
        batch = collate([dataset[i] for i in range(start, min(start + batch_size,
                                                               len(dataset)))])
        obs = views.attach_inputs(batch).current
        queries = model.encode(obs)
        d, m = model.encoder.detect(queries), model.encoder.map(queries)
        det += detection_frames(d.boxes, d.logits, obs.agents, obs.agent_types, obs.agent_mask)
        lanes += map_frames(m.points, m.logits, obs.map_points, obs.map_mask)
    det_ap, map_res = detection_map(det), map_ap(lanes)
    out = {"detection mAP": det_ap.pop("mAP"), "map mAP": map_res.pop("mAP")}
    out.update({f"detection {k}": v for k, v in det_ap.items()})
    out.update({f"map {k}": v for k, v in map_res.items()})
    return out


def perception_markdown(metrics: dict[str, float]) -> str:
    """A small Markdown table of the perception metrics."""
    rows = "\n".join(f"| {k} | {v:.3f} |" for k, v in metrics.items())
    return ("### Perception (camera encoder, current frame)\n\nAP: class ids are `AgentType`; "
            "thresholds in metres (centre distance, Chamfer distance).\n\n"
            f"| Metric | Value |\n|---|---|\n{rows}\n")
