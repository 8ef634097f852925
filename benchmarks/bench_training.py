"""Training-step throughput of MomWorld with ratios measured in the same run: today's step
(future targets encoded in train mode under no_grad, every slot), the step with the cheaper
target encoding (`momworld.model.target_encoding`), and that step under bf16 autocast (what
`train.precision=bf16-mixed` runs on CPU). Steps of the variants are interleaved on the same
batches; medians are reported, with the loss of each variant on the first batch. Times are the
process's CPU time (on a shared machine wall time mostly measures the other processes). One
JSON line.

    python benchmarks/bench_training.py --data DATA --preset sumo-6s --threads 2 --steps 6

`--trainer` compares the step as `momworld train` runs it on CPU (Lightning's deterministic
mode without torch's NaN fill, the batch collated from memoized samples) in the variants
`--variants` names (default `packed,now`; the first is the baseline of every ratio):
padded = the scene encoder over every slot (current and history frames in two calls, the
future targets with the slots compacted and each chunk's common padding cut off) and f_Q on
the concatenated rows; packed = the encoder on the valid tokens only
(`VectorSceneEncoder.forward_packed`: both frames in one call, and the future targets); now =
packed with f_Q's first layer factored by its input (`MoLWM.predict_queries`) and the targets'
polylines that repeat the previous frame's slot embedded once (a standing ego). Same batches,
interleaved (the order rotating step by step); the loss and gradients of the first batch
compared with the baseline's (equal up to float rounding: the largest relative difference is
printed); the CPU time of each part of the step (collate, forward, target encoding, the rest
of the loss, backward, optimiser) for every variant.

    python benchmarks/bench_training.py --data DATA --trainer --threads 1 --steps 6

With `--curve S`: instead, S fixed-seed steps of the new fp32 step, of the same step from a
second seed (other initial weights and noise: the run-to-run noise a difference must beat) and
of the bf16-mixed step (the first seed's weights, batches and noise), and the mean loss over
each tenth of the run with the largest gap between tenths' means of each run and the first.
The bf16 variants run only on CPUs with fast bf16 (AMX / AVX-512-BF16): elsewhere torch
emulates bf16 matrix products, far slower than fp32, and `train.precision=bf16-mixed` does not
pay.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from contextlib import nullcontext

import torch

from momworld.config import preset_config
from momworld.model import planner as planner_module
from momworld.model.example_inputs import arc_vocabulary, example_batch
from momworld.model.precision import cpu_capability, cpu_has_fast_bf16


# --trainer variants: (the encoder skips the padding slots, f_Q's first layer factored, the
# targets embed a polyline repeating the previous frame's slot once)
TRAINER_VARIANTS = {"padded": (False, False, False), "packed": (True, False, False),
                    "now": (True, True, True)}


def _old_targets(encoder, obs, chunk=64):
    """The target encoding before: one no_grad pass over all B*H observations, train mode."""
    with torch.no_grad():
        return encoder(obs).detach()


def _batches(args, cfg, count):
    if not args.data:
        return [example_batch(cfg.data, cfg.train.batch_size, seed=i) for i in range(count)]
    from torch.utils.data import DataLoader

    from momworld.data.collate import collate
    from momworld.data.dataset import MomWorldDataset

    dataset = MomWorldDataset(args.data, cfg.data, "train")
    loader = DataLoader(dataset, batch_size=cfg.train.batch_size, shuffle=True, collate_fn=collate,
                        generator=torch.Generator().manual_seed(0))
    out = []
    for batch in loader:
        batch.targets.candidate_scores = None  # the vocabulary here is not the cache's
        out.append(batch)
        if len(out) == count:
            break
    return out


def _step(model, optim, batch, encode, autocast):
    planner_module.encode_targets = encode
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if autocast else nullcontext()
    start = time.process_time()
    with ctx:
        out = model(batch)
        total, _ = model.loss(batch, out)
    optim.zero_grad(set_to_none=True)
    total.backward()
    optim.step()
    return (time.process_time() - start) * 1e3, float(total.detach())


def main() -> None:
    from momworld.model.planner import MomWorld
    from momworld.model.target_encoding import encode_targets

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="")
    parser.add_argument("--preset", default="sumo-6s")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--curve", type=int, default=0)
    parser.add_argument("--trainer", action="store_true")
    parser.add_argument("--vocab", default="", help="with --trainer: the world's vocabulary "
                        "(.npy; its size must be model.scorer.num_candidates)")
    parser.add_argument("--set", action="append", default=[], help="config override")
    parser.add_argument("--variants", default="packed,now", help="with --trainer: "
                        f"comma-separated, of {', '.join(TRAINER_VARIANTS)}; the first is the "
                        "baseline")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = preset_config(args.preset, [f"train.batch_size={args.batch_size}", *args.set])
    n, d = cfg.model.scorer.num_candidates, cfg.data
    if args.curve:
        return _curve(args, cfg, _batches(args, cfg, 10 ** 6))
    if args.trainer:
        return _trainer(args, cfg)
    batches = _batches(args, cfg, args.steps)
    variants = {"today_fp32": (_old_targets, False), "targets_fp32": (encode_targets, False)}
    if cpu_has_fast_bf16():
        variants["targets_bf16_mixed"] = (encode_targets, True)
    models = {}
    for name in variants:  # same initial weights for every variant
        torch.manual_seed(0)
        model = MomWorld(cfg, arc_vocabulary(n, d.num_waypoints, d.waypoint_interval)).train()
        models[name] = (model, torch.optim.Adam(model.parameters(), lr=cfg.train.lr))
    times = {k: [] for k in variants}
    first_loss = {}
    for i, batch in enumerate(batches):
        for name, (encode, autocast) in variants.items():
            torch.manual_seed(100 + i)  # the same vocabulary dropout and flow noise
            ms, loss = _step(*models[name], batch, encode, autocast)
            times[name].append(ms)
            first_loss.setdefault(name, loss)
    planner_module.encode_targets = encode_targets
    med = {k: float(torch.tensor(v[1:] or v).median()) for k, v in times.items()}
    b = batches[0].batch_size
    print(json.dumps({
        "preset": args.preset, "batch_size": b, "threads": torch.get_num_threads(),
        "cpu": cpu_capability(), "clock": "process CPU time",
        "data": "world" if args.data else "random example batches",
        "step_ms": {k: round(v, 1) for k, v in med.items()},
        "samples_per_s": {k: round(b / v * 1e3, 2) for k, v in med.items()},
        "speedup_vs_today": {k: round(med["today_fp32"] / v, 2) for k, v in med.items()},
        "first_step_loss": {k: round(v, 5) for k, v in first_loss.items()},
    }))


def _curve(args, cfg, batches) -> None:
    from momworld.model.planner import MomWorld
    from momworld.model.target_encoding import encode_targets

    n, d = cfg.model.scorer.num_candidates, cfg.data
    runs = {"fp32": (0, False), "fp32_seed1": (1, False)}  # name: (seed, bf16 autocast)
    if cpu_has_fast_bf16():
        runs["bf16_mixed"] = (0, True)
    losses = {k: [] for k in runs}
    models = {}
    for name, (seed, _) in runs.items():
        torch.manual_seed(seed)
        model = MomWorld(cfg, arc_vocabulary(n, d.num_waypoints, d.waypoint_interval)).train()
        models[name] = (model, torch.optim.Adam(model.parameters(), lr=cfg.train.lr))
    for step in range(args.curve):
        batch = batches[step % len(batches)]
        for name, (seed, autocast) in runs.items():
            torch.manual_seed(1000 * (seed + 1) + step)
            losses[name].append(_step(*models[name], batch, encode_targets, autocast)[1])
    tenth = max(1, args.curve // 10)
    means = {k: [round(sum(v[i:i + tenth]) / len(v[i:i + tenth]), 3)
                 for i in range(0, len(v), tenth)] for k, v in losses.items()}
    gap = {k: round(max(abs(a - b) for a, b in zip(v, means["fp32"])), 3)
           for k, v in means.items() if k != "fp32"}
    print(json.dumps({"preset": args.preset, "steps": args.curve, "batch_size": args.batch_size,
                      "cpu": cpu_capability(), "mean_loss_per_tenth": means,
                      "max_tenth_gap_vs_fp32": gap}))



def _samples(args, cfg, count):
    """`count` memoized training samples of the world (as a run's sample cache holds them)."""
    import numpy as np

    from momworld.training.datamodule import MomWorldDataModule

    vocab = np.load(args.vocab) if args.vocab else None
    if vocab is None:
        d = cfg.data
        vocab = arc_vocabulary(cfg.model.scorer.num_candidates, d.num_waypoints,
                               d.waypoint_interval).numpy()
    dm = MomWorldDataModule(args.data, cfg, vocab)
    dm.setup()
    order = np.random.default_rng(0).permutation(len(dm.train_set))[:count]
    return [dm.train_set[int(i)] for i in order], torch.from_numpy(vocab), dm.has_targets


def _trainer(args, cfg) -> None:
    import importlib

    import torch.utils.deterministic as det

    from momworld.model.molwm import MoLWM
    from momworld.model.planner import MomWorld

    collate_module = importlib.import_module("momworld.data.collate")  # (the package exports
    # a function of that name)

    if not args.data:
        raise SystemExit("--trainer needs --data (a generated world: the step collates its "
                         "samples)")
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in TRAINER_VARIANTS]
    if unknown or len(set(names)) != len(names) or len(names) < 2:
        raise SystemExit(f"--variants {args.variants!r}: name two or more distinct variants "
                         f"of {', '.join(TRAINER_VARIANTS)}")
    b = cfg.train.batch_size
    samples, vocab, has_targets = _samples(args, cfg, b * args.steps)
    groups = [samples[i:i + b] for i in range(0, len(samples) - b + 1, b)]
    encode = planner_module.encode_targets
    models = {}
    for name in names:  # same initial weights
        torch.manual_seed(0)
        model = MomWorld(cfg, vocab).train()
        model.encoder.skips_padding = TRAINER_VARIANTS[name][0]
        models[name] = (model, torch.optim.Adam(model.optimizer_groups(cfg.train.lr)))
    part_names = ("collate", "forward", "targets", "loss_rest", "backward", "optimiser")
    parts = {k: dict.fromkeys(part_names, 0.0) for k in names}
    times = {k: [] for k in names}
    first = {}
    fill_before = det.fill_uninitialized_memory
    factored_before = MoLWM.factored_query_head
    torch.use_deterministic_algorithms(True)  # as the CPU Trainer runs (deterministic=True)
    det.fill_uninitialized_memory = False  # as `momworld.training.run` sets it
    try:
        for i, group in enumerate(groups):
            shift = i % len(names)  # the order rotates step by step
            for name in names[shift:] + names[:shift]:
                model, optim = models[name]
                MoLWM.factored_query_head = TRAINER_VARIANTS[name][1]
                targets = functools.partial(encode, reuse_repeats=TRAINER_VARIANTS[name][2])
                result = _timed_step(model, optim, collate_module.collate, group, targets, i,
                                     parts[name], times[name])
                if result is not None:
                    first[name] = result
    finally:
        torch.use_deterministic_algorithms(False)
        det.fill_uninitialized_memory = fill_before
        MoLWM.factored_query_head = factored_before
        planner_module.encode_targets = encode
    base = names[0]
    la, ga = first[base]
    steps = {k: v[1:] or v for k, v in times.items()}
    total_ms = {k: sum(v) for k, v in steps.items()}
    med = {k: float(torch.tensor(v).median()) for k, v in steps.items()}

    def grad_rel(gb):
        return max(float((x - y).abs().max() / x.abs().max().clamp(min=1e-30))
                   for x, y in zip(ga, gb))

    print(json.dumps({
        "preset": args.preset, "batch_size": b, "threads": torch.get_num_threads(),
        "steps": len(groups), "cpu": cpu_capability(), "clock": "process CPU time",
        "subscore_targets": has_targets, "deterministic": True, "baseline": base,
        "step_ms_median": {k: round(v, 1) for k, v in med.items()},
        "samples_per_s": {k: round(b * len(steps[k]) / total_ms[k] * 1e3, 2) for k in steps},
        "speedup_vs_baseline": {k: round(total_ms[base] / total_ms[k], 3) for k in names[1:]},
        "per_step_ratio": {k: [round(x / y, 3) for x, y in zip(steps[base], steps[k])]
                           for k in names[1:]},
        "first_batch_loss": {k: float(v[0]) for k, v in first.items()},
        "first_batch_loss_rel_diff": {k: float((la - first[k][0]).abs() / la.abs())
                                      for k in names[1:]},
        "first_batch_grads_same_set": {k: len(ga) == len(first[k][1]) for k in names[1:]},
        "first_batch_grads_max_rel_diff": {k: grad_rel(first[k][1]) for k in names[1:]},
        "parts_ms_per_step": {k: {p: round(t / max(1, len(steps[k])) * 1e3, 1)
                                  for p, t in v.items()} for k, v in parts.items()},
    }))


