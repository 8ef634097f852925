"""The generation throughput target (slow: run with -m slow)."""

import importlib.util
from pathlib import Path

import pytest


@pytest.mark.slow
def test_generate_meets_20k_frames_per_minute():
    path = Path(__file__).parents[2] / "benchmarks" / "bench_generate.py"
    spec = importlib.util.spec_from_file_location("bench_generate", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.run(scenes=12, seconds=60.0, workers=2) >= bench.TARGET
