"""PDM scorer throughput (same as `momworld bench scorer`): python benchmarks/bench_scorer.py N"""

import json
import sys

from threadpoolctl import threadpool_limits

from momworld.metrics.pdm.benchmark import run_scorer_benchmark

if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 16384
    with threadpool_limits(1):
        print(json.dumps(run_scorer_benchmark(n)))
