"""benchmarks/bench_scorer.py --against: two source trees' scorers alternated in worker
processes; the same tree gives identical results, a folder without the package is refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "bench_scorer.py"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=300)


def test_against_the_same_tree_is_identical():
    out = _run("40", "--against", str(ROOT / "src"), "--repeats", "2")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["results_identical"] and result["repeats"] == 2
    assert all(v > 0 for v in result["cpu_seconds_per_scene"].values())
    assert result["speedup_cpu"] > 0


def test_against_a_folder_without_the_package_exits_with_one_line(tmp_path):
    out = _run("40", "--against", str(tmp_path))
    assert out.returncode != 0 and out.stdout == ""
    assert out.stderr.strip().count("\n") == 0 and "no momworld package" in out.stderr