def _timed_step(model, optim, collate, group, encode, i, parts, times):
    """One training step on `group` (step i), its CPU time per part added to `parts` (from
    the second step on) and its total appended to `times`; returns (loss, gradients) on the
    first step, else None."""
    clock = [time.process_time()]
    start = clock[0]

    def tick(part):
        now = time.process_time()
        if i > 0:  # the first step warms up
            parts[part] += now - clock[0]
        clock[0] = now

    def timed_targets(*a, **kw):
        tick("loss_rest")
        q = encode(*a, **kw)
        tick("targets")
        return q

    torch.manual_seed(100 + i)  # the same vocabulary dropout and flow noise
    batch = collate(group)
    tick("collate")
    out = model(batch)
    tick("forward")
    before = planner_module.encode_targets
    planner_module.encode_targets = timed_targets
    try:
        total, _ = model.loss(batch, out)
    finally:
        planner_module.encode_targets = before
    tick("loss_rest")
    optim.zero_grad(set_to_none=True)
    total.backward()
    tick("backward")
    result = None
    if i == 0:
        result = (total.detach().clone(),
                  [p.grad.clone() for p in model.parameters() if p.grad is not None])
    optim.step()
    tick("optimiser")
    times.append((clock[0] - start) * 1e3)
    return result


if __name__ == "__main__":
    main()
