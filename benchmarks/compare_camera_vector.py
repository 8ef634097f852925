"""Camera MomWorld vs vector MomWorld on one data folder at the same budget, over seeds.

Both models use one config (the `tiny` preset plus `COMMON`) except the encoder (`CAMERA`),
train for the same number of Adam steps (batch 4, the training split) on the same sample
order for a given seed, and are scored on the validation split (networks unseen in training):
open-loop L2 and collision rate at 1/2/3 s, before training (step 0) and after, and for the
camera model the perception metrics of its detection and map heads. Constant velocity is the
reference. The camera model reads the folder's stored views (`momworld generate --cameras`),
rendered on the fly where a frame is not stored.

Intervals: each metric is a mean over validation samples; differences (camera - vector,
model - constant velocity, trained - step 0) are per sample, averaged over the seeds, with a
95 % paired cluster bootstrap over blocks of `--block` seconds of each validation scene
(consecutive samples of one scene are correlated), and the spread over seeds (mean +- std of
the per-seed values). CPU time is process CPU time (the machine may be shared).

The candidate score keeps its sub-score terms; without a target cache (`momworld targets`,
which needs a horizon of at least 4 s) their heads are not trained, so `COMMON` leans the
score on imitation and the report gives the share of plans that are imitation's argmax.

    python benchmarks/compare_camera_vector.py DATA --steps 400 --seeds 0,1,2 --out run.json

Results are written after every trained model (temp file + rename); a re-run with the same
setup and `--out` keeps the runs already there. Seeds can run in parallel processes, one
`--seeds S --out sS.json` each, and be summarised together by
`--seeds 0,1,2 --also s0.json s1.json s2.json --out all.json` (nothing is trained again;
`--no-train` summarises whatever runs are there).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from momworld.config import preset_config
from momworld.data.cameras import CameraViews
from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.model.planner import MomWorld
from momworld.sim.bootstrap import bootstrap_ratio
from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.perception_eval import evaluate_perception

# the sumo-6s preset's training recipe without its sizes: the score leans on imitation
# (weight 4), MoFlow starts as the identity with an open, fast HARF gate, L_world stays off
# the scene encoder
COMMON = ["model.encoder.num_queries=16", "model.scorer.imitation_weight=4.0",
          "model.refine.gate_init=0", "model.refine.gate_lr_scale=50",
          "model.flow.zero_init_output=true", "model.world.encoder_gradient=false"]
CAMERA = ["model.encoder.kind=camera", "model.encoder.camera.backbone=resnet18",
          "model.encoder.camera.width=8", "model.encoder.camera.lifting_layers=1"]
MODELS = {"vector": [], "camera": CAMERA}
HORIZONS = (1.0, 2.0, 3.0)
BATCH = 4


class _Planner(ModelPlanner):
    """ModelPlanner that also records, per sample, whether the chosen candidate is the
    imitation head's argmax."""

    def __init__(self, name: str, model, views=None) -> None:
        super().__init__(name, model, views=views)
        self.agrees: list[np.ndarray] = []

    @torch.no_grad()
    def plan(self, batch) -> np.ndarray:
        inputs = batch.inputs if self.views is None else self.views.attach_inputs(batch)
        out = self.model(inputs)
        score = out.score
        top = score.candidate_index[score.imitation_logits.argmax(-1)]
        self.agrees.append((top == score.best).numpy())
        return out.refined_plan.double().numpy()


def train(model: MomWorld, data: MomWorldDataset, views, steps: int, lr: float,
          seed: int) -> dict:
    """`steps` Adam steps of batch 4 on `data` in the seed's order; losses and CPU time."""
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    order = np.random.default_rng(seed).permutation(np.resize(np.arange(len(data)), steps * BATCH))
    losses, cpu = [], 0.0
    model.train()
    for step in range(steps):
        start = time.process_time()
        batch = collate([data[int(i)] for i in order[BATCH * step: BATCH * (step + 1)]])
        if views is not None:
            batch = views.attach(batch)
        total, terms = model.loss(batch, model(batch))
        opt.zero_grad()
        total.backward()
        opt.step()
        cpu += time.process_time() - start
        losses.append({k: float(terms[k].detach()) for k in ("plan", "percep") if k in terms})
    k = min(10, steps)
    return {"cpu_s_per_step": cpu / max(steps, 1),
            "loss_first": {n: float(np.mean([x[n] for x in losses[:k]])) for n in losses[0]},
            "loss_last": {n: float(np.mean([x[n] for x in losses[-k:]])) for n in losses[0]}}


