"""Why does a trained run plan too slow? Per bucket of the current ego speed (a planner input, so
a calibrated planner has no bias in any bucket), the planned vs driven mean speed over the
horizon, and L2 (stp3 Avg 1-6 s), for the plans one checkpoint makes with different candidate
rules: the full score S (the run's config), the imitation argmax alone, the sub-score terms
alone, S with another imitation weight, S with the prior correction, the oracle (the vocabulary
entry nearest to the expert) and constant velocity. One JSON line (per-sample L2 left out).

    python benchmarks/bench_speed_bias.py --data DATA --run RUN --split val \
        --weights 1,4 --tau 0,1

Tune on a split of training networks (`train.select_networks`, or a data folder holding
training networks only), never on the networks a report shows.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from torch.utils.data import DataLoader

from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.data.schema import EgoIndex
from momworld.metrics.speed_buckets import speed_buckets
from momworld.model.io import load_weights
from momworld.model.scorer import aggregate_score


def _plans(model, dataset, weights, taus, batch_size):
    vocab = model.vocab.double()
    excess = model.imitation_prior_excess()
    excess = None if excess is None else excess.double()
    plans: dict[str, list[np.ndarray]] = {}
    gts = []

    def put(name, index):
        plans.setdefault(name, []).append(vocab[index].numpy())

    with torch.no_grad():
        for batch in DataLoader(dataset, batch_size=batch_size, collate_fn=collate):
            out = model(batch.inputs)
            imi = out.score.imitation_logits.double()
            sub = out.score.subscore_logits.double()
            log_pi = torch.log_softmax(imi, -1)
            rest = aggregate_score(imi, sub, 0.0)  # the sub-score terms alone
            plans.setdefault("run", []).append(out.base_plan.double().numpy())
            put("imitation", imi.argmax(-1))
            put("subscores", rest.argmax(-1))
            for w in weights:
                for tau in taus:
                    if tau > 0 and excess is None:
                        continue
                    adj = 0.0 if tau == 0 else tau * excess
                    put(f"w{w:g}_tau{tau:g}", (rest + w * (log_pi - adj)).argmax(-1))
            gt = batch.targets.trajectory.double()
            ade = (vocab[None, :, :, :2] - gt[:, None, :, :2]).norm(dim=-1).mean(-1)
            put("oracle", ade.argmin(-1))
            gts.append(gt.numpy())
    return {k: np.concatenate(v) for k, v in plans.items()}, np.concatenate(gts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--run", required=True, help="run folder or .safetensors checkpoint")
    ap.add_argument("--split", default="val")
    ap.add_argument("--weights", default="1,4", help="imitation weights to try")
    ap.add_argument("--tau", default="0,1", help="prior corrections to try")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = load_weights(args.run)
    cfg = model.config
    dataset = MomWorldDataset(args.data, cfg.data, args.split)
    weights = [float(x) for x in args.weights.split(",")]
    taus = [float(x) for x in args.tau.split(",")]
    plans, gts = _plans(model, dataset, weights, taus, args.batch_size)
    now = np.empty(len(dataset))
    for i in range(len(dataset)):
        si, t = dataset.sample_key(i)
        st = dataset.scene(si).ego.states[t]
        now[i] = np.hypot(st[EgoIndex.VX], st[EgoIndex.VY])
    dt = cfg.data.waypoint_interval
    steps = np.arange(gts.shape[1])
    plans["constant_velocity"] = np.zeros_like(gts)
    plans["constant_velocity"][..., 0] = now[:, None] * dt * (steps + 1)
    shown = np.arange(int(round(1.0 / dt)) - 1, gts.shape[1], int(round(1.0 / dt)))  # 1..6 s
    out = {"run": str(args.run), "split": args.split, "samples": len(dataset),
           "imitation_weight": cfg.model.scorer.imitation_weight,
           "prior_correction": cfg.model.scorer.prior_correction, "rules": {}}
    for name, p in plans.items():
        err = np.linalg.norm(p[..., :2] - gts[..., :2], axis=-1)  # (S, T)
        stp3 = np.cumsum(err, 1) / (steps + 1)
        rows = speed_buckets(p, gts, dt, by=now)
        out["rules"][name] = {
            "l2_avg": round(float(stp3[:, shown].mean()), 4),
            "bias_by_current_speed": {f"{r.low:g}-{r.high:g}": {
                "samples": r.count, "driven": round(r.driven, 3), "planned": round(r.planned, 3),
                "bias": round(r.bias, 4)} for r in rows}}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
