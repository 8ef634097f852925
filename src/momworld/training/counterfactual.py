"""Counterfactual sensitivity set: does the plan follow the scene?

Each validation sample is planned as recorded and under variants of the planner's INPUTS (the
observation features at t and at the history frame; the targets are not used), each a change
of the world that should move the plan in a known direction:

  speed_limit_40   every map polyline's speed limit cut to 40 %: slower, or within the new
                   limit (the largest cut limit of the route's polylines, +10 %).
  leader_inserted  a stopped car (4.5 x 1.8 m) in the ego's lane, its centre 6 m + 1.5 s of
                   the ego's speed ahead (in the history frame that far plus the ego's travel
                   over one history interval, as if the ego drove straight): a shorter plan, or
                   one that ends behind the car's rear (ego half length 2.3 m).
  leader_removed   the nearest agent ahead in the ego's lane (|y| < 1.75 m, within 30 m) hidden
                   in both frames (the nearest one ahead in the history frame): faster, or
                   already near the route's limit (90 %). Only samples with such a leader.
  red_light_ahead  every lane connector on the route ahead (a point with x > 0) shows red:
                   slower, or a plan that ends before the first such connector's nearest point
                   ahead (+1 m). Only samples with a route connector ahead.

Per planner and variant: the samples the variant applies to, the mean planned speed (plan arc
length over the horizon) as recorded and under the variant, the share of plans that changed
(some waypoint moved > 5 cm) and the share that moved in the expected direction (tolerances
0.1 m/s and 0.5 m). A planner that ignores its inputs changes nothing and satisfies no
direction where the recorded plan does not already satisfy it; PDM-Closed plans from the raw
scene, not from these inputs, so it is not in this table.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from torch.utils.data import DataLoader

from momworld.data.batch import Batch, EgoStatusIndex, MapAttrIndex, PlannerInputs
from momworld.data.collate import collate
from momworld.data.corruptions import _arrays, _copy, _repack, _stack
from momworld.data.features import ObservationArrays
from momworld.data.schema import AgentIndex, AgentType
from momworld.data.scene_io import atomic_write_bytes
from momworld.training.report import markdown_table

__all__ = ["VARIANTS", "CounterfactualResult", "apply_variant", "counterfactual_checkpoint",
           "counterfactual_markdown", "evaluate_counterfactuals", "plan_speed"]

VARIANTS = ("speed_limit_40", "leader_inserted", "leader_removed", "red_light_ahead")
LIMIT_FACTOR = 0.4
LANE_HALF_WIDTH = 1.75  # m: an agent centre within this of the ego's x axis is in its lane
LEADER_RANGE = 30.0  # m: a leader farther ahead does not bind the plan
LEADER_SIZE = (4.5, 1.8)
LEADER_GAP = (6.0, 1.5)  # m + s x ego speed
EGO_HALF_LENGTH = 2.3
SPEED_TOL, DIST_TOL, CHANGE_TOL = 0.1, 0.5, 0.05


def _speed(obs: ObservationArrays) -> float:
    return float(np.hypot(obs.ego_status[EgoStatusIndex.VX], obs.ego_status[EgoStatusIndex.VY]))


def _route_limit(obs: ObservationArrays) -> float:
    """Largest speed limit of the route's polylines in view (of any polyline without route)."""
    mask = obs.map_mask.astype(bool)
    route = mask & (obs.map_attrs[:, MapAttrIndex.ON_ROUTE] > 0.5)
    pick = route if route.any() else mask
    return float(obs.map_attrs[pick, MapAttrIndex.SPEED_LIMIT].max(initial=0.0))


def _cut_limits(obs: ObservationArrays) -> ObservationArrays:
    out = _copy(obs)
    out.map_attrs[..., MapAttrIndex.SPEED_LIMIT] *= LIMIT_FACTOR
    return out


