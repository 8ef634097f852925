"""Which checkpoint a run folder resolves to: `best` only when it was selected on training
networks, never by validation loss on the held-out networks every evaluator reports."""

import json

import pytest

from momworld.model.io import CheckpointError, checkpoint_of


def _run(tmp_path, select_networks, names=("best", "last")):
    run = tmp_path / f"run-{select_networks}"
    (run / "checkpoints").mkdir(parents=True)
    for name in names:
        (run / "checkpoints" / f"{name}.safetensors").write_bytes(b"")
    config = {"train": {"select_networks": select_networks}}
    (run / "run.json").write_text(json.dumps({"config": config}))
    return run


def test_run_validated_on_the_val_split_resolves_to_last(tmp_path):
    run = _run(tmp_path, 0)
    assert checkpoint_of(run) == run / "checkpoints" / "last.safetensors"


def test_run_with_a_selection_split_resolves_to_best(tmp_path):
    run = _run(tmp_path, 2)
    assert checkpoint_of(run) == run / "checkpoints" / "best.safetensors"
    (run / "checkpoints" / "best.safetensors").unlink()
    assert checkpoint_of(run) == run / "checkpoints" / "last.safetensors"


def test_run_without_run_json_does_not_pick_best(tmp_path):
    run = _run(tmp_path, 3)
    (run / "run.json").unlink()
    assert checkpoint_of(run) == run / "checkpoints" / "last.safetensors"


def test_val_split_run_with_only_best_is_refused_by_name(tmp_path):
    run = _run(tmp_path, 0, names=("best",))
    with pytest.raises(CheckpointError, match="no checkpoints/last.safetensors"):
        checkpoint_of(run)
    best = run / "checkpoints" / "best.safetensors"
    assert checkpoint_of(best) == best  # naming the file still loads it
