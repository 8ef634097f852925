"""What the conversion benchmarks share: a SUMO world (or a given data folder) exported in a
dataset's layout, converted back, timed in wall-clock and CPU seconds (this process and its
worker processes), reported per 1,000 samples.

A "sample" is what the dataset calls one: a nuScenes keyframe (`sample` record), a NAVSIM
scene (one token). On a loaded machine the wall time depends on the other load; the CPU time
per 1,000 samples is the figure to scale by (divide by the cores a machine gives the run).
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from momworld.data.sumo.generate import GenerateConfig, generate


def cpu_seconds() -> float:
    """User + system CPU of this process and its finished children."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def run(export: Callable[[Path, Path], object], convert: Callable[[Path, Path], object],
        samples: Callable[[object], int], unit: str, scenes: int, seconds: float, workers: int,
        data: Path | None = None, seed: int = 0) -> dict:
    """Export `data` (or a new SUMO world) with `export(data, root)`, convert it back with
    `convert(root, out)` and print the figures; `samples(summary)` counts the samples."""
    with tempfile.TemporaryDirectory(prefix="bench-convert-") as folder:
        root = Path(folder)
        if data is None:
            data = root / "world"
            generate(GenerateConfig(out=data, scenes=scenes, seconds=seconds, seed=seed,
                                    workers=workers, networks=min(scenes, 4)))
        start = time.perf_counter()
        exported = export(data, root / "exported")
        export_seconds = time.perf_counter() - start
        cpu, start = cpu_seconds(), time.perf_counter()
        summary = convert(root / "exported", root / "converted")
        wall, cpu = time.perf_counter() - start, cpu_seconds() - cpu
    count = max(samples(summary), 1)
    print(exported.line() + f" ({export_seconds:.1f} s)")
    print(summary.line())
    result = {"samples": count, "wall_s": wall, "cpu_s": cpu,
              "wall_per_1000": 1000 * wall / count, "cpu_per_1000": 1000 * cpu / count,
              "scenes_per_minute": summary.scenes_per_minute}
    print(f"scenes per minute: {summary.scenes_per_minute:,.1f}; per 1,000 {unit}: "
          f"{result['wall_per_1000']:.1f} s wall, {result['cpu_per_1000']:.1f} s CPU "
          f"({workers} workers, {os.cpu_count()} CPUs)")
    return result


def arguments(doc: str, scenes: int, seconds: float) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=scenes)
    parser.add_argument("--seconds", type=float, default=seconds)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--data", type=Path, default=None,
                        help="a momworld data folder to export instead of a new SUMO world")
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args()
