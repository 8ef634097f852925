"""Throughput of `momworld convert nuscenes`: scenes per minute on exported fixtures.

    python benchmarks/bench_convert.py [--scenes 16] [--seconds 20] [--workers 2] [--data DIR]

A SUMO world (`--scenes` scenes of `--seconds` s, or the data folder `--data`) is exported in
the nuScenes v1.0-trainval layout, then converted back with `--workers` processes. The time
counts everything the converter does: loading the tables and maps with nuscenes-devkit, the
checks, every scene (tracks, box velocities, map region, route) and writing. A real nuScenes
scene is 20 s (40 keyframes) on a map of thousands of lanes, so real scenes convert slower than
these small-map fixtures: the map region query is the part that grows with the map.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from momworld.data.nuscenes import ConvertConfig, convert, export_nuscenes
from momworld.data.sumo.generate import GenerateConfig, generate


def run(scenes: int = 16, seconds: float = 20.0, workers: int = 2, data: Path | None = None,
        seed: int = 0) -> float:
    with tempfile.TemporaryDirectory(prefix="bench-convert-") as folder:
        root = Path(folder)
        if data is None:
            data = root / "world"
            generate(GenerateConfig(out=data, scenes=scenes, seconds=seconds, seed=seed,
                                    workers=workers, networks=min(scenes, 4)))
        start = time.perf_counter()
        exported = export_nuscenes(data, root / "nuscenes", version="v1.0-trainval")
        export_seconds = time.perf_counter() - start
        summary = convert(ConvertConfig(root / "nuscenes", "v1.0-trainval", root / "converted",
                                        workers=workers))
    print(exported.line() + f" ({export_seconds:.1f} s)")
    print(summary.line())
    per_thousand = summary.seconds / max(summary.frames, 1) * 1000
    print(f"scenes per minute: {summary.scenes_per_minute:,.1f}; {per_thousand:.1f} s per 1,000 "
          f"keyframes ({workers} workers, {os.cpu_count()} CPUs)")
    return summary.scenes_per_minute


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=16)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--data", type=Path, default=None,
                        help="a momworld data folder to export instead of a new SUMO world")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    run(args.scenes, args.seconds, args.workers, args.data, args.seed)


if __name__ == "__main__":
    main()
