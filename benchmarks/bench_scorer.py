"""PDM scorer throughput (same as `momworld bench scorer`): python benchmarks/bench_scorer.py N

One JSON line: the candidates alone (wall and process CPU seconds per scene), the whole scene
(PDM scene, PDM-Closed, candidates) now and by the previous path in the same run with their CPU
ratio `scene_speedup_cpu` and whether their results are identical, and the shapely reference."""

import json
import sys

from threadpoolctl import threadpool_limits

from momworld.metrics.pdm.benchmark import run_scorer_benchmark

if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 16384
    with threadpool_limits(1):
        print(json.dumps(run_scorer_benchmark(n)))
