"""2-process DDP on CPU (gloo) through `momworld train --devices 2`: replicas agree, and a run
stopped at step 2 and resumed with `--resume` ends with the uninterrupted run's weights on both
ranks (slow: three 2-process runs)."""

from __future__ import annotations

import json

import pytest
from train_helpers import make_data_folder, run_train, write_vocab

from momworld.model.planner import MomWorld
from momworld.training.replicas import state_digest

DDP = ("--devices", "2", "--accelerator", "cpu")
LONG = 600  # seconds: a guard against a hung rendezvous, generous for a shared machine


def _summary(out) -> dict:
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = make_data_folder(tmp_path_factory.mktemp("ddp-data"))
    write_vocab(folder / "vocab.npy")
    return folder


def test_two_cpu_replicas_end_with_identical_weights(data, tmp_path):
    out = tmp_path / "run"
    proc = run_train(data, out, "--devices", "2", "--accelerator", "cpu", "--max-steps", "3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["global_step"] == 3
    assert summary["samples"] == 3 * 4 * 2  # each replica takes its own batch of 4 a step
    digests = summary["replica_digests"]
    assert len(digests) == 2 and digests[0] == digests[1]
    exported = MomWorld.load(out / "checkpoints" / "last.safetensors")
    assert state_digest(exported)[:14] == digests[0]
    assert "trained to step 3" in proc.stdout and proc.stdout.count("trained to step") == 1


@pytest.mark.slow
def test_a_resumed_two_process_run_equals_the_uninterrupted_one(data, tmp_path):
    stopped, full = tmp_path / "stopped", tmp_path / "full"
    for args in ((stopped, "--max-steps", "2"), (stopped, "--max-steps", "4", "--resume"),
                 (full, "--max-steps", "4")):
        proc = run_train(data, args[0], *DDP, *args[1:], timeout=LONG)
        assert proc.returncode == 0, proc.stderr[-3000:]
    a, b = _summary(full), _summary(stopped)
    assert b["resumed_from"].endswith("last.ckpt") and not a.get("resumed_from")
    assert a["global_step"] == b["global_step"] == 4
    assert a["replica_digests"] == b["replica_digests"]  # bit-identical weights on both ranks
