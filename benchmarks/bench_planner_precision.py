"""Does reduced precision keep the ranking? A trained checkpoint planned in fp32 and in bf16
(or fp16 on a GPU) on every sample of a world: top-1 candidate agreement, the open-loop
metrics of both to two decimals, and the scoring time ratio measured in the same run
(process CPU time, interleaved batches). One JSON line.

    python benchmarks/bench_planner_precision.py --checkpoint RUN --data DATA --split all
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from torch.utils.data import DataLoader

from momworld.data.collate import collate
from momworld.data.dataset import MomWorldDataset
from momworld.model.io import load_weights
from momworld.model.precision import with_precision
from momworld.training.baselines import ModelPlanner
from momworld.training.evaluate import evaluate_planners


HEADLINE = ("l2_stp3_avg_shown", "collision_stp3_sparsedrive_avg_shown", "tpc_aligned_avg_shown",
            "l2_uniad_avg_shown")


def _agreement(models: dict, dataset, batch_size: int) -> tuple[dict, dict]:
    """Top-1 agreement with fp32 over all samples and the summed scoring CPU times."""
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate)
    same, total, times = 0, 0, {k: 0.0 for k in models}
    plan_diff = 0.0
    with torch.inference_mode():
        for batch in loader:
            best, plans = {}, {}
            for name, model in models.items():
                start = time.process_time()
                out = model(batch.inputs)
                times[name] += time.process_time() - start
                best[name], plans[name] = out.score.best, out.refined_plan
            names = list(models)
            same += int((best[names[0]] == best[names[1]]).sum())
            total += batch.batch_size
            plan_diff = max(plan_diff, float((plans[names[0]] - plans[names[1]]).abs().max()))
    return {"top1_agreement": same / total, "scenes": total,
            "max_refined_plan_diff_m": plan_diff}, times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--split", default="all")
    parser.add_argument("--precision", default="bf16")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=16)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    models = {"fp32": with_precision(load_weights(args.checkpoint), "fp32"),
              args.precision: with_precision(load_weights(args.checkpoint), args.precision)}
    dataset = MomWorldDataset(args.data, models["fp32"].config.data, args.split)
    agreement, times = _agreement(models, dataset, args.batch_size)
    result = evaluate_planners([ModelPlanner(k, m) for k, m in models.items()], dataset,
                               batch_size=args.batch_size, pdm=False)
    open_loop = {m.name: {k: round(float(v), 2) for k, v in m.open_loop.summary().items()
                          if isinstance(v, (int, float))} for m in result.methods}
    differ = sorted(k for k in open_loop["fp32"]
                    if open_loop["fp32"][k] != open_loop[args.precision].get(k))
    open_loop = {name: {k: v for k, v in values.items() if k in HEADLINE}
                 for name, values in open_loop.items()}
    print(json.dumps({
        "checkpoint": args.checkpoint, "split": args.split, "precision": args.precision,
        **agreement, "open_loop_2dp": open_loop, "open_loop_keys_differing_2dp": differ[:8],
        "open_loop_keys_differing_count": len(differ),
        "planner_cpu_s": {k: round(v, 3) for k, v in times.items()},
        "speedup_vs_fp32": round(times["fp32"] / times[args.precision], 2),
    }))


if __name__ == "__main__":
    main()
