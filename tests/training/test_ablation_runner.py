"""`momworld eval --ablations` on a tiny budget: rows train with several seeds, evaluate and
print in the layout of the paper's tables with an interval computed from the seeds; a second
call reuses the finished runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from momworld.config import ablation_rows
from momworld.training.ablations import COMPONENTS, METRICS, interval, run_ablations
from train_helpers import make_data_folder, write_vocab


def test_interval_is_the_student_t_interval_of_the_values():
    got = interval([1.0, 2.0, 4.0])
    half = stats.t.ppf(0.975, 2) * np.std([1.0, 2.0, 4.0], ddof=1) / np.sqrt(3)
    assert got["n"] == 3 and got["mean"] == pytest.approx(7 / 3)
    assert got["half_width"] == pytest.approx(half)
    assert interval([5.0])["half_width"] is None and interval([None])["mean"] is None


def test_ablation_rows_train_with_seeds_and_print_intervals(tmp_path):
    data = make_data_folder(tmp_path / "data")
    vocab = write_vocab(data / "vocab.npy")
    names = ("base", "no reset gate (g=0)")
    kwargs = dict(preset="tiny", vocab=vocab, max_steps=2, tables=("component", "molwm"),
                  names=names, overrides=("train.num_workers=0",), seeds=2)
    md = run_ablations(data, tmp_path / "abl", **kwargs)
    assert "### Ablation: component" in md and "### Ablation: molwm" in md
    assert all(c in md for c in COMPONENTS) and "no reset gate (g=0)" in md
    for table, ticks in (("component", len(COMPONENTS)), ("molwm", 1)):
        part = md.split(f"### Ablation: {table}")[1].split("###")[0]
        lines = [ln for ln in part.splitlines() if ln.startswith("| ")]
        assert len(lines) == 2  # header and one row
        assert all(len(ln.split("|")) == ticks + len(METRICS) + 2 for ln in lines)
    summary = json.loads((tmp_path / "abl" / "ablations.json").read_text())
    for name in names:
        per_seed = summary["rows"][name]["per_seed"]
        assert len(per_seed) == 2
        l2 = [s["l2_3"] for s in per_seed]
        assert l2[0] != l2[1]  # the seeds trained different models
        want = interval(l2)
        assert summary["rows"][name]["stats"]["l2_3"] == pytest.approx(want)
        assert f"{want['mean']:.3f} ± {want['half_width']:.3f}" in md
    assert set(summary["rows"]["base"]["stats"]) == {k for k, _ in METRICS}
    runs = sorted((tmp_path / "abl" / "runs").glob("*/seed-*/metrics.json"))
    assert len(runs) == 4
    stamps = [p.stat().st_mtime_ns for p in runs]
    again = run_ablations(data, tmp_path / "abl", **kwargs)  # resumed: nothing retrained
    assert [p.stat().st_mtime_ns for p in runs] == stamps
    assert again.split("\n4 runs")[0] == md.split("\n4 runs")[0]
    with pytest.raises(ValueError, match="another ablation"):
        run_ablations(data, tmp_path / "abl", **{**kwargs, "max_steps": 3})
    assert {r.name for r in ablation_rows()} >= set(names)
