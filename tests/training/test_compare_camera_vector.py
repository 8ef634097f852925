"""benchmarks/compare_camera_vector.py on a tiny synthetic world: both models over two seeds,
step-0 and trained scores per validation sample, the intervals, and the resume of kept runs."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.model.example_inputs import arc_vocabulary
from scene_factories import synthetic_scenes, write_data_folder

PATH = Path(__file__).parents[2] / "benchmarks" / "compare_camera_vector.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("compare_camera_vector", PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def _world(folder: Path) -> Path:
    write_data_folder(folder, synthetic_scenes(("net-a", "net-b"), per_network=1, num_steps=70))
    cfg = preset_config("tiny")
    np.save(folder / "vocab.npy", arc_vocabulary(cfg.model.scorer.num_candidates,
                                                 cfg.data.num_waypoints,
                                                 cfg.data.waypoint_interval, seed=1).numpy())
    return folder


def test_two_seeds_give_paired_intervals_and_kept_runs_are_reused(bench, tmp_path, monkeypatch):
    data, out = _world(tmp_path / "d"), tmp_path / "r.json"
    argv = [str(data), "--steps", "2", "--seeds", "0,1", "--block", "1", "--out", str(out)]
    results = bench.main(argv)
    assert sorted(results["runs"]) == ["camera-s0", "camera-s1", "vector-s0", "vector-s1"]
    summary = results["summary"]
    assert {"constant velocity", "vector trained", "camera step0", "camera - vector",
            "camera - constant velocity", "vector trained - step0"} <= set(summary)
    samples = results["setup"]["val_samples"]
    for row in results["runs"].values():
        assert len(row["trained"]["samples"]["L2 1s"]) == samples
        assert 0.0 <= row["trained"]["imitation_argmax_share"] <= 1.0
    assert "perception" in results["runs"]["camera-s0"]["trained"]
    for entry in summary["camera - vector"].values():
        assert len(entry["seeds"]) == 2 and entry["clusters"] >= 2
        assert entry["lo"] <= entry["mean"] <= entry["hi"]
    # the paired difference is the mean of the per-seed differences on the same samples
    l2 = {k: np.nanmean(results["runs"][k]["trained"]["samples"]["L2 2s"]) for k in results["runs"]}
    want = np.mean([l2["camera-s0"] - l2["vector-s0"], l2["camera-s1"] - l2["vector-s1"]])
    assert summary["camera - vector"]["L2 2s"]["mean"] == pytest.approx(want)
    # different seeds train different models
    assert l2["vector-s0"] != l2["vector-s1"]
    assert json.loads(out.read_text())["runs"].keys() == results["runs"].keys()

    def refuse(*args, **kwargs):
        raise AssertionError("a kept run was trained again")

    monkeypatch.setattr(bench, "run_one", refuse)
    again = bench.main(argv)
    assert again["summary"]["camera - vector"] == summary["camera - vector"]


def test_bad_seeds_are_one_line(bench, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main([str(tmp_path), "--seeds", "a,b"])
    assert exc.value.code == 2 and "--seeds" in capsys.readouterr().err
