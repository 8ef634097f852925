"""Plan every sample of a split with several planners and score them all the same way.

Open loop: nuScenes-style L2 / collision (stp3 and uniad conventions) and TPC (aligned and
legacy), `momworld.metrics.open_loop`. Simulated: NAVSIM-style PDMS (v1, no human filter) and
EPDMS (v2, human filter), `momworld.metrics.pdm`, each plan scored on its own (so the EP
normaliser is the best of that plan and PDM-Closed, as in NAVSIM). FPS: planning frames per
second of the planner alone (batched as evaluated), with the device named.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch.utils.data import DataLoader

from momworld.data.collate import collate
from momworld.metrics.open_loop import OpenLoopResult, evaluate_open_loop
from momworld.metrics.pdm import build_pdm_scene, score_plans
from momworld.training.baselines import Planner

__all__ = ["EvalResult", "MethodResult", "PDM_V1_KEYS", "PDM_V2_KEYS", "evaluate_planners"]

PDM_V1_KEYS = ("nc", "dac", "ttc", "c", "ep", "pdms")
PDM_V2_KEYS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "epdms")
PDM_HORIZON = 4.0  # NAVSIM scores the first 4 s of a plan


@dataclass
class MethodResult:
    """One planner's results. pdm_v1 / pdm_v2: metric -> (S,) per-sample values (None when the
    preset's horizon is shorter than the 4 s PDM horizon)."""

    name: str
    plans: np.ndarray  # (S, T, 3)
    open_loop: OpenLoopResult
    fps: float
    device: str
    pdm_v1: dict[str, np.ndarray] | None = None
    pdm_v2: dict[str, np.ndarray] | None = None

    def pdm_mean(self, version: int) -> dict[str, float] | None:
        table = self.pdm_v1 if version == 1 else self.pdm_v2
        if table is None:
            return None
        return {k: float(np.mean(v)) for k, v in table.items()}

    def subset(self, mask: np.ndarray) -> MethodResult:
        pick = (lambda t: None if t is None else {k: v[mask] for k, v in t.items()})
        return MethodResult(self.name, self.plans[mask], self.open_loop.subset(mask), self.fps,
                            self.device, pick(self.pdm_v1), pick(self.pdm_v2))


@dataclass
class EvalResult:
    methods: list[MethodResult]
    turning: np.ndarray  # (S,) bool, heading change > 30 deg over the horizon
    num_samples: int
    split: str
    notes: list[str] = field(default_factory=list)

    def method(self, name: str) -> MethodResult:
        for m in self.methods:
            if m.name == name:
                return m
        raise KeyError(name)


def _plan_all(planner: Planner, loader: DataLoader) -> tuple[np.ndarray, float]:
    plans, seconds = [], 0.0
    for batch in loader:
        start = time.perf_counter()
        plans.append(planner.plan(batch))
        seconds += time.perf_counter() - start
    out = np.concatenate(plans)
    return out, len(out) / max(seconds, 1e-9)


def _targets(loader: DataLoader) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {}
    for batch in loader:
        t, m = batch.targets, batch.meta
        for key, value in (("gt", t.trajectory), ("eval_boxes", t.eval_boxes),
                           ("eval_boxes_mask", t.eval_boxes_mask), ("scene_index", m.scene_index),
                           ("time_index", m.time_index), ("ego_pose", m.ego_pose)):
            parts.setdefault(key, []).append(value.numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


def _pdm_scores(dataset, plans: dict[str, np.ndarray], interval: float,
                progress: Callable[[int], None] | None) -> dict[str, tuple[dict, dict]]:
    """Per planner name: (v1 metric -> (S,), v2 metric -> (S,)). EC uses the same planner's
    plan 0.5 s earlier in the same scene when the split holds it."""
    keys = [dataset.sample_key(i) for i in range(len(dataset))]
    index = {k: i for i, k in enumerate(keys)}
    out = {name: ({k: [] for k in PDM_V1_KEYS}, {k: [] for k in PDM_V2_KEYS}) for name in plans}
    for i, (si, t) in enumerate(keys):
        scene = dataset.scene(si)
        pscene = build_pdm_scene(scene, t, horizon=PDM_HORIZON)
        prev_i = index.get((si, t - int(round(0.5 / scene.dt))))
        for name, p in plans.items():
            v1 = score_plans(pscene, p[i][None], interval)
            prev = None if prev_i is None or pscene.previous_start is None else p[prev_i]
            v2 = score_plans(pscene, p[i][None], interval, previous_plan=prev,
                             human_filter=pscene.human_plan is not None)
            for k in PDM_V1_KEYS:
                out[name][0][k].append(float((v1.ep_v1 if k == "ep" else getattr(v1, k))[0]))
            for k in PDM_V2_KEYS:
                out[name][1][k].append(float(getattr(v2, k)[0]))
        if progress is not None:
            progress(i)
    return {n: ({k: np.asarray(v) for k, v in a.items()}, {k: np.asarray(v) for k, v in b.items()})
            for n, (a, b) in out.items()}


def evaluate_planners(planners: Sequence[Planner], dataset, *, batch_size: int = 16,
                      pdm: bool = True, device: str = "cpu",
                      progress: Callable[[str, int, int], None] | None = None) -> EvalResult:
    """Plan all samples of `dataset` (a `MomWorldDataset`, in its order) with each planner and
    evaluate them on the same samples."""
    if len(dataset) == 0:
        raise ValueError(f"{dataset.folder}: the {dataset.split} split has no samples")
    cfg = dataset.config
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate)
    targets = _targets(loader)
    notes, plans, fps = [], {}, {}
    for planner in planners:
        plans[planner.name], fps[planner.name] = _plan_all(planner, loader)
        if progress:
            progress(f"planned: {planner.name}", 0, 0)
    scores = {}
    if pdm and cfg.horizon + 1e-9 >= PDM_HORIZON:
        cb = (lambda i: progress("PDM scoring", i + 1, len(dataset))) if progress else None
        scores = _pdm_scores(dataset, plans, cfg.waypoint_interval, cb)
    elif pdm:
        notes.append(f"PDMS/EPDMS skipped: the preset's horizon ({cfg.horizon:g} s) is shorter "
                     f"than NAVSIM's {PDM_HORIZON:g} s")
    log_dt = dataset.scene(0).dt
    methods = []
    for planner in planners:
        ol = evaluate_open_loop(plans[planner.name], **targets,
                                waypoint_interval=cfg.waypoint_interval, log_dt=log_dt)
        v1, v2 = scores.get(planner.name, (None, None))
        methods.append(MethodResult(planner.name, plans[planner.name], ol, fps[planner.name],
                                    _device_name(getattr(planner, "device", "cpu")), v1, v2))
    turning = np.array([dataset.turning(i) for i in range(len(dataset))], bool)
    return EvalResult(methods, turning, len(dataset), dataset.split, notes)


def _device_name(device: str) -> str:
    if str(device).startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(device))
    import platform

    return f"CPU ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"