def per_sample(planner, val: MomWorldDataset) -> dict[str, list]:
    """Per validation sample (NaN where the sample is not evaluated): L2 and collided-so-far
    at each horizon."""
    ol = evaluate_planners([planner], val, batch_size=8, pdm=False, workers=1).methods[0].open_loop
    out = {}
    for h in HORIZONS:
        k = int(np.argmin(np.abs(ol.step_times - h)))
        out[f"L2 {h:g}s"] = np.where(ol.valid, ol.l2[:, k], np.nan).tolist()
        out[f"col {h:g}s %"] = np.where(ol.valid, 100.0 * ol.collided[:, : k + 1].any(1),
                                        np.nan).tolist()
    return out


def evaluate(name: str, model: MomWorld, val: MomWorldDataset, views) -> dict:
    planner = _Planner(name, model, views)
    row = {"samples": per_sample(planner, val),
           "imitation_argmax_share": float(np.concatenate(planner.agrees).mean())}
    if views is not None:
        perception = evaluate_perception(model, val, views, batch_size=8)
        row["perception"] = {k: perception[k] for k in ("detection mAP", "map mAP")}
    return row


def run_one(name: str, folder: str, vocab: torch.Tensor, steps: int, lr: float,
            seed: int) -> dict:
    """Build (seeded), score at step 0, train, score again."""
    cfg = preset_config("tiny", [*COMMON, *MODELS[name]])
    data = MomWorldDataset(folder, cfg.data, "train", vocab=vocab.numpy())
    val = MomWorldDataset(folder, cfg.data, "val", vocab=vocab.numpy())
    views = (CameraViews(data), CameraViews(val)) if name == "camera" else (None, None)
    start = time.process_time()
    torch.manual_seed(seed)
    model = MomWorld(cfg, vocab)
    step0 = evaluate(name, model, val, views[1])
    record = train(model, data, views[0], steps, lr, seed)
    record |= {"step0": step0, "trained": evaluate(name, model, val, views[1]),
               "cpu_s": time.process_time() - start}
    return record


