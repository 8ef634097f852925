"""navhard's two-stage score on converted scenes: which stage-two scenes weight which stage-one
scene, and navsim's aggregation (`run_pdm_score.py`, `SceneAggregator`).

navsim pairs each stage-one scene at t = 0 s ("now") with the one at t = -0.5 s ("previous");
each has its stage-two scenes (4 s and 3.5 s later, the ego started at several positions). Per
group, the stage-two scores are averaged with Gaussian weights exp(-d^2 / (2 sigma^2)),
sigma^2 = 0.1 m^2, d the distance from the endpoint of the planner's own stage-one plan (rear
axle, map frame) to the stage-two scene's start (`start_rear_axle`), uniform when the weights
vanish; the group score is stage one x weighted stage two, and navsim's final score is the
mean over mapping entries of the mean of its two groups, which is the mean over all groups:
`metrics.pdm.two_stage_score`.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from momworld.metrics.pdm import two_stage_score

__all__ = ["groups", "navhard_score"]


def groups(extras: Mapping[str, dict]) -> list[tuple[str, list[str]]]:
    """(stage-one scene id, its stage-two scene ids) from the scenes' `metadata.extra` (by
    scene id), stage-one ids sorted; stage-one scenes without converted stage-two scenes and
    stage-two scenes whose stage-one scene is not among `extras` are left out."""
    out: dict[str, list[str]] = {}
    for scene_id, extra in extras.items():
        two = extra.get("two_stage") or {}
        if two.get("stage") == 2 and two.get("stage_one_token") in extras:
            out.setdefault(str(two["stage_one_token"]), []).append(scene_id)
    return [(k, sorted(out[k])) for k in sorted(out)]


def navhard_score(extras: Mapping[str, dict], scores: Mapping[str, float],
                  endpoints: Mapping[str, np.ndarray]) -> float:
    """The two-stage score: `scores` per scene id (stage one and two), `endpoints` (2,) per
    stage-one id: the rear-axle endpoint of the planner's stage-one plan in the map frame."""
    pairs = groups(extras)
    if not pairs:
        raise ValueError("navhard_score: no stage-one scene with stage-two scenes")
    stage1 = np.array([scores[one] for one, _ in pairs], float)
    ends = np.array([np.asarray(endpoints[one], float) for one, _ in pairs])
    stage2 = [np.array([scores[t] for t in two], float) for _, two in pairs]
    starts = [np.array([extras[t]["two_stage"]["start_rear_axle"] for t in two], float)
              for _, two in pairs]
    sigma2 = float(extras[pairs[0][1][0]]["two_stage"].get("sigma2", 0.1))
    return two_stage_score(stage1, ends, stage2, starts, sigma2)
