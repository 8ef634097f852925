"""Resume after a kill: `momworld train` SIGKILLed mid-epoch, then `--resume`, ends where an
uninterrupted run ends (same step count, bit-identical weights). About 15 s: three
processes; test_train.py has the in-process stop-and-resume check."""

from __future__ import annotations

import json
import signal
import subprocess
import time

from train_helpers import make_data_folder, run_train, train_cmd, train_env, write_vocab

STEPS = ("--max-steps", "20", "--set", "train.checkpoint_every_steps=3")


def test_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    data = make_data_folder(tmp_path / "data")
    write_vocab(data / "vocab.npy")
    full = subprocess.Popen(train_cmd(data, tmp_path / "full", *STEPS), env=train_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed = subprocess.Popen(train_cmd(data, tmp_path / "killed", *STEPS), env=train_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = tmp_path / "killed" / "checkpoints" / "last.meta.json"
    deadline = time.monotonic() + 120
    while not first.exists() and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert killed.returncode == -signal.SIGKILL, "finished before it could be killed"
    step_at_kill = json.loads(first.read_text())["global_step"]
    assert 0 < step_at_kill < 8  # mid-epoch 0 (8 steps an epoch)
    assert not (tmp_path / "killed" / "summary.json").exists()

    proc = run_train(data, tmp_path / "killed", *STEPS, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert full.wait(timeout=120) == 0
    a = json.loads((tmp_path / "full" / "summary.json").read_text())
    b = json.loads((tmp_path / "killed" / "summary.json").read_text())
    assert b["resumed_from"].endswith("last.ckpt")
    assert a["global_step"] == b["global_step"] == 20
    assert a["replica_digests"] == b["replica_digests"]
    assert a["best_val_loss"] == b["best_val_loss"]
