"""Planner latency per component; same as `momworld bench planner`, runnable as a script.

    python benchmarks/bench_planner.py --preset navsim --candidates 16384
"""

from momworld.cli.bench import bench_app

if __name__ == "__main__":
    bench_app(["planner", *__import__("sys").argv[1:]])
