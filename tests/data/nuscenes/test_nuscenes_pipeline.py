"""Every command after `convert` runs on converted nuScenes scenes unchanged (slow: a SUMO
world through the nuScenes layout, then vocab, targets, a few training steps and eval)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from momworld.cli.main import app
from momworld.data.sumo.generate import GenerateConfig, generate


@pytest.mark.slow
def test_convert_vocab_targets_train_eval(tmp_path):
    world, root, data = tmp_path / "world", tmp_path / "nuscenes", tmp_path / "data"
    generate(GenerateConfig(out=world, scenes=4, seconds=30.0, networks=2, workers=2,
                            warmup=10.0, seed=1))
    vocab, run = tmp_path / "vocab.npy", tmp_path / "run"
    steps = [["export", "nuscenes", str(world), "--out", str(root)],
             ["convert", "nuscenes", "--dataroot", str(root), "--out", str(data)],
             ["vocab", str(data), "--size", "16", "--out", str(vocab)],
             ["targets", str(data), "--vocab", str(vocab), "--workers", "1"],
             ["train", str(data), "--preset", "tiny", "--set", "data.num_waypoints=12",
              "--set", "data.rollout_steps=12", "--set", "model.scorer.num_candidates=16",
              "--vocab", str(vocab), "--out", str(run), "--max-steps", "2", "--no-progress"],
             ["eval", str(data), "--checkpoint", str(run), "--split", "val", "--out",
              str(tmp_path / "eval")]]
    runner = CliRunner()
    for argv in steps:
        result = runner.invoke(app, argv)
        assert result.exit_code == 0, f"{argv[0]}: {result.output[-2000:]}"
    assert "(uniad)" in result.output and "(stp3)" in result.output
    assert "Turning subset" in result.output
