"""benchmarks/compare_camera_vector.py: the summary's intervals and paired differences on
hand-built per-sample results, the bootstrap clusters, a partial summary of kept runs on a
synthetic world (fast), and both models trained over two seeds end to end (slow)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from momworld.config import preset_config
from momworld.data.cameras import nuscenes_like_rig
from momworld.data.cameras.rig import write_rig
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
def _threads():
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def _world(folder: Path) -> Path:
    write_data_folder(folder, synthetic_scenes(("net-a", "net-b"), per_network=1, num_steps=70))
    write_rig(folder, nuscenes_like_rig(64, 176))  # the small views the comparison uses
    cfg = preset_config("tiny")
    np.save(folder / "vocab.npy", arc_vocabulary(cfg.model.scorer.num_candidates,
                                                 cfg.data.num_waypoints,
                                                 cfg.data.waypoint_interval, seed=1).numpy())
    return folder


def _run(step0, trained) -> dict:
    return {"step0": {"samples": {"L2 1s": list(step0)}},
            "trained": {"samples": {"L2 1s": list(trained)}}}


def test_summary_pairs_seeds_on_the_same_samples(bench):
    nan = float("nan")
    groups = np.array([0, 0, 1, 1, 2, 2])
    results = {
        "setup": {"seeds": [0, 1]},
        "constant velocity": {"L2 1s": [1.0, 1.0, 1.0, 1.0, nan, 1.0]},
        "runs": {"vector-s0": _run([9] * 6, [2, 2, 2, 2, nan, 2]),
                 "vector-s1": _run([8] * 6, [4, 4, 4, 4, nan, 4]),
                 "camera-s0": _run([9] * 6, [1, 2, 3, 4, nan, 5]),
                 "camera-s1": _run([7] * 6, [3, 3, 3, 3, nan, 3])}}
    s = bench.summarise(results, groups)
    diff = s["camera - vector"]["L2 1s"]
    assert diff["seeds"] == pytest.approx([3.0 - 2.0, 3.0 - 4.0])
    assert diff["mean"] == pytest.approx(0.0) and diff["clusters"] == 3
    assert diff["lo"] <= diff["mean"] <= diff["hi"] and diff["lo"] < diff["hi"]
    assert s["vector trained"]["L2 1s"]["mean"] == pytest.approx(3.0)
    assert s["vector trained"]["L2 1s"]["lo"] == s["vector trained"]["L2 1s"]["hi"]  # no spread
    assert s["vector trained - step0"]["L2 1s"]["mean"] == pytest.approx(3.0 - 8.5)
    assert s["camera - constant velocity"]["L2 1s"]["mean"] == pytest.approx(2.0)
    del results["runs"]["camera-s1"]  # an unpaired seed is left out of the difference
    assert bench.summarise(results, groups)["camera - vector"]["L2 1s"]["seeds"] == [1.0]
    assert "| camera - vector | 1.00 [" in bench.markdown(bench.summarise(results, groups))


def test_clusters_are_blocks_of_each_scene(bench):
    keys = [(0, 10), (0, 30), (0, 45), (1, 10), (1, 50)]
    val = type("Val", (), {"__len__": lambda self: len(keys), "sample_key":
                           lambda self, i: keys[i], "scene_dt": lambda self, s: 0.1})()
    labels = bench.clusters(val, block=4.0)  # steps 10, 30 in [0, 4) s; 45 in [4, 8) s
    assert labels[0] == labels[1] != labels[2] and len(set(labels.tolist())) == 4


def test_no_train_summarises_kept_runs_of_the_same_setup(bench, tmp_path, monkeypatch):
    data = _world(tmp_path / "d")
    monkeypatch.setattr(bench, "run_one", lambda *a, **k: pytest.fail("trained a model"))
    argv = [str(data), "--steps", "5", "--seeds", "0,1", "--block", "1"]
    kept = tmp_path / "kept.json"
    first = bench.main([*argv, "--seeds", "0", "--no-train", "--out", str(kept)])
    samples = first["setup"]["val_samples"]
    metrics = list(first["constant velocity"])
    row = {"samples": {m: [1.0] * samples for m in metrics}, "imitation_argmax_share": 1.0}
    first["runs"] = {f"{m}-s0": {"step0": row, "trained": row, "cpu_s_per_step": 0.1,
                                 "loss_first": {}, "loss_last": {}} for m in ("vector", "camera")}
    kept.write_text(json.dumps(first))
    out = bench.main([*argv, "--also", str(kept), "--no-train", "--out", str(tmp_path / "o.json")])
    assert out["summary"]["camera - vector"]["L2 1s"]["seeds"] == [0.0]  # seed 1 not there
    other = json.loads(kept.read_text()) | {"setup": {**first["setup"], "steps": 6}}
    kept.write_text(json.dumps(other))
    with pytest.raises(ValueError, match="another setup"):
        bench.main([*argv, "--also", str(kept), "--no-train"])


@pytest.mark.slow
def test_two_seeds_of_both_models_train_and_resume(bench, tmp_path, monkeypatch):
    data, out = _world(tmp_path / "d"), tmp_path / "r.json"
    argv = [str(data), "--steps", "2", "--seeds", "0,1", "--block", "1", "--out", str(out)]
    results = bench.main(argv)
    assert sorted(results["runs"]) == ["camera-s0", "camera-s1", "vector-s0", "vector-s1"]
    samples = results["setup"]["val_samples"]
    for row in results["runs"].values():
        assert len(row["trained"]["samples"]["L2 1s"]) == samples
        assert 0.0 <= row["trained"]["imitation_argmax_share"] <= 1.0
    assert "perception" in results["runs"]["camera-s0"]["trained"]
    l2 = {k: np.nanmean(v["trained"]["samples"]["L2 2s"]) for k, v in results["runs"].items()}
    want = np.mean([l2["camera-s0"] - l2["vector-s0"], l2["camera-s1"] - l2["vector-s1"]])
    assert results["summary"]["camera - vector"]["L2 2s"]["mean"] == pytest.approx(want)
    assert l2["vector-s0"] != l2["vector-s1"]  # different seeds train different models
    monkeypatch.setattr(bench, "run_one", lambda *a, **k: pytest.fail("trained a kept run"))
    assert bench.main(argv)["summary"] == results["summary"]


def test_bad_seeds_are_one_line(bench, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main([str(tmp_path), "--seeds", "a,b"])
    assert exc.value.code == 2 and "--seeds" in capsys.readouterr().err
