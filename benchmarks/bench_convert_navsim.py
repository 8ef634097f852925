"""Throughput of `momworld convert navsim`: scenes (navsim tokens) per minute and
CPU seconds per 1,000 samples on exported logs.

    python benchmarks/bench_convert_navsim.py [--scenes 4] [--seconds 60] [--workers 2]
                                              [--data DIR]

A SUMO world (`--scenes` logs of `--seconds` s, or the data folder `--data`) is exported in the
OpenScene layout (2 Hz log pickles, one nuPlan-style GeoPackage per network), then converted
back with momworld's `all` filter (every 4 + 10 frame window, like navtest / navtrain's
frame interval 1) by `--workers` processes. The time counts reading the maps, every log pickle and every scene (ego and agent
frames, map crop, lights, route) and writing. Real nuPlan city maps hold ~10^5 centreline
points and real frames ~50 boxes, so real scenes convert slower than these fixtures: the map
is read once per worker and city, the crop is a KD-tree query.
"""

from __future__ import annotations

from pathlib import Path

from convert_common import arguments, run as run_bench

from momworld.data.navsim import ConvertConfig, convert, export_navsim


def run(scenes: int = 4, seconds: float = 60.0, workers: int = 2, data: Path | None = None,
        seed: int = 0) -> dict:
    return run_bench(export_navsim,
                     lambda root, out: convert(ConvertConfig(root / "navsim_logs" / "trainval",
                                                             root / "maps", out,
                                                             workers=workers)),
                     lambda summary: summary.scenes, "samples (navsim tokens)", scenes,
                     seconds, workers, data, seed)


def main() -> None:
    args = arguments(__doc__, scenes=4, seconds=60.0)
    run(args.scenes, args.seconds, args.workers, args.data, args.seed)


if __name__ == "__main__":
    main()
