"""Open-loop robustness to corrupted observations: the same samples planned clean and under each
corruption setting, the planners' inputs corrupted (`momworld.data.corruptions`), the targets
and the scoring untouched.

Per setting and planner, three per-sample metrics with seeded bootstrap 95% intervals over the
samples: L2 (m, mean over the plan's waypoints, samples with a whole future), collision (% of
those samples whose plan touches a ground-truth box at any waypoint, "forward" yaw rule) and
EPDMS (x 100, NAVSIM v2, when scored).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from momworld.data.batch import Batch
from momworld.data.corruptions import Corruption, corrupt_inputs
from momworld.sim.bootstrap import Estimate, bootstrap_ratio
from momworld.training.evaluate import EvalResult, MethodResult, evaluate_planners

__all__ = ["CLEAN", "CorruptedPlanner", "RobustnessResult", "evaluate_robustness",
           "method_metrics", "robustness_checkpoint", "setting_label", "subset_metrics",
           "subsets_markdown"]

CLEAN = "clean"
METRICS = ("l2", "collision", "epdms")


def setting_label(setting: Sequence[Corruption]) -> str:
    return "+".join(c.label for c in setting) if setting else CLEAN


class CorruptedPlanner:
    """A planner that sees corrupted inputs: each batch's `inputs` corrupted sample by sample,
    keyed by (scene index, log step) so that the draws do not depend on batching."""

    def __init__(self, planner, corruptions: Sequence[Corruption], seed: int = 0) -> None:
        self.planner, self.corruptions, self.seed = planner, tuple(corruptions), int(seed)
        self.name = planner.name
        self.device = getattr(planner, "device", "cpu")
        self.costs_nothing = getattr(planner, "costs_nothing", False)

    def plan(self, batch: Batch) -> np.ndarray:
        keys = np.stack([batch.meta.scene_index.numpy(), batch.meta.time_index.numpy()], 1)
        inputs = corrupt_inputs(batch.inputs, self.corruptions, self.seed, keys)
        return self.planner.plan(replace(batch, inputs=inputs))


def method_metrics(m: MethodResult, samples: int = 1000, seed: int = 0) -> dict[str, Estimate]:
    """L2, collision and EPDMS of one planner's result (see the module docstring)."""
    ol = m.open_loop
    valid = ol.valid.astype(np.float64)  # (S,)
    l2 = np.where(ol.valid, np.nanmean(ol.l2, axis=1), 0.0)
    hit = np.where(ol.valid, ol.collided.any(axis=1), False).astype(np.float64)
    out = {"l2": bootstrap_ratio(l2, valid, samples, seed=seed),
           "collision": _scaled(bootstrap_ratio(hit, valid, samples, seed=seed), 100.0)}
    if m.pdm_v2 is not None:
        epdms = np.asarray(m.pdm_v2["epdms"], np.float64)
        out["epdms"] = _scaled(bootstrap_ratio(epdms, np.ones_like(epdms), samples, seed=seed),
                               100.0)
    return out


def _scaled(e: Estimate, k: float) -> Estimate:
    return Estimate(e.mean * k, e.lo * k, e.hi * k, e.n)


@dataclass
class RobustnessResult:
    """metrics[setting label][planner name][metric] -> Estimate; settings in run order, the
    clean run first."""

    settings: list[str]
    planners: list[str]
    metrics: dict[str, dict[str, dict[str, Estimate]]]
    seed: int
    num_samples: int
    split: str
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"settings": self.settings, "planners": self.planners, "seed": self.seed,
                "samples": self.num_samples, "split": self.split, "notes": self.notes,
                "metrics": {s: {p: {k: e.to_dict() for k, e in per.items()}
                                for p, per in rows.items()} for s, rows in self.metrics.items()}}


def evaluate_robustness(planners: Sequence, dataset, settings: Sequence[Sequence[Corruption]],
                        *, seed: int = 0, batch_size: int = 16, pdm: bool = True,
                        workers: int = 2, progress: Callable[[str, int, int], None] | None = None,
                        executor=None) -> RobustnessResult:
    """Evaluate `planners` (batch planners: they plan from the inputs) clean and under each
    setting (corruptions applied together) on the same samples of `dataset`; PDM scoring runs
    on `executor` ('local' default, 'ray', 'auto', `momworld.executor`)."""
    runs = [()] + [tuple(s) for s in settings]
    metrics, notes = {}, []
    for run in runs:
        label = setting_label(run)
        wrapped = [CorruptedPlanner(p, run, seed) if run else p for p in planners]
        cb = (lambda what, i, n, label=label: progress(f"{label}: {what}", i, n)) \
            if progress else None
        result: EvalResult = evaluate_planners(wrapped, dataset, batch_size=batch_size, pdm=pdm,
                                               workers=workers, progress=cb, executor=executor)
        metrics[label] = {m.name: method_metrics(m, seed=seed) for m in result.methods}
        notes += [n for n in result.notes if n not in notes]
    return RobustnessResult([setting_label(r) for r in runs], [p.name for p in planners],
                            metrics, seed, len(dataset), dataset.split, notes)


