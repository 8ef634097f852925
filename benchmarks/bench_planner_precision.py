"""Does reduced precision keep the ranking? A trained checkpoint planned in fp32, in pure bf16
(`model.scorer.rescore_top=0`) and with the bf16 shortlist rescored in fp32 (the default
`rescore_top`) on the samples of a world: top-1 candidate agreement with fp32 of both, the
share of scenes whose fp32 winner is in bf16's top K (the K a shortlist needs), the open-loop
metrics of fp32 and the shortlist path to two decimals, and the scoring CPU time of each in
the same run (interleaved batches). With `--vocab` the checkpoint scores another vocabulary
(e.g. a larger one; the scorer is vocabulary-agnostic, its imitation prior is then unused).
One JSON line.

    python benchmarks/bench_planner_precision.py --checkpoint RUN --data DATA --split all

On a CPU without AMX / AVX-512-BF16 bf16 runs emulated: the agreement figures hold, the time
ratio does not (it is printed with the CPU's capability).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.model.decoder_inference import shortlist_rows
from momworld.model.io import load_weights
from momworld.model.precision import cpu_capability, with_precision
from momworld.training.baselines import ModelPlanner
from momworld.training.evaluate import evaluate_planners

HEADLINE = ("l2_stp3_avg_shown", "collision_stp3_sparsedrive_avg_shown", "tpc_aligned_avg_shown",
            "l2_uniad_avg_shown")
KS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 768)


class _First(Subset):
    """The first `count` samples of a `MomWorldDataset`, with its attributes (config, folder,
    split, per-sample look-ups by index) kept."""

    def __init__(self, dataset, count: int) -> None:
        super().__init__(dataset, range(min(count, len(dataset))))

    def __getattr__(self, name):
        return getattr(self.dataset, name)


def _load(checkpoint: str, precision: str, vocab: torch.Tensor | None, rescore_top=None):
    model = with_precision(load_weights(checkpoint), precision)
    if rescore_top is not None:
        model.scorer.cfg = dataclasses.replace(model.scorer.cfg, rescore_top=rescore_top)
    if vocab is None:
        return model
    scorer = dataclasses.replace(model.scorer.cfg, num_candidates=vocab.shape[0],
                                 prior_correction=0.0)
    cfg = model.config
    model.config = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, scorer=scorer))
    model.scorer.cfg = scorer
    model.vocab = vocab.clone()
    model.imitation_prior_sum = torch.zeros(vocab.shape[0], dtype=torch.float64)
    model.imitation_prior_count = torch.zeros((), dtype=torch.float64)
    return model


def _agreement(models: dict, dataset, batch_size: int) -> tuple[dict, dict]:
    """Top-1 agreements with fp32, recall of fp32's winner in bf16's top K, CPU times."""
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate)
    same = {k: 0 for k in models if k != "fp32"}
    recall = {k: 0 for k in KS}
    total, times, plan_diff = 0, {k: 0.0 for k in models}, 0.0
    with torch.inference_mode():
        for batch in loader:
            out = {}
            for name, model in models.items():
                start = time.process_time()
                out[name] = model(batch.inputs)
                times[name] += time.process_time() - start
            best = out["fp32"].score.best  # (B,)
            for name in same:
                same[name] += int((out[name].score.best == best).sum())
            approx = out["bf16_pure"].scores  # (B, N)
            rank = (approx > approx.gather(1, best[:, None])).sum(1)  # bf16 rank of fp32's best
            for k in KS:
                recall[k] += int((rank < k).sum())
            total += batch.batch_size
            diff = out["bf16_shortlist"].refined_plan - out["fp32"].refined_plan
            plan_diff = max(plan_diff, float(diff.abs().max()))
    n = models["fp32"].vocab.shape[0]
    return {"scenes": total, "candidates": n,
            "top1_agreement": {k: round(v / total, 4) for k, v in same.items()},
            "fp32_winner_in_bf16_top_k": {k: round(v / total, 4) for k, v in recall.items()
                                          if k <= n},
            "max_refined_plan_diff_m": plan_diff}, times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="all")
    parser.add_argument("--precision", default="bf16")
    parser.add_argument("--vocab", default="", help=".npy vocabulary to score instead")
    parser.add_argument("--samples", type=int, default=0, help="first S samples (0: all)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=16)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    vocab = torch.from_numpy(np.load(args.vocab)).float() if args.vocab else None
    models = {"fp32": _load(args.checkpoint, "fp32", vocab),
              "bf16_shortlist": _load(args.checkpoint, args.precision, vocab),
              "bf16_pure": _load(args.checkpoint, args.precision, vocab, rescore_top=0)}
    dataset = MomWorldDataset(args.data, models["fp32"].config.data, args.split)
    if args.samples:
        dataset = _First(dataset, args.samples)
    agreement, times = _agreement(models, dataset, args.batch_size)
    print(json.dumps(agreement), file=sys.stderr, flush=True)  # before the slower part
    planners = [ModelPlanner(k, models[k]) for k in ("fp32", "bf16_shortlist")]
    result = evaluate_planners(planners, dataset, batch_size=args.batch_size, pdm=False)
    open_loop = {m.name: {k: round(float(v), 2) for k, v in m.open_loop.summary().items()
                          if isinstance(v, (int, float))} for m in result.methods}
    differ = sorted(k for k in open_loop["fp32"]
                    if open_loop["fp32"][k] != open_loop["bf16_shortlist"].get(k))
    open_loop = {name: {k: v for k, v in values.items() if k in HEADLINE}
                 for name, values in open_loop.items()}
    sc = models["bf16_shortlist"].scorer.cfg
    print(json.dumps({
        "checkpoint": args.checkpoint, "split": args.split, "precision": args.precision,
        "cpu": cpu_capability(), "rescore_top": sc.rescore_top,
        "rows_rescored": shortlist_rows(sc.rescore_top, agreement["candidates"],
                                        torch.device("cpu")),
        **agreement, "open_loop_2dp": open_loop, "open_loop_keys_differing_2dp": differ[:8],
        "open_loop_keys_differing_count": len(differ),
        "planner_cpu_s": {k: round(v, 3) for k, v in times.items()},
        "speedup_vs_fp32": {k: round(times["fp32"] / v, 2) for k, v in times.items()},
    }))


if __name__ == "__main__":
    main()