def clusters(val: MomWorldDataset, block: float) -> np.ndarray:
    """(S,) a label per validation sample: its scene and `block`-second slice of it."""
    keys = []
    for i in range(len(val)):
        scene, t = val.sample_key(i)
        keys.append((scene, int(t * val.scene_dt(scene) // block)))
    return np.unique(np.array(keys), axis=0, return_inverse=True)[1].reshape(-1)


def interval(values: np.ndarray, groups: np.ndarray) -> dict:
    """Mean of the per-sample `values` (S,) over the valid ones with a cluster bootstrap."""
    ok = np.isfinite(values)
    n = groups.max() + 1
    num = np.bincount(groups[ok], values[ok], minlength=n)
    den = np.bincount(groups[ok], minlength=n).astype(float)
    est = bootstrap_ratio(num, den, samples=2000, seed=0)
    return {"mean": est.mean, "lo": est.lo, "hi": est.hi, "clusters": int((den > 0).sum())}


def summarise(results: dict, groups: np.ndarray) -> dict:
    """Per model and stage: mean, std over seeds; differences with intervals."""
    cv = {k: np.asarray(v, float) for k, v in results["constant velocity"].items()}
    metrics = list(cv)
    runs = {m: [results["runs"][f"{m}-s{s}"] for s in results["setup"]["seeds"]
                if f"{m}-s{s}" in results["runs"]] for m in MODELS}

    def values(model: str, stage: str, metric: str) -> np.ndarray:  # (seeds, S)
        return np.array([r[stage]["samples"][metric] for r in runs[model]], float)

    out: dict = {"constant velocity": {m: interval(cv[m], groups) for m in metrics}}
    for model in MODELS:
        if not runs[model]:
            continue
        for stage in ("step0", "trained"):
            out[f"{model} {stage}"] = {
                m: {"seeds": [float(np.nanmean(v)) for v in values(model, stage, m)],
                    **interval(values(model, stage, m).mean(0), groups)} for m in metrics}
        out[f"{model} trained - step0"] = {
            m: interval((values(model, "trained", m) - values(model, "step0", m)).mean(0),
                        groups) for m in metrics}
        out[f"{model} - constant velocity"] = {
            m: interval(values(model, "trained", m).mean(0) - cv[m], groups) for m in metrics}
    paired = [s for s in results["setup"]["seeds"]
              if all(f"{m}-s{s}" in results["runs"] for m in MODELS)]
    if paired:
        def seeded(model: str, metric: str) -> np.ndarray:
            return np.array([results["runs"][f"{model}-s{s}"]["trained"]["samples"][metric]
                             for s in paired], float)

        out["camera - vector"] = {}
        for m in metrics:
            diff = seeded("camera", m) - seeded("vector", m)  # (seeds, S), same samples
            out["camera - vector"][m] = {"seeds": [float(np.nanmean(d)) for d in diff],
                                         **interval(diff.mean(0), groups)}
    return out


def _cell(entry: dict) -> str:
    text = f"{entry['mean']:.2f} [{entry['lo']:.2f}, {entry['hi']:.2f}]"
    if len(entry.get("seeds", [])) > 1:
        text += f" (seeds {np.mean(entry['seeds']):.2f} +- {np.std(entry['seeds'], ddof=1):.2f})"
    return text


def markdown(summary: dict) -> str:
    metrics = list(summary["constant velocity"])
    lines = ["| validation | " + " | ".join(metrics) + " |", "|---" * (len(metrics) + 1) + "|"]
    for row, entry in summary.items():
        lines.append(f"| {row} | " + " | ".join(_cell(entry[m]) for m in metrics) + " |")
    return "\n".join(lines)


def _write(path: str, results: dict) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(results, fh)
    os.replace(tmp, path)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated training seeds")
    parser.add_argument("--block", type=float, default=4.0,
                        help="seconds of a scene per bootstrap cluster")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="", help="results JSON (kept runs are reused)")
    parser.add_argument("--also", nargs="*", default=[],
                        help="results JSONs of other processes (same setup) whose runs count")
    parser.add_argument("--no-train", action="store_true",
                        help="summarise the kept runs only (a partial result)")
    args = parser.parse_args(argv)
    try:
        args.seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        parser.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    if args.steps < 1 or args.lr <= 0 or args.block <= 0 or not args.seeds:
        parser.error("--steps must be >= 1, --lr and --block > 0, --seeds not empty")
    if not (Path(args.data) / "vocab.npy").is_file():
        parser.error(f"{args.data}: no vocab.npy (a folder made by `momworld generate` with a "
                     "64-entry `momworld vocab` of the tiny preset)")
    return args


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    vocab = torch.as_tensor(np.load(f"{args.data}/vocab.npy"), dtype=torch.float32)
    cfg = preset_config("tiny", COMMON)
    val = MomWorldDataset(args.data, cfg.data, "val", vocab=vocab.numpy())
    setup = {"steps": args.steps, "batch_size": BATCH, "lr": args.lr, "seeds": args.seeds,
             "block_s": args.block, "preset": "tiny", "common": COMMON, "camera": CAMERA,
             "val_samples": len(val)}
    results = {"setup": setup, "runs": {}}
    same = {k: v for k, v in setup.items() if k != "seeds"}
    for path in [*args.also, *([args.out] if args.out and Path(args.out).is_file() else [])]:
        kept = json.loads(Path(path).read_text())
        if {k: v for k, v in kept["setup"].items() if k != "seeds"} != same:
            raise ValueError(f"{path}: another setup than this run's; give another --out")
        results["runs"] |= kept["runs"]
    results["constant velocity"] = per_sample(ConstantVelocityPlanner(cfg.data), val)
    wall = time.perf_counter()
    for seed in args.seeds:
        for name in MODELS:
            key = f"{name}-s{seed}"
            if key not in results["runs"] and args.no_train:
                continue
            if key not in results["runs"]:
                results["runs"][key] = run_one(name, args.data, vocab, args.steps, args.lr, seed)
                results["runs"][key]["wall_s"] = time.perf_counter() - wall
                wall = time.perf_counter()
                if args.out:
                    _write(args.out, results)
            r = results["runs"][key]
            perception = json.dumps(r["trained"].get("perception", {}))
            print(f"{key}: {r['cpu_s_per_step']:.3f} CPU s/step, loss {r['loss_first']} -> "
                  f"{r['loss_last']}, imitation argmax {r['trained']['imitation_argmax_share']:.2f}"
                  f", perception {perception}", flush=True)
    results["summary"] = summarise(results, clusters(val, args.block))
    if args.out:
        _write(args.out, results)
    print(markdown(results["summary"]))
    return results


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError) as exc:  # bad data folder: one line, no traceback
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
