"""Camera MomWorld vs vector MomWorld on one data folder at the same small budget.

Both models use one config (the `tiny` preset plus the overrides below) except the encoder,
train for the same number of Adam steps on the same sample order (batch 4, the training
split), and are scored on the validation split (networks unseen in training): open-loop L2
and collision rate at 1/2/3 s, and for the camera model the perception metrics of its
detection and map heads. The camera model reads the folder's stored views
(`momworld generate --cameras`), rendered on the fly where a frame is not stored. CPU time
per training step is measured for each (process CPU time: the machine may be shared).

    python benchmarks/compare_camera_vector.py DATA --steps 60 [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from momworld.config import preset_config
from momworld.data.cameras import CameraViews
from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.model.planner import MomWorld
from momworld.training.baselines import ConstantVelocityPlanner, ModelPlanner
from momworld.training.evaluate import evaluate_planners
from momworld.training.perception_eval import evaluate_perception

COMMON = ["model.encoder.num_queries=16"]
CAMERA = ["model.encoder.kind=camera", "model.encoder.camera.backbone=resnet18",
          "model.encoder.camera.width=8", "model.encoder.camera.lifting_layers=1"]


def train(name: str, overrides: list[str], folder: str, vocab: torch.Tensor, steps: int,
          lr: float, seed: int) -> dict:
    cfg = preset_config("tiny", [*COMMON, *overrides])
    data = MomWorldDataset(folder, cfg.data, "train", vocab=vocab.numpy())
    views = CameraViews(data) if name == "camera" else None
    torch.manual_seed(seed)
    model = MomWorld(cfg, vocab)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    order = np.random.default_rng(seed).permutation(np.resize(np.arange(len(data)), steps * 4))
    losses, cpu = [], 0.0
    model.train()
    for step in range(steps):
        start = time.process_time()
        batch = collate([data[int(i)] for i in order[4 * step: 4 * step + 4]])
        if views is not None:
            batch = views.attach(batch)
        total, terms = model.loss(batch, model(batch))
        opt.zero_grad()
        total.backward()
        opt.step()
        cpu += time.process_time() - start
        losses.append({k: float(terms[k].detach()) for k in ("plan", "percep") if k in terms})
    return {"model": model, "cfg": cfg, "cpu_s_per_step": cpu / steps, "losses": losses}


def evaluate(name: str, run: dict, folder: str, vocab: torch.Tensor) -> dict:
    """Open-loop L2 / collision on the validation split (and perception for the camera)."""
    val = MomWorldDataset(folder, run["cfg"].data, "val", vocab=vocab.numpy())
    views = CameraViews(val) if name == "camera" else None
    planner = (ConstantVelocityPlanner(run["cfg"].data) if run["model"] is None
               else ModelPlanner(name, run["model"], views=views))
    result = evaluate_planners([planner], val, batch_size=8, pdm=False,
                               workers=1).methods[0].open_loop
    keep = result.valid
    row = {"samples": int(keep.sum())}
    for horizon in (1.0, 2.0, 3.0):
        k = int(np.argmin(np.abs(result.step_times - horizon)))
        row[f"L2 {horizon:g}s"] = float(result.l2[keep, k].mean())
        row[f"col {horizon:g}s %"] = 100.0 * float(result.collided[keep, : k + 1].any(1).mean())
    if views is not None:
        perception = evaluate_perception(run["model"], val, views, batch_size=8)
        row |= {k: perception[k] for k in ("detection mAP", "map mAP")}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    vocab = torch.as_tensor(np.load(f"{args.data}/vocab.npy"), dtype=torch.float32)
    cv = {"model": None, "cfg": preset_config("tiny", COMMON)}
    rows = {"constant velocity": evaluate("constant velocity", cv, args.data, vocab)}
    print("constant velocity", json.dumps(rows["constant velocity"]), flush=True)
    for name, overrides in (("vector", []), ("camera", CAMERA)):
        run = train(name, overrides, args.data, vocab, args.steps, args.lr, args.seed)
        first = {k: float(np.mean([x[k] for x in run["losses"][:5]])) for k in run["losses"][0]}
        last = {k: float(np.mean([x[k] for x in run["losses"][-5:]])) for k in run["losses"][0]}
        rows[name] = {"cpu_s_per_step": run["cpu_s_per_step"], "loss_first5": first,
                      "loss_last5": last, **evaluate(name, run, args.data, vocab)}
        print(name, json.dumps(rows[name]), flush=True)
    rows["setup"] = {"steps": args.steps, "batch_size": 4, "lr": args.lr, "seed": args.seed,
                     "preset": "tiny", "common": COMMON, "camera": CAMERA}
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
