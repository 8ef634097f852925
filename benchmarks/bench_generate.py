"""Throughput of `momworld generate`: logged frames per minute on this machine.

    python benchmarks/bench_generate.py [--scenes 16] [--seconds 60] [--workers 2]

Prints the summary line and the frames-per-minute figure (target: >= 20,000 on 2 cores).
The time counts everything: networks, traffic generation, SUMO, conversion, writing.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from momworld.data.sumo.generate import GenerateConfig, generate

TARGET = 20_000


def run(scenes: int = 16, seconds: float = 60.0, workers: int = 2, seed: int = 0) -> float:
    with tempfile.TemporaryDirectory(prefix="bench-generate-") as folder:
        summary = generate(GenerateConfig(out=Path(folder), scenes=scenes, seconds=seconds,
                                          seed=seed, workers=workers))
    print(summary.line())
    print(f"frames per minute: {summary.frames_per_minute:,.0f} (target {TARGET:,}; "
          f"{workers} workers, {os.cpu_count()} CPUs)")
    return summary.frames_per_minute


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    run(args.scenes, args.seconds, args.workers, args.seed)


if __name__ == "__main__":
    main()