def _with_leader(obs: ObservationArrays, x: float) -> ObservationArrays:
    """A stopped car centred at (x, 0) heading +x, slots re-sorted nearest first; when every
    slot is taken the farthest other agent makes room (the car is always seen)."""
    out = _copy(obs)
    car = np.zeros(out.agents.shape[-1])
    car[AgentIndex.X] = x
    car[AgentIndex.LENGTH], car[AgentIndex.WIDTH] = LEADER_SIZE
    agents = np.concatenate([out.agents, car[None]], 0)
    mask = np.concatenate([out.agent_mask.astype(bool), [True]])
    types = np.concatenate([out.agent_types, [int(AgentType.VEHICLE)]])
    dist = np.where(mask, np.hypot(agents[:, 0], agents[:, 1]), np.inf)
    keep = np.argsort(dist[:-1], kind="stable")[: len(out.agent_mask) - 1]
    keep = np.append(keep, len(dist) - 1)
    order = keep[np.argsort(dist[keep], kind="stable")]
    out.agent_mask = mask[order]
    out.agent_types = types[order] * out.agent_mask
    out.agents = agents[order] * out.agent_mask[:, None]
    return out


def _leader_slot(obs: ObservationArrays, reach: float = np.inf) -> int | None:
    """Slot of the nearest agent ahead in the ego's lane within `reach`, or None."""
    a = obs.agents
    ahead = (obs.agent_mask.astype(bool) & (a[:, AgentIndex.X] > 0)
             & (np.abs(a[:, AgentIndex.Y]) < LANE_HALF_WIDTH) & (a[:, AgentIndex.X] <= reach))
    if not ahead.any():
        return None
    return int(np.flatnonzero(ahead)[np.argmin(a[ahead, AgentIndex.X])])


def _without(obs: ObservationArrays, slot: int | None) -> ObservationArrays:
    out = _copy(obs)
    if slot is not None:
        out.agent_mask[slot] = False
        _repack(out, agents=True)
    return out


def _route_connectors_ahead(obs: ObservationArrays) -> np.ndarray:
    """(L,) bool: on-route connectors with a point ahead (x > 0)."""
    attrs = obs.map_attrs
    ahead = (obs.map_points[..., 0] > 0).any(-1)
    return (obs.map_mask.astype(bool) & (attrs[:, MapAttrIndex.IS_CONNECTOR] > 0.5)
            & (attrs[:, MapAttrIndex.ON_ROUTE] > 0.5) & ahead)


def _red_ahead(obs: ObservationArrays) -> ObservationArrays:
    out = _copy(obs)
    pick = _route_connectors_ahead(out)
    out.map_attrs[pick, MapAttrIndex.LIGHT_GREEN] = 0.0
    out.map_attrs[pick, MapAttrIndex.LIGHT_YELLOW] = 0.0
    out.map_attrs[pick, MapAttrIndex.LIGHT_RED] = 1.0
    return out


def apply_variant(variant: str, current: ObservationArrays, history: ObservationArrays,
                  valid: float, history_interval: float
                  ) -> tuple[ObservationArrays, ObservationArrays, dict[str, float]]:
    """One sample's (current, history) under `variant`; info: `applicable` (1/0) and the
    geometry its expected direction is judged by (`limit` m/s, `gap` m, `stop` m)."""
    info = {"applicable": 1.0, "limit": np.nan, "gap": np.nan, "stop": np.nan}
    if variant == "speed_limit_40":
        info["limit"] = LIMIT_FACTOR * _route_limit(current)
        info["applicable"] = float(current.map_mask.any())
        return _cut_limits(current), _cut_limits(history), info
    if variant == "leader_inserted":
        gap = LEADER_GAP[0] + LEADER_GAP[1] * _speed(current)
        travelled = _speed(history) * history_interval if valid else 0.0
        info["gap"] = gap
        return _with_leader(current, gap), _with_leader(history, gap + travelled), info
    if variant == "leader_removed":
        slot = _leader_slot(current, LEADER_RANGE)
        info["applicable"] = float(slot is not None)
        info["limit"] = _route_limit(current)
        if slot is None:
            return current, history, info
        return _without(current, slot), _without(history, _leader_slot(history)), info
    if variant == "red_light_ahead":
        pick = _route_connectors_ahead(current)
        info["applicable"] = float(pick.any())
        if pick.any():
            pts = current.map_points[pick]  # (L', P, 2)
            info["stop"] = float(np.where(pts[..., 0] > 0, pts[..., 0], np.inf).min())
        return _red_ahead(current), _red_ahead(history), info
    raise ValueError(f"unknown counterfactual variant {variant!r}; choose from "
                     f"{', '.join(VARIANTS)}")