def robustness_checkpoint(data, checkpoint, base, out, split: str,
                          settings: Sequence[Sequence[Corruption]], seed: int = 0,
                          batch_size: int = 16, pdm: bool = True, console=None,
                          progress=None, executor=None, samples: int = 0) -> str:
    """`momworld eval --corrupt`: MomWorld, the base planner (when given) and constant velocity
    clean and under each setting; writes OUT/robustness.json, robustness.md and
    degradation.png; returns the Markdown. PDM scoring runs on `executor`. samples: plan only
    that many samples evenly spaced over the split (0: every sample)."""
    import json
    from pathlib import Path

    from momworld.data.dataset import MomWorldDataset
    from momworld.data.manifest import read_manifest
    from momworld.data.scene_io import atomic_write_bytes, remove_orphaned_temporaries
    from momworld.model.io import load_weights
    from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner
    from momworld.viz.robustness import degradation_markdown, plot_degradation

    read_manifest(data)
    model = load_weights(checkpoint)
    dataset = MomWorldDataset(data, model.config.data, split)
    if samples < 0:
        raise ValueError(f"--samples {samples}: must be 0 (every sample) or more")
    if samples:
        dataset = dataset.thinned(samples)
    planners = [ModelPlanner("MomWorld", model)]
    if base is not None:
        base_model = load_weights(base)
        if base_model.config.data != model.config.data:
            raise ValueError(f"{base}: the base planner was trained with another data config "
                             "than the checkpoint; they cannot share samples")
        planners.append(ModelPlanner("Base planner", base_model))
    planners.append(ConstantVelocityPlanner(model.config.data))
    if console is not None:
        console.print(f"robustness: {len(planners)} planners x {len(settings) + 1} settings on "
                      f"{len(dataset)} {split} samples")
    result = evaluate_robustness(planners, dataset, settings, seed=seed, batch_size=batch_size,
                                 pdm=pdm, progress=progress, executor=executor)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    remove_orphaned_temporaries(out / "robustness.md", out / "robustness.json")  # a killed run's
    md = f"## Robustness of {checkpoint}\n\n" + degradation_markdown(result)
    md += "".join(f"\n> {n}\n" for n in result.notes)
    if plot_degradation(result, out / "degradation.png") is not None:
        md += "\n![degradation](degradation.png)\n"
    atomic_write_bytes(out / "robustness.md", md.encode())
    atomic_write_bytes(out / "robustness.json",
                       (json.dumps(result.to_dict(), indent=1) + "\n").encode())
    return md


def subset_metrics(result: EvalResult, masks: dict[str, np.ndarray], seed: int = 0
                   ) -> dict[str, dict[str, dict[str, Estimate]]]:
    """subset -> planner -> metric (as `method_metrics`) over the samples of each subset mask
    (S,) bool; a subset without samples is left out."""
    out = {}
    for name, mask in masks.items():
        if mask.any():
            out[name] = {m.name: method_metrics(m.subset(mask), seed=seed) for m in result.methods}
    return out


def subsets_markdown(result: EvalResult, masks: dict[str, np.ndarray], seed: int = 0) -> str:
    """One table per metric: a row per planner, a column per subset (its sample count in the
    header), mean [95% bootstrap interval over the subset's samples]."""
    from momworld.viz.robustness import METRIC_TEXT, _cell

    values = subset_metrics(result, masks, seed)
    names = list(values)
    empty = [n for n, m in masks.items() if not m.any()]
    parts = [f"Subsets of the `{result.split}` split chosen by rules on the expert's future and "
             "the map (`momworld.metrics.subsets`), bootstrap seed "
             f"{seed}; mean [95% interval over the subset's samples].\n"]
    if empty:
        parts.append(f"No sample in: {', '.join(empty)}.\n")
    for key in METRICS:
        if not names or key not in next(iter(values[names[0]].values())):
            continue
        header = ["Method"] + [f"{n} ({int(masks[n].sum())})" for n in names]
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for m in result.methods:
            lines.append("| " + " | ".join([m.name] + [_cell(values[n][m.name].get(key))
                                                     for n in names]) + " |")
        parts.append(f"{METRIC_TEXT[key]}:\n\n" + "\n".join(lines) + "\n")
    return "\n".join(parts)
