"""Resume after a kill: `momworld train` SIGKILLed mid-epoch, then `--resume`, ends where an
uninterrupted run ends (same step count, bit-identical weights, and the same metrics log: the
rows logged before the kill are on disk, the resumed run continues that log without repeating
a step, and the epoch means cover the whole epoch). About 15 s: three processes;
test_train.py has the in-process stop-and-resume check."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import time

from train_helpers import make_data_folder, run_train, train_cmd, train_env, write_vocab

STEPS = ("--max-steps", "20", "--set", "train.checkpoint_every_steps=3")
LOG = ("csv", "version_0", "metrics.csv")  # step rows every 8 steps (one epoch), epoch rows


def _rows(run) -> list[dict[str, str]]:
    with run.joinpath(*LOG).open(newline="") as fh:
        return list(csv.DictReader(fh))


def _step(meta) -> int:
    try:
        return json.loads(meta.read_text())["global_step"]
    except (OSError, ValueError, KeyError):
        return 0


def test_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    data = make_data_folder(tmp_path / "data")
    write_vocab(data / "vocab.npy")
    full = subprocess.Popen(train_cmd(data, tmp_path / "full", *STEPS), env=train_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed = subprocess.Popen(train_cmd(data, tmp_path / "killed", *STEPS), env=train_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    meta = tmp_path / "killed" / "checkpoints" / "last.meta.json"
    deadline = time.monotonic() + 120
    while _step(meta) < 9 and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert killed.returncode == -signal.SIGKILL, "finished before it could be killed"
    step_at_kill = _step(meta)
    assert 8 < step_at_kill < 16  # mid-epoch 1 (8 steps an epoch)
    assert not (tmp_path / "killed" / "summary.json").exists()
    logged = _rows(tmp_path / "killed")  # epoch 0's rows reached the disk before the kill
    assert {r["step"] for r in logged} >= {"7"} and any(r["train/loss_epoch"] for r in logged)

    proc = run_train(data, tmp_path / "killed", *STEPS, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert full.wait(timeout=120) == 0
    a = json.loads((tmp_path / "full" / "summary.json").read_text())
    b = json.loads((tmp_path / "killed" / "summary.json").read_text())
    assert b["resumed_from"].endswith("last.ckpt")
    assert a["global_step"] == b["global_step"] == 20
    assert a["replica_digests"] == b["replica_digests"]
    assert a["best_val_loss"] == b["best_val_loss"]
    assert sorted(p.name for p in (tmp_path / "killed" / "csv").iterdir()) == ["version_0"]
    full_rows, resumed_rows = _rows(tmp_path / "full"), _rows(tmp_path / "killed")
    assert [r["step"] for r in resumed_rows] == [r["step"] for r in full_rows]  # none twice
    assert resumed_rows == full_rows  # epoch 1's means cover the steps before the kill too
