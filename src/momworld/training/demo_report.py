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
from momworld.data.schema import EgoIndex
from momworld.data.scene_io import atomic_write_bytes
from momworld.data.vocab import ego_futures, load_vocabulary
from momworld.metrics.speed_buckets import speed_bucket_markdown, speed_buckets
from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner, PDMClosedPlanner
from momworld.model.planner import MomWorld
from momworld.training.eval_run import load_weights
from momworld.training.evaluate import evaluate_planners
from momworld.training.report import eval_markdown, eval_summary
from momworld.training.report_text import annotate_base_rows, checkpoint_sentence, \
    comparison_lines, moflow_effect, moflow_lines
from momworld.model.harf import horizon_weights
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


REFINED, BASE = "MomWorld", "MomWorld base plan (tau0, no MoFlow)"


def _validation_gates(model: MomWorld, dataset, count: int = 64):
    """Retention and reset (H, D) averaged over up to `count` evenly spaced samples."""
    idx = np.linspace(0, len(dataset) - 1, min(count, len(dataset))).round().astype(int)
    o = model(collate([dataset[int(i)] for i in idx]).inputs)
    if o.rollout is None:
        return None
    label = f"mean of {len(idx)} validation samples"
    return label, (o.rollout.retention.mean(0).numpy(), o.rollout.reset.mean(0).numpy())


def _correction(model: MomWorld, result, dataset) -> dict:
    eff = moflow_effect(result.method(REFINED).plans, result.method(BASE).plans)
    t = dataset.config.waypoint_interval * np.arange(1, dataset.config.num_waypoints + 1)
    gamma = horizon_weights(len(t), model.config.model.refine.horizon_factor).numpy()
    return {"time": t, "moved": eff["moved"], "gate": float(model.fusion.gate().detach()),
            "gamma": gamma}


@torch.no_grad()
def _figures(out: Path, dataset, models: dict[str, MomWorld], result, runs: dict[str, Path],
             vocab: np.ndarray) -> dict[str, Path]:
    figs: dict[str, Path] = {}
    model = models["MomWorld"]
    picks = _examples(dataset, result.turning)
    gates = {}
    population = _validation_gates(model, dataset)
    if population is not None:
        gates[population[0]] = population[1]
    for label, i in picks.items():
        batch = collate([dataset[i]])
        o = model(batch.inputs)
        si, t = dataset.sample_key(i)
        scores = np.full(len(vocab), -np.inf)
        rows = o.score.candidate_index.cpu().numpy()  # the vocabulary's (route candidates after)
        scores[rows] = o.scores[0, :len(rows)].cpu().numpy()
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
                                   out / "figures" / "gates.png",
                                   model.config.model.world.persistence_init,
                                   _correction(model, result, dataset))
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


def _last_checkpoint(run: Path) -> tuple[Path, int | None]:
    """The run's last checkpoint and its optimiser step (None when its metadata is missing)."""
    path = run / "checkpoints" / "last.safetensors"
    meta = path.with_name("last.meta.json")
    step = json.loads(meta.read_text()).get("global_step") if meta.is_file() else None
    return path, step


def _captions(figs: dict[str, Path], result, gate: float) -> dict[str, str]:
    eff = moflow_effect(result.method(REFINED).plans, result.method(BASE).plans)
    text = {
        "gates": "What the gates did. Left, middle: MoLWM's retention rho_k and reset g_k along "
                 "the latent rollout (mean over the D channels, band: 10-90 % of the "
                 "channels), for the mean of validation samples and the example samples, "
                 "against their values at initialisation (dashed). Right: how far MoFlow + "
                 f"HARF moved the plan at each waypoint (mean {eff['mean']:.3f} m over all "
                 f"validation samples), with the learned gate sigma(b) = {gate:.3f}.",
        "consecutive": "Three consecutive planning frames of one validation scene (the one "
                       "with the largest heading change), each in its own ego frame: "
                       "MomWorld's refined plan, the base planner's plan and the expert "
                       "future. Temporal consistency (TPC) is how much a plan changes from one "
                       "frame to the next.",
        "training_curves": "Training: the total loss of each run per optimiser step "
                           "(validation loss per epoch, on the held-out networks), then "
                           "MomWorld's loss terms grouped by family (planning, world model, "
                           "MoFlow), log scale.",
    }
    for name in figs:
        if name.startswith("candidates_"):
            kind = name.removeprefix("candidates_")
            text[name] = (f"A {kind} validation sample in bird's-eye view (ego frame): the "
                          "best-scored vocabulary entries (up to 200) shaded by their "
                          "score S_i (dark: high), the base plan tau0 chosen by the scorer, the refined plan "
                          "after MoFlow + HARF (dotted) and the expert future (dashed); "
                          "connectors are coloured by their traffic light's state.")
    return text