def variant_inputs(inputs: PlannerInputs, variant: str, history_interval: float
                   ) -> tuple[PlannerInputs, dict[str, np.ndarray]]:
    """A batch's planner inputs under `variant`, and per-sample info arrays (B,)."""
    currents, histories, infos = [], [], []
    for b in range(inputs.batch_size):
        cur, hist, info = apply_variant(variant, _arrays(inputs.current, b),
                                        _arrays(inputs.history, b),
                                        float(inputs.history_valid[b]), history_interval)
        currents.append(cur), histories.append(hist), infos.append(info)
    out = replace(inputs, current=_stack(currents, inputs.current),
                  history=_stack(histories, inputs.history))
    return out, {k: np.array([i[k] for i in infos]) for k in infos[0]}


def plan_speed(plans: np.ndarray, horizon: float) -> np.ndarray:
    """(S,) mean planned speed (m/s): the plan's arc length from the ego over the horizon."""
    xy = np.concatenate([np.zeros_like(plans[:, :1, :2]), plans[:, :, :2]], 1)
    return np.linalg.norm(np.diff(xy, axis=1), axis=-1).sum(1) / horizon


def _expected(variant: str, before: np.ndarray, after: np.ndarray, plan_after: np.ndarray,
              info: dict[str, np.ndarray], horizon: float) -> np.ndarray:
    """(S,) bool: the variant's plan moved the expected way (module docstring)."""
    v0, v1 = plan_speed(before, horizon), plan_speed(after, horizon)
    end_x = plan_after[:, :, 0].max(1)
    if variant == "speed_limit_40":
        return (v1 < v0 - SPEED_TOL) | (v1 <= 1.1 * info["limit"])
    if variant == "leader_inserted":
        rear = info["gap"] - LEADER_SIZE[0] / 2
        return (v1 * horizon < v0 * horizon - DIST_TOL) | (end_x + EGO_HALF_LENGTH <= rear)
    if variant == "leader_removed":
        return (v1 > v0 + SPEED_TOL) | (v1 >= 0.9 * info["limit"])
    if variant == "red_light_ahead":
        return (v1 < v0 - SPEED_TOL) | (end_x <= info["stop"] + 1.0)
    raise ValueError(variant)


@dataclass
class CounterfactualResult:
    """rows[planner][variant] -> {"applicable", "speed", "speed_variant", "changed",
    "expected"} (counts and means over the applicable samples; percentages in 0..100)."""

    planners: list[str]
    variants: list[str]
    rows: dict[str, dict[str, dict[str, float]]]
    num_samples: int
    split: str
    notes: list[str] = field(default_factory=list)


