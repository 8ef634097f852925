"""The two-stage hard split (navhard-like): stage one is each hard sample
(`momworld.metrics.subsets`) as evaluated; stage two are frames 4 s later whose ego start state
is the logged one moved by fixed offsets (`STAGE2_OFFSETS`, metres along and across the ego's
heading). Each stage-two frame is re-encoded from the moved ego (the current step and its
history step move together; agents, map, signals and the logged future stay), planned by
every planner and scored by EPDMS; `metrics.pdm.two_stage_score` weights the stage-two scores
by how near each start lies to the endpoint of the planner's own stage-one plan.

Glossary: S samples, M stage-two starts, P planners, T waypoints.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np
import torch

from momworld.data.batch import Batch, PlannerInputs, SampleMeta
from momworld.data.collate import stack_observations
from momworld.data.features import encode_observations
from momworld.data.geometry import rotate
from momworld.data.map_features import build_map_arrays
from momworld.data.schema import EgoIndex, Scene
from momworld.metrics.pdm import build_pdm_scene, pdm_closed_plan, score_each, two_stage_score
from momworld.metrics.pdm.scene import SIM_DT
from momworld.training.evaluate import PDM_HORIZON, EvalResult

__all__ = ["STAGE2_OFFSETS", "hard_split_scores", "moved_scene", "subsets_report"]

STAGE2_OFFSETS = np.array([[0.0, 0.0], [2.0, 0.0], [-2.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


def moved_scene(scene: Scene, steps: np.ndarray, offset: np.ndarray) -> Scene:
    """A copy of `scene` whose ego at log `steps` is moved by `offset` (2,) metres along and
    across its heading at the last of them."""
    out = copy.copy(scene)
    states = scene.ego.states.copy()
    heading = states[steps[-1], EgoIndex.HEADING]
    states[steps, EgoIndex.X: EgoIndex.Y + 1] += rotate(np.asarray(offset, float), heading)
    out.ego = copy.copy(scene.ego)
    out.ego.states = states
    return out


def _stage2_inputs(scene: Scene, map_arrays, t2: int, history: int, config) -> PlannerInputs:
    obs, _ = encode_observations(scene, map_arrays, np.array([t2, t2 - history]), config)
    return PlannerInputs(stack_observations([obs[0]]), stack_observations([obs[1]]),
                         torch.ones(1, dtype=torch.float32))


def _plan(planner, inputs: PlannerInputs, scene: Scene, t2: int, index: int, config) -> np.ndarray:
    if hasattr(planner, "plan_sample"):  # plans from the raw scene (PDM-Closed)
        stride = int(round(config.waypoint_interval / SIM_DT))
        steps = np.arange(1, config.num_waypoints + 1) * stride - 1
        return pdm_closed_plan(build_pdm_scene(scene, t2, horizon=config.horizon))[steps]
    meta = SampleMeta(torch.tensor([index]), torch.tensor([t2]),
                      torch.tensor(scene.ego.states[t2: t2 + 1, :3]))
    return planner.plan(Batch(inputs, None, meta))[0]


def hard_split_scores(planners: Sequence, dataset, result: EvalResult, hard: np.ndarray,
                      offsets: np.ndarray = STAGE2_OFFSETS) -> dict:
    """Two-stage EPDMS per planner over the hard samples (S,) bool that have 4 s of log and a
    whole future after them: {"samples": n, "scores": {planner: score x 100}}."""
    cfg = dataset.config
    stage1, ends, stage2, starts = {p.name: [] for p in planners}, {p.name: [] for p in planners}, \
        {p.name: [] for p in planners}, []
    for i in np.flatnonzero(hard):
        si, t = dataset.sample_key(int(i))
        scene, dt = dataset.scene(si), dataset.scene_dt(si)
        ahead, history = int(round(PDM_HORIZON / dt)), int(round(cfg.history_interval / dt))
        future = int(round(cfg.horizon / dt))
        t2 = t + ahead
        if t2 + future >= scene.num_steps or t2 - history < 0:
            continue
        scores, positions, map_arrays = [], [], build_map_arrays(scene)  # map and route only
        for offset in offsets:
            moved = moved_scene(scene, np.array([t2 - history, t2]), offset)
            inputs = _stage2_inputs(moved, map_arrays, t2, history, cfg)
            plans = np.stack([_plan(p, inputs, moved, t2, int(i), cfg) for p in planners])
            pscene = build_pdm_scene(moved, t2, horizon=PDM_HORIZON)
            _, v2 = score_each(pscene, plans, cfg.waypoint_interval,
                               human_filter=pscene.human_plan is not None,
                               convention=result.pdm_convention)
            scores.append(v2.epdms)
            positions.append(moved.ego.states[t2, :2])
        starts.append(np.array(positions))
        scores = np.array(scores)  # (M, P)
        pose = scene.ego.states[t, :3]
        k = int(round(PDM_HORIZON / cfg.waypoint_interval)) - 1
        for j, p in enumerate(planners):
            m = result.method(p.name)
            stage1[p.name].append(float(m.pdm_v2["epdms"][i]))
            ends[p.name].append(pose[:2] + rotate(m.plans[i, k, :2], pose[2]))
            stage2[p.name].append(scores[:, j])
    out = {p.name: (100.0 * two_stage_score(np.array(stage1[p.name]), np.array(ends[p.name]),
                                            stage2[p.name], starts) if starts else float("nan"))
           for p in planners}
    return {"samples": len(starts), "starts_per_sample": len(offsets), "scores": out}


def subsets_report(planners: Sequence, dataset, result: EvalResult, seed: int = 0
                   ) -> tuple[str, dict]:
    """`momworld eval --subsets`: the turning, braking, junction-turn, lane-change, yield and
    hard tables side by side, and the two-stage EPDMS of the hard split when PDM was scored.
    Returns (Markdown, JSON-ready dict)."""
    from momworld.metrics.subsets import sample_subsets
    from momworld.training.robustness import subset_metrics, subsets_markdown

    masks = sample_subsets(dataset)
    md = "### Hard scenes\n\n" + subsets_markdown(result, masks, seed)
    summary = {"samples": {k: int(v.sum()) for k, v in masks.items()},
               "metrics": {s: {p: {k: e.to_dict() for k, e in per.items()}
                               for p, per in rows.items()}
                           for s, rows in subset_metrics(result, masks, seed).items()}}
    if not masks["hard"].any() or not result.methods or result.methods[0].pdm_v2 is None:
        md += ("\nTwo-stage EPDMS of the hard split: not scored ("
               + ("no hard sample" if not masks["hard"].any() else "no PDM scores") + ").\n")
    else:
        two = hard_split_scores(planners, dataset, result, masks["hard"])
        summary["two_stage"] = two
        rows = "\n".join(f"| {name} | {score:.1f} |" for name, score in two["scores"].items())
        md += (f"\nTwo-stage EPDMS of the hard split (x 100; {two['samples']} stage-one samples,"
               f" {two['starts_per_sample']} stage-two starts each: the ego 4 s on moved by "
               "0 / +-2 m along and +-1 m across its heading; navhard weighting, sigma^2 = "
               "0.1 m^2):\n\n| Method | two-stage EPDMS |\n|---|---|\n" + rows + "\n")
    return md, summary
