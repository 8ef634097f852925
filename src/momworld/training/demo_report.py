"""The demo's report: evaluate the trained runs and the baselines on the validation networks,
draw the figures and write report.md + results.json (every number from this run)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import read_manifest
from momworld.data.scene_io import atomic_write_bytes
from momworld.data.vocab import load_vocabulary
from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner, PDMClosedPlanner
from momworld.model.planner import MomWorld
from momworld.training.eval_run import load_weights
from momworld.training.evaluate import evaluate_planners
from momworld.training.report import eval_markdown, eval_summary
from momworld.viz.figures import plot_candidates, plot_consecutive, plot_gates, \
    plot_training_curves

__all__ = ["write_report"]


def _examples(dataset, turning: np.ndarray) -> dict[str, int]:
    """A turning sample and a braking one (largest expert speed drop over the horizon)."""
    drops = []
    for i in range(len(dataset)):
        si, _ = dataset.sample_key(i)
        speed = dataset.scene(si).ego.speed[dataset.waypoint_steps(i)]
        drops.append(speed[0] - speed.min())
    picks = {"braking": int(np.argmax(drops))}
    if turning.any():
        idx = np.flatnonzero(turning)
        picks["turning"] = int(idx[len(idx) // 2])
    return picks


def _consecutive(dataset, count: int = 3) -> list[int] | None:
    """`count` samples of one scene at consecutive planning times (the most eventful: largest
    heading change), or None."""
    keys = [dataset.sample_key(i) for i in range(len(dataset))]
    best, best_turn = None, -1.0
    for i in range(len(keys) - count + 1):
        run = keys[i: i + count]
        gaps = {b[1] - a[1] for a, b in zip(run, run[1:])}
        if len({k[0] for k in run}) == 1 and len(gaps) == 1:
            turn = max(abs(dataset.heading_change(j)) for j in range(i, i + count))
            if turn > best_turn:
                best, best_turn = list(range(i, i + count)), turn
    return best


@torch.no_grad()
def _figures(out: Path, dataset, models: dict[str, MomWorld], result, runs: dict[str, Path],
             vocab: np.ndarray) -> dict[str, Path]:
    figs: dict[str, Path] = {}
    model = models["MomWorld"]
    picks = _examples(dataset, result.turning)
    gates = {}
    for label, i in picks.items():
        batch = collate([dataset[i]])
        o = model(batch.inputs)
        si, t = dataset.sample_key(i)
        scores = np.full(len(vocab), -np.inf)
        scores[o.score.candidate_index.cpu().numpy()] = o.scores[0].cpu().numpy()
        figs[f"candidates_{label}"] = plot_candidates(
            dataset.scene(si), t, vocab, scores, o.base_plan[0].numpy(),
            o.refined_plan[0].numpy(), batch.targets.trajectory[0].numpy(),
            out / "figures" / f"candidates_{label}.png",
            title=f"{label} sample {i}: candidate scores, base plan, refined plan, GT")
        if o.rollout is not None:
            gates[f"{label} (sample {i})"] = (o.rollout.retention[0].numpy(),
                                              o.rollout.reset[0].numpy())
    if gates:
        figs["gates"] = plot_gates(gates, dataset.config.rollout_interval,
                                   out / "figures" / "gates.png")
    frames = _consecutive(dataset)
    if frames is not None:
        si = dataset.sample_key(frames[0])[0]
        batch = collate([dataset[i] for i in frames])
        plans = {name: list(m(batch.inputs).refined_plan.numpy()) for name, m in models.items()}
        figs["consecutive"] = plot_consecutive(
            dataset.scene(si), [dataset.sample_key(i)[1] for i in frames], plans,
            list(batch.targets.trajectory.numpy()), out / "figures" / "consecutive.png",
            title="consecutive planning frames: MomWorld vs the base planner")
    curves = {name: sorted(run.glob("csv/version_*/metrics.csv"))[-1] for name, run in
              runs.items() if list(run.glob("csv/version_*/metrics.csv"))}
    if curves:
        figs["training_curves"] = plot_training_curves(curves, out / "figures" / "curves.png")
    return figs


def _header(data: Path, budget, train_results: dict, dataset) -> str:
    manifest = read_manifest(data)
    lines = [
        "# MomWorld demo report", "",
        f"Produced by `momworld demo --budget {budget.name}`: every number below comes from "
        "this run.", "",
        f"- World: {len(manifest.scenes)} SUMO scenes, {manifest.total_frames} frames at 10 Hz, "
        f"{len(manifest.networks)} networks; validation on {len(dataset.networks)} networks "
        f"never seen in training ({', '.join(dataset.networks)}).",
        f"- Budget: vocabulary {budget.vocab_size}, {budget.max_steps} optimiser steps, "
        f"batch {budget.batch_size}, preset sumo-6s with {', '.join(budget.overrides) or 'no'} "
        "overrides.",
    ]
    for name, r in train_results.items():
        lines.append(f"- {name}: {r.summary_line()}")
    return "\n".join(lines) + "\n"


def write_report(out: Path, data: Path, runs: dict[str, Path], train_results: dict,
                 vocab_path: Path, budget, log) -> Path:
    models = {name: load_weights(run) for name, run in runs.items()}
    config = models["MomWorld"].config
    vocab = load_vocabulary(vocab_path, config.data.num_waypoints)
    val = MomWorldDataset(data, config.data, "val")
    planners = [ModelPlanner("MomWorld", models["MomWorld"]),
                ModelPlanner("MomWorld base plan (tau0, no MoFlow)", models["MomWorld"], "base"),
                ModelPlanner("Base planner", models["Base planner"], "refined"),
                ConstantVelocityPlanner(config.data), PDMClosedPlanner(val, config.data)]
    result = evaluate_planners(planners, val, batch_size=16,
                               progress=getattr(log, "progress", None))
    log(f"evaluated {len(planners)} planners on {result.num_samples} validation samples")
    figs = _figures(out, val, models, result, runs, vocab)
    body = eval_markdown(result, "Results on the validation networks")
    fig_md = "\n".join(f"![{k}]({p.relative_to(out).as_posix()})" for k, p in figs.items())
    text = _header(data, budget, train_results, val) + "\n" + body + "\n## Figures\n\n" + fig_md
    atomic_write_bytes(out / "report.md", (text + "\n").encode())
    summary = eval_summary(result) | {"figures": {k: str(p.relative_to(out)) for k, p in
                                                  figs.items()}}
    atomic_write_bytes(out / "results.json", (json.dumps(summary, indent=1) + "\n").encode())
    return out / "report.md"