def evaluate_counterfactuals(planners: Sequence, dataset, variants: Sequence[str] = VARIANTS,
                             batch_size: int = 16) -> CounterfactualResult:
    """Plan every sample of `dataset` as recorded and under each variant with each planner
    (planners that plan from the batch inputs: `plan(batch)`)."""
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise ValueError(f"unknown counterfactual variant {bad[0]!r}; choose from "
                         f"{', '.join(VARIANTS)}")
    if len(dataset) == 0:
        raise ValueError(f"{dataset.folder}: the {dataset.split} split has no samples")
    cfg = dataset.config
    horizon = cfg.horizon
    batches: list[Batch] = list(DataLoader(dataset, batch_size=batch_size, shuffle=False,
                                           collate_fn=collate))
    changed_inputs = {v: [variant_inputs(b.inputs, v, cfg.history_interval) for b in batches]
                      for v in variants}
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for planner in planners:
        before = np.concatenate([planner.plan(b) for b in batches])
        rows[planner.name] = {}
        for v in variants:
            after = np.concatenate([planner.plan(replace(b, inputs=inp))
                                    for b, (inp, _) in zip(batches, changed_inputs[v])])
            info = {k: np.concatenate([i[k] for _, i in changed_inputs[v]])
                    for k in changed_inputs[v][0][1]}
            ok = info["applicable"] > 0.5
            moved = np.abs(after[..., :2] - before[..., :2]).max((1, 2)) > CHANGE_TOL
            good = _expected(v, before, after, after, info, horizon)
            n = int(ok.sum())
            mean = (lambda x: float(np.mean(x[ok])) if n else float("nan"))  # noqa: E731
            rows[planner.name][v] = {
                "applicable": n, "speed": mean(plan_speed(before, horizon)),
                "speed_variant": mean(plan_speed(after, horizon)),
                "changed": 100 * mean(moved.astype(float)),
                "expected": 100 * mean(good.astype(float))}
    return CounterfactualResult([p.name for p in planners], list(variants), rows, len(dataset),
                                dataset.split)


def counterfactual_markdown(result: CounterfactualResult, title: str = "Counterfactual "
                            "sensitivity") -> str:
    header = ["Planner", "Variant", "Samples", "Mean planned speed (m/s)",
              "... under the variant", "Plans changed (%)", "Expected direction (%)"]
    body = []
    for p in result.planners:
        for v in result.variants:
            r = result.rows[p][v]
            f = (lambda x, d=2: "n/a" if not np.isfinite(x) else f"{x:.{d}f}")  # noqa: E731
            body.append([p, v, str(r["applicable"]), f(r["speed"]), f(r["speed_variant"]),
                         f(r["changed"], 1), f(r["expected"], 1)])
    text = (f"## {title}\n\n{result.num_samples} {result.split} samples, each planned as "
            "recorded and with its inputs changed: every speed limit cut to 40 %, a stopped "
            "car inserted ahead in the ego's lane, the leader ahead removed, the route's "
            "lights ahead forced red (`momworld.training.counterfactual`). Expected direction: "
            "slower / shorter for the first, second and fourth, faster for the third, or a plan "
            "that already obeys the changed scene.\n\n")
    return text + markdown_table(header, body) + "".join(f"\n{n}\n" for n in result.notes)


def counterfactual_checkpoint(data: Path, checkpoint: Path, base: Path | None, out: Path,
                              split: str = "val", batch_size: int = 16, console=None) -> str:
    """The table for a trained run (its refined and base plans, `base` when given) and constant
    velocity; writes OUT/counterfactual.md and .json; returns the Markdown."""
    from momworld.data.dataset import MomWorldDataset
    from momworld.data.manifest import read_manifest
    from momworld.model.io import load_weights
    from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner

    read_manifest(data)
    model = load_weights(checkpoint)
    if model.config.model.encoder.kind.value == "camera":
        raise ValueError(f"{checkpoint}: a camera-encoder model plans from images; the "
                         "counterfactual variants change the vector inputs")
    dataset = MomWorldDataset(data, model.config.data, split)
    planners = [ModelPlanner("MomWorld", model),
                ModelPlanner("MomWorld base plan (tau0, no MoFlow)", model, "base")]
    if base is not None:
        planners.append(ModelPlanner("Base planner", load_weights(base)))
    planners.append(ConstantVelocityPlanner(model.config.data))
    if console is not None:
        console.print(f"counterfactual variants: {len(planners)} planners on {len(dataset)} "
                      f"{split} samples")
    result = evaluate_counterfactuals(planners, dataset, batch_size=batch_size)
    md = counterfactual_markdown(result, f"Counterfactual sensitivity of {checkpoint}")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "counterfactual.md", md.encode())
    summary = {"split": split, "num_samples": result.num_samples, "rows": result.rows}
    atomic_write_bytes(out / "counterfactual.json",
                       (json.dumps(summary, indent=1) + "\n").encode())
    return md
