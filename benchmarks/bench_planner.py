"""Planner latency with ratios measured in the same run (so a loaded machine still gives
comparable figures): the candidate scoring of today's plain forward, the exact chunked fp32
path and, on CPUs with fast bf16 (AMX / AVX-512-BF16), the pure bf16 path and the bf16
shortlist rescored in fp32, each against a plain GEMM of the same FLOPs at the same
precision, with the expected quiet-machine wall time (CPU time / threads). Calls of the variants are interleaved; medians are reported. Times are the
process's CPU time (on a shared machine wall time mostly measures the other processes; with
several threads it also counts their waiting). One JSON line.

    python benchmarks/bench_planner.py --preset navsim --threads 2 --repeats 5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import torch

from momworld.config import preset_config
from momworld.model.encoder import ego_status_features
from momworld.model.example_inputs import arc_vocabulary, example_batch
from momworld.model.planner import MomWorld
from momworld.model.precision import cpu_capability, cpu_has_fast_bf16, with_precision
from momworld.model.timing import time_planner


def scoring_flops(model: MomWorld, batch: int, context: int) -> float:
    """Multiply-add FLOPs of scoring N candidates: per decoder layer the query and output
    projections, attention over C context tokens and the FFN; then the heads."""
    m = model.config.model
    n, d, f = m.scorer.num_candidates, m.dim, m.ffn
    layer = 2 * d * d + 2 * context * d + 2 * d * f
    heads = d * d + d * 8
    return 2.0 * batch * n * (m.scorer.decoder_layers * layer + heads)


def gemm_ms(flops: float, dtype: torch.dtype, repeats: int) -> float:
    """Median time of square-ish GEMMs (4096 x 1024 @ 1024 x 1024) scaled to `flops`."""
    a = torch.randn(4096, 1024).to(dtype)
    b = torch.randn(1024, 1024).to(dtype)
    unit = 2.0 * 4096 * 1024 * 1024
    times = []
    for _ in range(repeats + 1):
        start = time.process_time()
        torch.mm(a, b)
        times.append((time.process_time() - start) * 1e3)
    return float(torch.tensor(times[1:]).median()) * flops / unit


def _scorer_variants(model: MomWorld, inputs):
    """name -> a call that scores the example scene (all N candidates) one way."""
    with torch.inference_mode():
        q, prev = model.encode(inputs.current), model.encode(inputs.history)
        _, memory = model.imagine(q, prev, inputs.history_valid)
    context = torch.cat([q, memory], dim=1)
    status = ego_status_features(inputs.current, model.config.model.encoder.lane_features)
    sc = model.scorer
    index = torch.arange(model.vocab.shape[0])

    def plain():  # today's forward: every layer on all N rows at once
        return sc._decode(sc.candidate_features(model.vocab), context, status)

    def chunked(precision, rescore_top=sc.cfg.rescore_top):
        def call():
            with_precision(model, precision)
            sc.cfg = dataclasses.replace(sc.cfg, rescore_top=rescore_top)
            return sc._decode_inference(model.vocab, index, context, status)[0]
        return call

    variants = {"plain_fp32": plain, "chunked_fp32": chunked("fp32")}
    if cpu_has_fast_bf16():  # emulated bf16 runs ~100x slower than fp32: not timed
        variants |= {"chunked_bf16_pure": chunked("bf16", 0),
                     "chunked_bf16_shortlist": chunked("bf16")}
    return context.shape[1], variants


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="navsim")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = preset_config(args.preset)
    n, d = cfg.model.scorer.num_candidates, cfg.data
    torch.manual_seed(0)
    model = MomWorld(cfg, arc_vocabulary(n, d.num_waypoints, d.waypoint_interval)).eval()
    inputs = example_batch(d, 1).inputs
    context, variants = _scorer_variants(model, inputs)
    times: dict[str, list[float]] = {k: [] for k in variants}
    with torch.inference_mode():
        reference = variants["plain_fp32"]()
        exact = torch.equal(variants["chunked_fp32"](), reference)
        for _ in range(args.repeats):  # interleaved
            for name, call in variants.items():
                start = time.process_time()
                call()
                times[name].append((time.process_time() - start) * 1e3)
    med = {k: float(torch.tensor(v).median()) for k, v in times.items()}
    flops = scoring_flops(model, 1, context)
    fast_bf16 = cpu_has_fast_bf16()
    gemm = {"fp32": gemm_ms(flops, torch.float32, args.repeats)}
    if fast_bf16:
        gemm["bf16"] = gemm_ms(flops, torch.bfloat16, args.repeats)
    over_gemm = {k: round(v / gemm["bf16" if "bf16" in k else "fp32"], 2) for k, v in med.items()}
    parts = {}
    for precision in ("fp32", "bf16") if fast_bf16 else ("fp32",):
        with_precision(model, precision)
        start = time.process_time()
        t = time_planner(model, inputs, repeats=args.repeats)
        cpu = (time.process_time() - start) * 1e3 / (args.repeats + 1)  # + 1 warm-up call
        parts[precision] = {"encoder": t.encoder_ms, "molwm": t.molwm_ms,
                            "scoring": t.scoring_ms, "moflow": t.moflow_ms,
                            "total": t.total_ms, "moflow_share": t.moflow_ms / t.total_ms,
                            "cpu_ms_per_plan": cpu,
                            "quiet_wall_ms_expected": cpu / torch.get_num_threads()}
        cpu_parts = getattr(t, "cpu_ms", None)  # per-part CPU time, where timing has it
        if cpu_parts:
            parts[precision]["moflow_cpu_share"] = cpu_parts["moflow"] / sum(cpu_parts.values())
    print(json.dumps({
        "preset": args.preset, "candidates": n, "threads": torch.get_num_threads(),
        "cpu": cpu_capability(), "clock": "process CPU time",
        "scoring_gflop": round(flops / 1e9, 2),
        "scoring_ms": {k: round(v, 1) for k, v in med.items()},
        # with T threads busy all along, a quiet machine's wall time is the CPU time / T
        "scoring_quiet_wall_ms_expected": {k: round(v / torch.get_num_threads(), 1)
                                           for k, v in med.items()},
        "gemm_same_flops_ms": {k: round(v, 1) for k, v in gemm.items()},
        "scoring_over_gemm": over_gemm,
        "speedup_vs_plain_fp32": {k: round(med["plain_fp32"] / v, 2) for k, v in med.items()},
        "chunked_fp32_bitwise_equal": exact,
        "planner_ms": {p: {k: round(v, 4 if "share" in k else 1) for k, v in t.items()}
                       for p, t in parts.items()},
    }))


if __name__ == "__main__":
    main()
