"""Plan every sample of a split with several planners and score them all the same way.

Open loop: nuScenes-style L2 / collision / obj_col (stp3 and uniad; the sparsedrive and
momworld collision rates; both averages) and TPC (aligned and legacy = MomAD's Consist, over the
samples with a complete future in dataset order), `momworld.metrics.open_loop`. Simulated:
NAVSIM-style PDMS (v1, no human filter) and EPDMS (v2, human filter), `momworld.metrics.pdm`,
each plan scored on its own (so the EP normaliser is the best of that plan and PDM-Closed, as
in NAVSIM). FPS: planning frames per second of the planner alone (batched as evaluated), with
the device named. Target-free samples (a dataset built with `targets="optional"`: frames
without a logged future) are never scored: they are left out, and `EvalResult.target_free`
and a note count them.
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
from momworld.metrics.pdm import build_pdm_scene, score_each
from momworld.metrics.pdm.conventions import DEFAULT_CONVENTION, Convention
from momworld.executor import ExecutorSpec, Setup, WorkerLost, run_tasks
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
    fps: float | None  # None: a planner that costs nothing (no meaningful rate)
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
    pdm_convention: str = DEFAULT_CONVENTION.value  # `momworld.metrics.pdm.conventions`
    target_free: int = 0  # samples left out: no logged future, nothing to score them against

    def method(self, name: str) -> MethodResult:
        for m in self.methods:
            if m.name == name:
                return m
        raise KeyError(name)


def _plan_all(planner: Planner, batches: list, workers: int = 1,
              progress: Callable[[int], None] | None = None,
              executor: ExecutorSpec | str | None = None) -> tuple[np.ndarray, float]:
    """Plans (S, T, 3) in dataset order and planning frames per second. A planner that plans
    from the raw scene (`plan_sample(i)`) runs in worker processes; FPS is then per process.
    `progress(samples planned)` is called as they are done."""
    if hasattr(planner, "plan_sample"):
        indices = list(range(sum(b.batch_size for b in batches)))
        start = time.perf_counter()
        done = _pool_map(_plan_chunk, [(planner, c) for c in _chunks(indices, workers)],
                         workers, progress, executor)
        seconds = (time.perf_counter() - start) * max(1, min(workers, len(indices)))
        plans = np.stack([p for _, p in sorted(done, key=lambda r: r[0])])
        return plans, len(plans) / max(seconds, 1e-9)
    plans, seconds = [], 0.0
    for batch in batches:
        start = time.perf_counter()
        plans.append(planner.plan(batch))
        seconds += time.perf_counter() - start
        if progress:
            progress(sum(len(p) for p in plans))
    out = np.concatenate(plans)
    return out, len(out) / max(seconds, 1e-9)


def _targets(batches: list) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {}
    for batch in batches:
        t, m = batch.targets, batch.meta
        for key, value in (("gt", t.trajectory), ("eval_boxes", t.eval_boxes),
                           ("eval_boxes_mask", t.eval_boxes_mask), ("scene_index", m.scene_index),
                           ("time_index", m.time_index), ("ego_pose", m.ego_pose)):
            parts.setdefault(key, []).append(value.numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


def _score_chunk(dataset, interval: float, items: list,
                 convention: str = DEFAULT_CONVENTION.value) -> list:
    """Worker: items of (sample index, plans (P, T, 3), previous plans (P, T, 3) or None) ->
    (sample index, v1 metric -> (P,), v2 metric -> (P,))."""
    out = []
    for i, plans, previous in items:
        si, t = dataset.sample_key(i)
        pscene = build_pdm_scene(dataset.scene(si), t, horizon=PDM_HORIZON)
        if pscene.previous_start is None:
            previous = None
        v1, v2 = score_each(pscene, plans, interval, previous_plans=previous,
                            human_filter=pscene.human_plan is not None, convention=convention)
        out.append((i, {k: (v1.ep_v1 if k == "ep" else getattr(v1, k)) for k in PDM_V1_KEYS},
                    {k: getattr(v2, k) for k in PDM_V2_KEYS}))
    return out


def _plan_chunk(planner, indices: list[int]) -> list:
    return [(i, planner.plan_sample(i)) for i in indices]


def _pool_map(fn, chunks: list, workers: int, progress: Callable[[int], None] | None,
              executor: ExecutorSpec | str | None = None) -> list:
    """fn(*chunk) over chunks on the executor's `workers` workers (in this process for a local
    run with workers <= 1); results concatenated in completion order (each item carries its
    sample index)."""
    results: list = []
    executor = ExecutorSpec.of(executor)
    if executor.in_process(workers if len(chunks) > 1 else 1):
        for chunk in chunks:
            results += fn(*chunk)
            if progress:
                progress(len(results))
        return results
    try:
        with run_tasks(fn, chunks, workers, executor, Setup(context="spawn")) as done:
            for _, part in done:
                results += part
                if progress:
                    progress(len(results))
    except WorkerLost as exc:
        raise RuntimeError(f"{exc} while evaluating chunk {exc.index} of {len(chunks)}; "
                           "rerun the command") from None
    return results


def _chunks(indices: list[int], workers: int) -> list[list[int]]:
    size = max(1, min(32, -(-len(indices) // (4 * max(workers, 1)))))
    return [indices[k: k + size] for k in range(0, len(indices), size)]


def _pdm_scores(dataset, plans: dict[str, np.ndarray], interval: float, workers: int,
                progress: Callable[[int], None] | None,
                convention: str = DEFAULT_CONVENTION.value,
                executor: ExecutorSpec | str | None = None) -> dict[str, tuple[dict, dict]]:
    """Per planner name: (v1 metric -> (S,), v2 metric -> (S,)). Each planner's plan is scored
    as if submitted alone (`score_each`); EC compares it with the same planner's plan 0.5 s
    earlier in the same scene when the split holds that sample."""
    names = list(plans)
    stacked = np.stack([plans[n] for n in names], 1)  # (S, P, T, 3)
    keys = [dataset.sample_key(i) for i in range(len(dataset))]
    index = {k: i for i, k in enumerate(keys)}
    items = []
    for i, (si, t) in enumerate(keys):
        prev = index.get((si, t - int(round(0.5 / dataset.scene_dt(si)))))
        items.append((i, stacked[i], None if prev is None else stacked[prev]))
    chunks = [(dataset, interval, [items[i] for i in c], convention)
              for c in _chunks(list(range(len(items))), workers)]
    done = sorted(_pool_map(_score_chunk, chunks, workers, progress, executor), key=lambda r: r[0])
    out = {}
    for p, name in enumerate(names):
        v1 = {k: np.array([r[1][k][p] for r in done]) for k in PDM_V1_KEYS}
        v2 = {k: np.array([r[2][k][p] for r in done]) for k in PDM_V2_KEYS}
        out[name] = (v1, v2)
    return out


def evaluate_planners(planners: Sequence[Planner], dataset, *, batch_size: int = 16,
                      pdm: bool = True, device: str = "cpu", workers: int = 2,
                      progress: Callable[[str, int, int], None] | None = None,
                      pdm_convention: str = DEFAULT_CONVENTION.value,
                      executor: ExecutorSpec | str | None = None) -> EvalResult:
    """Plan all samples of `dataset` (a `MomWorldDataset`, in its order) with each planner and
    evaluate them on the same samples; PDMS / EPDMS under `pdm_convention` ('navsim' or
    'momworld', `momworld.metrics.pdm.conventions`). PDM scoring and raw-scene planners
    (PDM-Closed) run on `executor` ('local', 'ray', 'auto', `momworld.executor`)."""
    pdm_convention = Convention.parse(pdm_convention).value
    notes = []
    target_free = getattr(dataset, "num_target_free", 0)
    if target_free:
        dataset = dataset.with_targets()
        notes.append(f"{target_free} target-free samples (no logged future, e.g. navhard's "
                     "stage-two scenes) skipped: they are planned by `momworld export "
                     "navsim-submission`, never scored here")
    if len(dataset) == 0:
        raise ValueError(f"{dataset.folder}: the {dataset.split} split has no samples"
                         + (f" with targets ({target_free} target-free)" if target_free else ""))
    cfg = dataset.config
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate)
    batches = list(loader)  # built once, planned by every planner
    targets = _targets(batches)
    plans, fps = {}, {}
    for planner in planners:
        cb = (lambda i, name=planner.name: progress(f"planning: {name}", i, len(dataset))) \
            if progress else None
        plans[planner.name], fps[planner.name] = _plan_all(planner, batches, workers, cb,
                                                           executor)
        if getattr(planner, "costs_nothing", False):
            fps[planner.name] = None
    scores = {}
    if pdm and cfg.horizon + 1e-9 >= PDM_HORIZON:
        cb = (lambda i: progress("PDM scoring", i, len(dataset))) if progress else None
        scores = _pdm_scores(dataset, plans, cfg.waypoint_interval, workers, cb, pdm_convention,
                             executor)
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
    return EvalResult(methods, turning, len(dataset), dataset.split, notes, pdm_convention,
                      target_free)


def _device_name(device: str) -> str:
    if str(device).startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(device))
    import platform

    return f"CPU ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"
