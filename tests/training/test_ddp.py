"""2-process DDP on CPU (gloo) through `momworld train --devices 2`: replicas agree, and a run
stopped at step 2 and resumed with `--resume` ends with the uninterrupted run's weights on both
ranks. Three 2-process runs of 4 or 2 steps on the tiny preset and world (~10 s of CPU each;
the uninterrupted run serves both tests)."""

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


def _train(data, out, *args):
    proc = run_train(data, out, *DDP, *args, timeout=LONG)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = make_data_folder(tmp_path_factory.mktemp("ddp-data"))
    write_vocab(folder / "vocab.npy")
    return folder


@pytest.fixture(scope="module")
def uninterrupted(data, tmp_path_factory):
    """A 4-step 2-process run: (its folder, the command's stdout)."""
    out = tmp_path_factory.mktemp("ddp-full") / "run"
    return out, _train(data, out, "--max-steps", "4").stdout


def test_two_cpu_replicas_end_with_identical_weights(uninterrupted):
    out, stdout = uninterrupted
    summary = _summary(out)
    assert summary["world_size"] == 2 and summary["global_step"] == 4
    # each replica takes its own half of the 30 training samples, in batches of 4, 4, 4, 3
    assert summary["samples"] == 30
    digests = summary["replica_digests"]
    assert len(digests) == 2 and digests[0] == digests[1]
    exported = MomWorld.load(out / "checkpoints" / "last.safetensors")
    assert state_digest(exported)[:14] == digests[0]
    assert "trained to step 4" in stdout and stdout.count("trained to step") == 1


def test_a_resumed_two_process_run_equals_the_uninterrupted_one(data, uninterrupted, tmp_path):
    stopped = tmp_path / "stopped"
    _train(data, stopped, "--max-steps", "2")
    assert _summary(stopped)["global_step"] == 2
    _train(data, stopped, "--max-steps", "4", "--resume")  # both ranks load last.ckpt
    a, b = _summary(uninterrupted[0]), _summary(stopped)
    assert b["resumed_from"].endswith("last.ckpt") and not a.get("resumed_from")
    assert a["global_step"] == b["global_step"] == 4 and b["world_size"] == 2
    assert a["replica_digests"] == b["replica_digests"]  # bit-identical weights on both ranks
    assert a["replica_digests"][0] == a["replica_digests"][1]
