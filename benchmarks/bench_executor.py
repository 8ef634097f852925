"""The executors side by side: throughput of every parallel stage on the local pool and on a
local Ray instance, in the same run, on the same tiny world.

    python benchmarks/bench_executor.py [--scenes 4] [--seconds 12] [--workers 2]
                                        [--vocab 64] [--routes 2] [--noop 200]

Stages (each once per executor, the same arguments; Ray runs second, on an instance started
before the first stage, so its start-up is not counted): `generate` (SUMO scenes), `targets`
(the PDM sub-scores of a `--vocab`-entry vocabulary in every training sample), `eval` (PDM
scoring of constant velocity and PDM-Closed plans, and PDM-Closed planning itself, on every
sample), `drive` (`--routes` tiny-grid routes, constant-velocity planner). The outputs of the
two executors are checked to be equal. Per stage: wall seconds on each, the local pool's
cost per 1,000 samples (per 1,000 simulated route-seconds for drive), Ray / local wall time,
and Ray's overhead per task = (Ray - local wall) / tasks, also as a ratio of the mean local
task time. `--noop` empty tasks measure the bare per-task cost of each executor. One JSON
line per stage; on a machine shared with other jobs, the ratios are the figures to read.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _timed(fn):
    wall, cpu = time.perf_counter(), _cpu()
    out = fn()
    return out, time.perf_counter() - wall, _cpu() - cpu


def _noop(k: int) -> int:
    return k


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _line(stage: str, unit: str, units: float, tasks: int, local: float, ray: float,
          local_cpu: float, same: bool) -> dict:
    per_task = (ray - local) / max(tasks, 1)
    return {"stage": stage, "tasks": tasks, "unit": unit, "units": units,
            "local_s": round(local, 2), "ray_s": round(ray, 2),
            "local_s_per_1000": round(1000 * local / max(units, 1e-9), 1),
            "ray_s_per_1000": round(1000 * ray / max(units, 1e-9), 1),
            "driver_cpu_s_local": round(local_cpu, 2),
            "ray_over_local": round(ray / max(local, 1e-9), 3),
            "ray_overhead_ms_per_task": round(1000 * per_task, 1),
            "overhead_over_task_time": round(per_task / max(local / max(tasks, 1), 1e-9), 3),
            "outputs_equal": same}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=12.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--vocab", type=int, default=64)
    parser.add_argument("--routes", type=int, default=2)
    parser.add_argument("--noop", type=int, default=200)
    args = parser.parse_args()
    here = str(Path(__file__).resolve().parents[1] / "tests" / "sim")  # the tiny grid world
    sys.path.insert(0, here)

    import ray

    from momworld.data.dataset import MomWorldDataset
    from momworld.data.presets import data_config
    from momworld.data.sumo.generate import GenerateConfig, generate
    from momworld.data.target_build import build_target_cache
    from momworld.data.vocab import ego_futures, fit_vocabulary
    from momworld.executor import ExecutorSpec, Setup, run_tasks
    from momworld.sim.planners import PlannerSpec
    from momworld.sim.runner import DriveRequest, run_drives
    from momworld.training.baselines import ConstantVelocityPlanner, PDMClosedPlanner
    from momworld.training.evaluate import _chunks, evaluate_planners

    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")]))
    tick = time.perf_counter()
    for attempt in range(4):  # a busy machine can miss Ray's 30 s start-up wait
        try:
            ray.init(num_cpus=args.workers, include_dashboard=False, logging_level="WARNING")
            break
        except Exception:  # noqa: BLE001  (Ray raises a bare Exception on that timeout)
            ray.shutdown()
            if attempt == 3:
                raise
    print(json.dumps({"ray_start_s": round(time.perf_counter() - tick, 2),
                      "cpus": os.cpu_count(), "workers": args.workers,
                      "load_avg_1min": round(os.getloadavg()[0], 1)}), flush=True)
    kinds = {"local": ExecutorSpec("local"), "ray": ExecutorSpec("ray")}
    root = Path(tempfile.mkdtemp(prefix="bench-executor-"))

    times = {}
    for kind, spec in kinds.items():  # bare per-task cost
        def noop(spec=spec):
            with run_tasks(_noop, [(k,) for k in range(args.noop)], args.workers, spec,
                           Setup(context="spawn")) as results:
                return sorted(r for _, r in results)
        _, times[kind], _ = _timed(noop)
    print(json.dumps({"stage": "noop", "tasks": args.noop,
                      "local_ms_per_task": round(1000 * times["local"] / args.noop, 2),
                      "ray_ms_per_task": round(1000 * times["ray"] / args.noop, 2)}), flush=True)

    # generate
    cfg = dict(scenes=args.scenes, seconds=args.seconds, networks=4, kinds=("grid",),
               workers=args.workers, warmup=5.0, seed=7)
    runs = {}
    for kind, spec in kinds.items():
        _, wall, cpu = _timed(lambda: generate(GenerateConfig(out=root / f"gen-{kind}",
                                                              executor=spec, **cfg)))
        runs[kind] = (wall, cpu)
    data = data_config("6s-2hz")
    samples = len(MomWorldDataset(root / "gen-local", data, "all"))
    same = _tree(root / "gen-local") == _tree(root / "gen-ray")
    print(json.dumps(_line("generate", "samples", samples, args.scenes, runs["local"][0],
                           runs["ray"][0], runs["local"][1], same)), flush=True)

    # targets
    train = MomWorldDataset(root / "gen-local", data, "train")
    vocab = fit_vocabulary(ego_futures(train), args.vocab, seed=0).astype(np.float32)
    runs, folders = {}, {}
    for kind, spec in kinds.items():
        dataset = MomWorldDataset(root / f"gen-{kind}", data, "train")
        report, wall, cpu = _timed(lambda: build_target_cache(
            dataset, vocab, workers=args.workers, shard_size=8, executor=spec))
        runs[kind], folders[kind] = (wall, cpu, report.shards_done), report.folder
    same = _tree(folders["local"]) == _tree(folders["ray"])
    print(json.dumps(_line("targets", "samples", len(train), runs["local"][2],
                           runs["local"][0], runs["ray"][0], runs["local"][1], same)),
          flush=True)

    # eval: PDM-Closed planning and PDM scoring of two planners on every sample
    dataset = MomWorldDataset(root / "gen-local", data, "all")
    runs, plans = {}, {}
    for kind, spec in kinds.items():
        planners = [ConstantVelocityPlanner(data), PDMClosedPlanner(dataset, data)]
        result, wall, cpu = _timed(lambda: evaluate_planners(
            planners, dataset, batch_size=16, workers=args.workers, executor=spec))
        runs[kind] = (wall, cpu)
        plans[kind] = [(m.plans.tobytes(), {k: v.tobytes() for k, v in m.pdm_v2.items()})
                       for m in result.methods]
    chunks = 2 * len(_chunks(list(range(len(dataset))), args.workers))  # planning + scoring
    print(json.dumps(_line("eval", "samples", len(dataset), chunks, runs["local"][0],
                           runs["ray"][0], runs["local"][1], plans["local"] == plans["ray"])),
          flush=True)

    # drive
    from sumo_world import tiny_network, tiny_routes

    net = tiny_network(root / "net")
    pairs = tuple((r, net) for r in tiny_routes(net, args.routes, time_limit=20.0))
    runs, scores = {}, {}
    for kind, spec in kinds.items():
        request = DriveRequest("bench", pairs, PlannerSpec("constant-velocity"), "reactive", 0,
                               args.workers, root / f"drive-{kind}", clips=0, executor=spec)
        result, wall, cpu = _timed(lambda: run_drives(request))
        runs[kind], scores[kind] = (wall, cpu), [r["score"] for r in result.results]
        sim_seconds = sum(r["sim_seconds"] for r in result.results)
    print(json.dumps(_line("drive", "simulated route-seconds", sim_seconds, len(pairs),
                           runs["local"][0], runs["ray"][0], runs["local"][1],
                           scores["local"] == scores["ray"])), flush=True)
    ray.shutdown()


if __name__ == "__main__":
    main()
