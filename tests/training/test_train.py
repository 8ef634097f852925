"""`momworld train` in-process: outputs, exact resume, and clear errors for bad input."""

from __future__ import annotations

import csv
import json
import sys

import pytest
import torch
from train_helpers import make_data_folder, write_vocab

from momworld.config import preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.model.io import CheckpointError
from momworld.model.planner import MomWorld
from momworld.training.checkpoint import read_meta
from momworld.training.replicas import state_digest
from momworld.training.run import TrainError, TrainRequest, train
from momworld.training.run_folder import file_sha256


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = make_data_folder(tmp_path_factory.mktemp("train-data"))
    write_vocab(folder / "vocab.npy")
    return folder


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # same summation order in every run; fast on a shared machine
    yield
    torch.set_num_threads(before)


def _train(data, out, **kw) -> object:
    kw.setdefault("overrides", ("train.checkpoint_every_steps=4",))
    return train(TrainRequest(data=data, out=out, preset="tiny", accelerator="cpu",
                              progress=False, **kw))


def test_run_writes_checkpoints_logs_and_summary(data, tmp_path):
    out = tmp_path / "run"
    result = _train(data, out, max_steps=10)  # 8 steps an epoch: crosses one validation
    train_samples = len(MomWorldDataset(data, preset_config("tiny").data, split="train"))
    assert result.global_step == 10 and train_samples == 30
    assert result.samples == train_samples + 2 * 4
    # validated at the epoch end (step 8) and, as it stops between validations, at step 10
    assert result.best_val_loss is not None and result.best_step in (8, 10)
    ck = out / "checkpoints"
    for name in ("last", "best"):
        for suffix in (".ckpt", ".safetensors", ".json", ".meta.json"):
            assert (ck / f"{name}{suffix}").is_file(), f"{name}{suffix}"
    meta = read_meta(ck / "last.safetensors")
    assert meta["global_step"] == 10 and meta["preset"] == "tiny"
    assert meta["vocab"]["sha256"] == file_sha256(data / "vocab.npy")
    model = MomWorld.load(ck / "last.safetensors")
    assert state_digest(model)[:14] == result.replica_digests[0]
    assert read_meta(ck / "best.ckpt")["global_step"] == result.best_step
    with (out / "csv" / "version_0" / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for term in ("train/loss_step", "train/percep_step", "train/world_step", "train/moflow_step",
                 "val/loss", "val/plan"):
        assert term in rows[0]
    # the epoch-end validation after step 8 (logged at index 7), the final one at step 10
    assert sorted(int(r["step"]) for r in rows if r["val/loss"]) == [7, 10]
    assert list((out / "tensorboard").rglob("events.out.tfevents.*"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["global_step"] == 10 and summary["samples_per_second"] > 0
    assert "samples/s" in result.summary_line() and "best val loss" in result.summary_line()


def test_stopped_and_resumed_run_matches_an_uninterrupted_one(data, tmp_path):
    full = _train(data, tmp_path / "full", max_steps=11)
    part = _train(data, tmp_path / "part", max_steps=5)  # stops mid-epoch 0
    assert part.global_step == 5
    resumed = _train(data, tmp_path / "part", max_steps=11, resume=True)
    assert resumed.global_step == full.global_step == 11
    assert resumed.resumed_from.endswith("last.ckpt")
    assert resumed.samples == 5 * 4 + 2  # steps 6..11; step 8 ends epoch 0 with 30 % 4 = 2
    assert resumed.replica_digests == full.replica_digests  # bit-identical weights
    assert resumed.best_val_loss == full.best_val_loss


def test_missing_data_folder_is_a_train_error(tmp_path):
    with pytest.raises(TrainError, match="no such data folder"):
        _train(tmp_path / "nope", tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_vocabulary_of_another_preset_is_refused(data, tmp_path):
    bad = write_vocab(tmp_path / "nuscenes.npy", preset="nuscenes-6s")
    with pytest.raises(TrainError, match="T=12 waypoints, but data.num_waypoints is 6"):
        _train(data, tmp_path / "run", vocab=bad)
    assert not (tmp_path / "run").exists()


def test_checkpoint_of_another_config_is_refused(data, tmp_path):
    out = tmp_path / "run"
    _train(data, out, max_steps=2)
    with pytest.raises(TrainError, match=r"different run.*model.dim \(32 there, 64 here\)"):
        _train(data, out, max_steps=4, resume=True,
               overrides=("train.checkpoint_every_steps=4", "model.dim=64"))
    other = MomWorld.load(out / "checkpoints" / "last.safetensors").config
    with pytest.raises(CheckpointError, match="another config"):
        MomWorld.load(out / "checkpoints" / "last.safetensors", preset_config("sumo-6s"))
    assert other.model.dim == 32


def test_cli_reports_bad_input_on_one_line(tmp_path, monkeypatch, capsys):
    from momworld.cli.main import main

    monkeypatch.setattr(sys, "argv", ["momworld", "train", str(tmp_path / "missing"),
                                      "--preset", "tiny", "--out", str(tmp_path / "run")])
    with pytest.raises(SystemExit) as info:
        main()
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.strip().endswith("missing: no such data folder") and len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_lr_factor_warms_up_then_decays_by_cosine():
    from momworld.training.module import lr_factor

    f = lr_factor("cosine", 4, 20)
    assert [f(s) for s in range(4)] == [0.25, 0.5, 0.75, 1.0]
    assert f(12) == pytest.approx(0.5) and f(20) == pytest.approx(0.0) and f(30) == 0.0
    assert all(f(s) >= f(s + 1) for s in range(4, 25))
    g = lr_factor("constant", 2, 20)
    assert [g(s) for s in (0, 1, 2, 19)] == [0.5, 1.0, 1.0, 1.0]


def test_cosine_schedule_reaches_zero_at_the_last_step_with_per_part_rates(data, tmp_path):
    out = tmp_path / "run"
    _train(data, out, max_steps=10, overrides=("train.checkpoint_every_steps=4",
                                               "train.lr_schedule=cosine",
                                               "train.warmup_steps=2", "train.lr=1e-3",
                                               "model.flow.lr_scale=5"))
    state = torch.load(out / "checkpoints" / "last.ckpt", weights_only=False)
    (sched,) = state["lr_schedulers"]
    assert sched["last_epoch"] == 10
    lrs = [g["lr"] for g in state["optimizer_states"][0]["param_groups"]]
    assert len(lrs) >= 2 and max(lrs) == pytest.approx(0.0, abs=1e-12)
    assert sched["base_lrs"][0] == pytest.approx(1e-3) and max(sched["base_lrs"]) == pytest.approx(5e-3)


def test_unknown_lr_schedule_is_refused():
    from momworld.config import ConfigError

    with pytest.raises(ConfigError, match="train.lr_schedule"):
        preset_config("tiny", ["train.lr_schedule=linear"])


def test_bf16_mixed_on_a_cpu_without_native_bf16_warns_on_one_line(data, tmp_path, monkeypatch,
                                                                    capsys):
    from momworld.model import precision
    from momworld.training.run import precision_warning

    monkeypatch.setattr(precision, "cpu_has_fast_bf16", lambda: True)
    assert precision_warning("bf16-mixed", "cpu") is None
    monkeypatch.setattr(precision, "cpu_has_fast_bf16", lambda: False)
    for setting, accelerator in (("auto", "cpu"), ("32", "cpu"), ("bf16-mixed", "gpu")):
        assert precision_warning(setting, accelerator) is None
    _train(data, tmp_path / "run", max_steps=1, overrides=("train.precision=bf16-mixed",))
    lines = [line for line in capsys.readouterr().err.splitlines() if "bf16" in line]
    assert len(lines) == 1 and lines[0].startswith("warning: train.precision=bf16-mixed")
    assert "emulated" in lines[0] and "train.precision=32" in lines[0]
