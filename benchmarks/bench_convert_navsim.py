"""Throughput of `momworld convert navsim`: scenes (navsim tokens) per minute on exported logs.

    python benchmarks/bench_convert_navsim.py [--scenes 4] [--seconds 60] [--workers 2]
                                              [--data DIR]

A SUMO world (`--scenes` logs of `--seconds` s, or the data folder `--data`) is exported in the
OpenScene layout (2 Hz log pickles, one nuPlan-style GeoPackage per network), then converted
back with navsim's `all_scenes` filter (4 + 10 frames at every frame) by `--workers`
processes. The time counts reading the maps, every log pickle and every scene (ego and agent
frames, map crop, lights, route) and writing. Real nuPlan city maps hold ~10^5 centreline
points and real frames ~50 boxes, so real scenes convert slower than these fixtures: the map
is read once per worker and city, the crop is a KD-tree query.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from momworld.data.navsim import ConvertConfig, convert, export_navsim
from momworld.data.sumo.generate import GenerateConfig, generate


def run(scenes: int = 4, seconds: float = 60.0, workers: int = 2, data: Path | None = None,
        seed: int = 0) -> float:
    with tempfile.TemporaryDirectory(prefix="bench-navsim-") as folder:
        root = Path(folder)
        if data is None:
            data = root / "world"
            generate(GenerateConfig(out=data, scenes=scenes, seconds=seconds, seed=seed,
                                    workers=workers, networks=min(scenes, 4)))
        start = time.perf_counter()
        exported = export_navsim(data, root / "openscene")
        export_seconds = time.perf_counter() - start
        summary = convert(ConvertConfig(root / "openscene" / "navsim_logs" / "trainval",
                                        root / "openscene" / "maps", root / "converted",
                                        workers=workers))
    print(exported.line() + f" ({export_seconds:.1f} s)")
    print(summary.line())
    per_thousand = summary.seconds / max(summary.scenes, 1) * 1000
    print(f"scenes per minute: {summary.scenes_per_minute:,.1f}; {per_thousand:.1f} s per 1,000 "
          f"samples ({workers} workers, {os.cpu_count()} CPUs)")
    return summary.scenes_per_minute


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--data", type=Path, default=None,
                        help="a momworld data folder to export instead of a new SUMO world")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    run(args.scenes, args.seconds, args.workers, args.data, args.seed)


if __name__ == "__main__":
    main()