def current_speeds(dataset) -> np.ndarray:
    """(S,) the ego's speed at each sample's planning step (m/s), an input of every planner."""
    out = np.empty(len(dataset))
    for i in range(len(dataset)):
        scene_index, t = dataset.sample_key(i)
        state = dataset.scene(scene_index).ego.states[t]
        out[i] = np.hypot(state[EgoIndex.VX], state[EgoIndex.VY])
    return out


def _speed_section(result, val, vocab: np.ndarray) -> str:
    """Planned vs driven speed per driven-speed bucket (with the vocabulary's oracle L2) and per
    current-speed bucket."""
    gts = ego_futures(val)
    valid = result.method(REFINED).open_loop.valid
    dt = val.config.waypoint_interval
    names = (REFINED, "Base planner", "Constant velocity")
    rows = {name: speed_buckets(result.method(name).plans, gts, dt, valid, vocab)
            for name in names}
    now = current_speeds(val)
    by_now = {name: speed_buckets(result.method(name).plans, gts, dt, valid, by=now)
              for name in names}

    def words(table):
        worst = {n: max((abs(r.bias) for r in rs if r.count >= 50), default=float("nan"))
                 for n, rs in table.items()}
        return "; ".join(f"{n}: largest |bias| {100 * w:.0f}%" if np.isfinite(w) else
                         f"{n}: no bucket has 50 samples" for n, w in worst.items())

    return ("### Speed per bucket\n\nMean speed over the horizon of each plan against the "
            "expert's (driven) mean speed (bias = planned / driven - 1; the target is within "
            "10% in every bucket of >= 50 samples). By the current ego speed, a planner input, "
            "a calibrated planner has no bias in any bucket: this table says whether plans are "
            f"too slow ({words(by_now)}).\n\n"
            + speed_bucket_markdown(by_now, bucket="current speed")
            + "\nBy the driven speed, the samples are selected on their outcome, so even a "
            "calibrated planner reads fast in the low buckets and slow in the high ones (constant "
            f"velocity shows the pattern; {words(rows)}). The last column is the vocabulary's "
            "oracle L2: the mean L2 of the best vocabulary entry to the expert future, the floor "
            "any candidate scorer can reach.\n\n" + speed_bucket_markdown(rows))


def _findings(result, gate: float, steps: dict[str, int | None],
              groups: np.ndarray | None = None) -> str:
    lines = ["## What the results show", "", checkpoint_sentence(steps),
             *moflow_lines(result, REFINED, BASE, gate),
             *comparison_lines(result, groups=groups)]
    return "\n".join(lines) + "\n"


def write_report(out: Path, data: Path, runs: dict[str, Path], train_results: dict,
                 vocab_path: Path, budget, log) -> Path:
    checkpoints = {name: _last_checkpoint(run) for name, run in runs.items()}
    models = {name: load_weights(path) for name, (path, _) in checkpoints.items()}
    steps = {name: step for name, (_, step) in checkpoints.items()}
    config = models["MomWorld"].config
    vocab = load_vocabulary(vocab_path, config.data.num_waypoints)
    val = MomWorldDataset(data, config.data, "val")
    planners = [ModelPlanner(REFINED, models["MomWorld"]),
                ModelPlanner(BASE, models["MomWorld"], "base"),
                ModelPlanner("Base planner", models["Base planner"], "refined"),
                ConstantVelocityPlanner(config.data), PDMClosedPlanner(val, config.data)]
    result = evaluate_planners(planners, val, batch_size=16,
                               progress=getattr(log, "progress", None))
    log(f"evaluated {len(planners)} planners on {result.num_samples} validation samples")
    gate = float(models["MomWorld"].fusion.gate().detach())
    figs = _figures(out, val, models, result, runs, vocab)
    captions = _captions(figs, result, gate)
    body = annotate_base_rows(eval_markdown(result, "Results on the validation networks")
                              + "\n" + _speed_section(result, val, vocab))
    fig_md = "\n\n".join(f"![{k}]({p.relative_to(out).as_posix()})\n\n*Figure {i}: "
                          f"{captions[k]}*" for i, (k, p) in enumerate(figs.items(), 1))
    scenes = np.array([val.sample_key(i)[0] for i in range(len(val))])
    text = (_header(data, budget, train_results, val) + "\n"
            + _findings(result, gate, steps, scenes)
            + "\n" + body + "\n## Figures\n\n" + fig_md)
    atomic_write_bytes(out / "report.md", (text + "\n").encode())
    eff = moflow_effect(result.method(REFINED).plans, result.method(BASE).plans)
    summary = eval_summary(result) | {
        "figures": {k: str(p.relative_to(out)) for k, p in figs.items()},
        "checkpoints": {k: {"file": str(p.relative_to(out)) if p.is_relative_to(out)
                            else str(p), "step": st} for k, (p, st) in checkpoints.items()},
        "moflow": {"gate": gate, "mean_change_m": eff["mean"], "last_change_m": eff["last"],
                   "share_moved": eff["share_moved"]}}
    atomic_write_bytes(out / "results.json", (json.dumps(summary, indent=1) + "\n").encode())
    return out / "report.md"
