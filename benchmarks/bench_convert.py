"""Throughput of `momworld convert nuscenes`: scenes per minute and CPU seconds per
1,000 samples (keyframes) on exported fixtures.

    python benchmarks/bench_convert.py [--scenes 16] [--seconds 20] [--workers 2] [--data DIR]

A SUMO world (`--scenes` scenes of `--seconds` s, or the data folder `--data`) is exported in
the nuScenes v1.0-trainval layout, then converted back with `--workers` processes. The time
counts everything the converter does: loading the tables and maps with nuscenes-devkit, the
checks, every scene (tracks, box velocities, map region, route) and writing. A real nuScenes
scene is 20 s (40 keyframes) on a map of thousands of lanes, so real scenes convert slower than
these small-map fixtures: the map region query is the part that grows with the map.
"""

from __future__ import annotations

from pathlib import Path

from convert_common import arguments, run as run_bench

from momworld.data.nuscenes import ConvertConfig, convert, export_nuscenes


def run(scenes: int = 16, seconds: float = 20.0, workers: int = 2, data: Path | None = None,
        seed: int = 0) -> dict:
    return run_bench(lambda src, out: export_nuscenes(src, out, version="v1.0-trainval"),
                     lambda root, out: convert(ConvertConfig(root, "v1.0-trainval", out,
                                                             workers=workers)),
                     lambda summary: summary.frames, "samples (keyframes)", scenes, seconds,
                     workers, data, seed)


def main() -> None:
    args = arguments(__doc__, scenes=16, seconds=20.0)
    run(args.scenes, args.seconds, args.workers, args.data, args.seed)


if __name__ == "__main__":
    main()
