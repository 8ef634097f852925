"""PDM scorer throughput (same as `momworld bench scorer`):

    python benchmarks/bench_scorer.py [N]
    python benchmarks/bench_scorer.py [N] --against OTHER/src [--repeats R] [--convention C]

Alone: one JSON line, the `momworld bench scorer` figures (the candidates alone, wall and process
CPU seconds per scene; the whole scene now and by the previous path in the same run with their
CPU ratio `scene_speedup_cpu` and whether their results are identical; the shapely reference).

--against: the scorer of this checkout and that of another source tree (its `src` folder, e.g.
of `git worktree add /tmp/old COMMIT`) in two worker processes on the same scene and candidates,
called alternately R times (the order swapped every round, 1 thread each): one JSON line with
each side's CPU seconds per call (median), the median of the per-round ratios and whether the
two give identical results (every array of `score_plans`, hashed).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parents[1] / "src"


def _worker(n: int, convention: str) -> None:
    """Score the benchmark scene on a line from stdin; answer CPU seconds and a digest."""
    from threadpoolctl import threadpool_limits

    from momworld.data.synthetic import straight_road_scene
    from momworld.metrics.pdm.benchmark import random_candidates
    from momworld.metrics.pdm.closed import closed_reference
    from momworld.metrics.pdm.scene import build_pdm_scene
    from momworld.metrics.pdm.scorer import score_plans

    threadpool_limits(1)
    scene = straight_road_scene(num_steps=120, num_agents=30, num_lanes=3, seed=0)
    pdm = build_pdm_scene(scene, 30)
    closed_reference(pdm, convention)
    plans = random_candidates(n, seed=0)
    score_plans(pdm, plans, 0.1, convention=convention)  # imports and caches
    print("ready", flush=True)
    for _ in sys.stdin:
        cpu = time.process_time()
        result = score_plans(pdm, plans, 0.1, convention=convention)
        cpu = time.process_time() - cpu
        digest = hashlib.sha256()
        for name in result.__dataclass_fields__:
            value = getattr(result, name)
            for part in (value.values() if isinstance(value, dict) else (value,)):
                digest.update(np.ascontiguousarray(part).tobytes())
        print(json.dumps({"cpu": cpu, "digest": digest.hexdigest()}), flush=True)


def _start(src: Path, n: int, convention: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, __file__, str(n), "--worker", "--convention",
                             convention], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, env=env)
    if proc.stdout.readline().strip() != "ready":
        proc.kill()
        raise SystemExit(f"bench_scorer: the scorer under {src} did not start")
    return proc


def against(n: int, other: Path, repeats: int, convention: str) -> dict:
    """This checkout's scorer and `other`'s, alternated `repeats` times."""
    workers = {"this": _start(HERE, n, convention), "other": _start(other, n, convention)}
    runs = {k: [] for k in workers}
    try:
        for r in range(repeats):
            for side in (("this", "other") if r % 2 == 0 else ("other", "this")):
                workers[side].stdin.write("go\n")
                workers[side].stdin.flush()
                runs[side].append(json.loads(workers[side].stdout.readline()))
    finally:
        for proc in workers.values():
            proc.stdin.close()
            proc.wait()
    cpu = {k: np.array([x["cpu"] for x in v]) for k, v in runs.items()}
    return {
        "candidates": n, "convention": convention, "repeats": repeats, "against": str(other),
        "cpu_seconds_per_scene": {k: round(float(np.median(v)), 4) for k, v in cpu.items()},
        "speedup_cpu": round(float(np.median(cpu["other"] / cpu["this"])), 3),
        "results_identical": len({x["digest"] for v in runs.values() for x in v}) == 1,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("candidates", nargs="?", type=int, default=16384)
    ap.add_argument("--against", type=Path, help="the src folder of another checkout")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--convention", default="navsim", choices=("navsim", "momworld"))
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.candidates < 1 or args.repeats < 1:
        raise SystemExit("bench_scorer: candidates and --repeats must be positive")
    if args.worker:
        return _worker(args.candidates, args.convention)
    if args.against is not None:
        if not (args.against / "momworld" / "__init__.py").is_file():
            raise SystemExit(f"bench_scorer: --against {args.against}: no momworld package "
                             "there (give the src folder of a checkout)")
        print(json.dumps(against(args.candidates, args.against.resolve(), args.repeats,
                                 args.convention)))
        return
    from threadpoolctl import threadpool_limits

    from momworld.metrics.pdm.benchmark import run_scorer_benchmark

    with threadpool_limits(1):
        print(json.dumps(run_scorer_benchmark(args.candidates, convention=args.convention)))


if __name__ == "__main__":
    main()
