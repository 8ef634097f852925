"""The single-scene planning call of closed-loop driving (`momworld drive --planner momworld`:
`StreamingPlanner.step` at batch 1 under inference mode, as `sim.planners.ModelDrivePlanner`
calls it at 2 Hz), before and after its per-call overhead was cut, with ratios measured in
the same run. One JSON line.

    python benchmarks/bench_planner_call.py --preset sumo-6s --candidates 256 --threads 1

before = the call recomputing its scene-independent constants every time (the horizon
embedding r_time, twice a call; the flow's time features and time MLP at each Euler step) and
checking the observation twice (once as the current frame, once as its own history); now =
those constants cached for inference (`momworld.model.cache.InferenceCache`) and one check.
Calls of both variants alternate on the same frames (a seeded model of the preset; its
weights do not change the work); the plans of both are compared bit for bit. Times are the
process's CPU time (on a shared machine wall time mostly measures the other processes), with
the CPU time of each part of the call (input preparation and checks, encoder, MoLWM + FWM,
candidate scoring, MoFlow + HARF).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import torch

from momworld.config import preset_config
from momworld.model import streaming as streaming_module
from momworld.model.cache import InferenceCache
from momworld.model.example_inputs import arc_vocabulary, example_batch
from momworld.model.planner import MomWorld
from momworld.model.precision import cpu_capability
from momworld.model.streaming import StreamingPlanner

PARTS = {"_prepare": "prepare", "encode": "encoder", "imagine": "world", "score": "scoring",
         "refine": "flow"}


def _frames(cfg, count: int, seed: int):
    """`count` single-scene observations (numpy, as the loop hands them over)."""
    from momworld.data.features import ObservationArrays

    obs = example_batch(cfg.data, count, seed=seed).inputs.current
    return [ObservationArrays(**{f.name: getattr(obs, f.name)[i].numpy()
                                 for f in dataclasses.fields(obs)}) for i in range(count)]


def _double_check(check):
    """check_inputs as the call ran it before: the current frame and its copy as history."""
    def run(inputs, config):
        history = dataclasses.replace(inputs.current)  # another object: checked again
        return check(dataclasses.replace(inputs, history=history), config)
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="sumo-6s")
    parser.add_argument("--candidates", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--calls", type=int, default=60, help="calls per variant")
    parser.add_argument("--set", action="append", default=[], help="config override")
    args = parser.parse_args()
    if args.calls < 2:
        raise SystemExit("--calls: need at least 2 (the first call of each variant warms up)")
    torch.set_num_threads(args.threads)
    cfg = preset_config(args.preset, [f"model.scorer.num_candidates={args.candidates}",
                                      *args.set])
    d = cfg.data
    torch.manual_seed(0)
    model = MomWorld(cfg, arc_vocabulary(args.candidates, d.num_waypoints,
                                         d.waypoint_interval)).eval()
    frames = _frames(cfg, 8, seed=0)
    planners = {"before": StreamingPlanner(model), "now": StreamingPlanner(model)}
    parts = {k: dict.fromkeys(PARTS.values(), 0.0) for k in planners}
    current = ["now"]

    def timed(obj, name):
        inner = getattr(obj, name)

        def run(*a, **kw):
            start = time.process_time()
            out = inner(*a, **kw)
            parts[current[0]][PARTS[name]] += time.process_time() - start
            return out
        setattr(obj, name, run)

    for name in ("encode", "imagine", "score", "refine"):
        timed(model, name)
    for planner in planners.values():
        timed(planner, "_prepare")
    check = streaming_module.check_inputs
    times = {k: [] for k in planners}
    plans = {k: [] for k in planners}
    with torch.inference_mode():
        for i in range(args.calls):
            names = list(planners) if i % 2 == 0 else list(planners)[::-1]
            for name in names:
                current[0] = name
                before = name == "before"
                InferenceCache.enabled = not before
                streaming_module.check_inputs = _double_check(check) if before else check
                if i == 1:  # the first call warms up
                    parts[name] = dict.fromkeys(PARTS.values(), 0.0)
                start = time.process_time()
                plan = planners[name].step(frames[i % len(frames)], time=0.5 * i)
                times[name].append(time.process_time() - start)
                plans[name].append(plan.clone())
    InferenceCache.enabled = True
    streaming_module.check_inputs = check
    calls = {k: v[1:] for k, v in times.items()}
    ms = {k: sum(v) / len(v) * 1e3 for k, v in calls.items()}
    print(json.dumps({
        "preset": args.preset, "candidates": args.candidates, "batch_size": 1,
        "threads": torch.get_num_threads(), "calls": len(calls["now"]),
        "cpu": cpu_capability(), "clock": "process CPU time",
        "ms_per_call": {k: round(v, 2) for k, v in ms.items()},
        "speedup_now_vs_before": round(ms["before"] / ms["now"], 3),
        "parts_ms_per_call": {k: {p: round(t / len(calls[k]) * 1e3, 2) for p, t in v.items()}
                              for k, v in parts.items()},
        "plans_bitwise": all(torch.equal(a, b) for a, b in zip(plans["before"], plans["now"])),
    }))


if __name__ == "__main__":
    main()
