"""Damaged, replaced and partial data: every reader names the file and says how to repair it."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data import integrity
from momworld.data.dataset import MomWorldDataset
from momworld.data.errors import DataError
from momworld.data.scene_io import SceneFileError, load_scene, save_scene
from momworld.data.target_build import build_target_cache
from momworld.data.target_cache import TargetCacheError
from momworld.model.example_inputs import arc_vocabulary
from scene_factories import synthetic_scene

TINY = preset_config("tiny")
DAMAGED = "scenes/net-a-000.npz"  # a training scene (net-c is the validation network)


def _copy(data_dir: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "data"
    shutil.copytree(data_dir, folder)
    return folder


def _truncate(path: Path) -> None:
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])


def _flip_byte(path: Path) -> None:
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # inside a compressed entry: the zip stays listable
    path.write_bytes(bytes(raw))


def _replace(path: Path) -> None:
    """A valid scene file with other content than the manifest recorded."""
    save_scene(synthetic_scene("net-a", 77), path)


DAMAGES = {"truncated": _truncate, "corrupt": _flip_byte, "replaced": _replace,
           "deleted": Path.unlink}


def _vocab_file(folder: Path) -> Path:
    path = folder.parent / "vocab.npy"
    vocab = arc_vocabulary(TINY.model.scorer.num_candidates, TINY.data.num_waypoints,
                           TINY.data.waypoint_interval)
    np.save(path, vocab.numpy().astype(np.float32))
    return path


def _checkpoint(folder: Path) -> Path:
    import torch

    from momworld.model.planner import MomWorld

    path = folder.parent / "model.safetensors"
    vocab = arc_vocabulary(TINY.model.scorer.num_candidates, TINY.data.num_waypoints,
                           TINY.data.waypoint_interval)
    torch.manual_seed(0)
    MomWorld(TINY, vocab).save(path)
    return path


COMMANDS = {
    "vocab": lambda d: ["vocab", str(d), "--size", "2", "--preset", "tiny",
                        "--out", str(d.parent / "out" / "v.npy")],
    "targets": lambda d: ["targets", str(d), "--vocab", str(_vocab_file(d)), "--preset", "tiny"],
    "train": lambda d: ["train", str(d), "--preset", "tiny", "--vocab", str(_vocab_file(d)),
                        "--out", str(d.parent / "out"), "--accelerator", "cpu"],
    "eval": lambda d: ["eval", str(d), "--checkpoint", str(_checkpoint(d)), "--split", "all",
                       "--no-pdm", "--out", str(d.parent / "out")],
}


def _run_cli(argv: list[str], monkeypatch, capsys) -> tuple[int, str]:
    from momworld.cli.main import main

    monkeypatch.setattr(sys, "argv", ["momworld", *argv])
    with pytest.raises(SystemExit) as info:
        main()
    return info.value.code, capsys.readouterr().err


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_names_a_damaged_scene_file(command, damage, data_dir, tmp_path,
                                                  monkeypatch, capsys):
    folder = _copy(data_dir, tmp_path)
    argv = COMMANDS[command](folder)
    DAMAGES[damage](folder / DAMAGED)
    code, err = _run_cli(argv, monkeypatch, capsys)
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert DAMAGED in err and "momworld generate" in err and "same arguments" in err
    assert not (tmp_path / "out").exists()  # refused before anything was written
    assert not (folder / "targets").exists()


@pytest.mark.parametrize("damage", ["truncated", "corrupt"])
def test_load_scene_names_an_unreadable_file(damage, tmp_path):
    path = tmp_path / "s.npz"
    save_scene(synthetic_scene("net-a", 1), path)
    DAMAGES[damage](path)
    with pytest.raises(SceneFileError, match="s.npz: truncated or corrupt.*momworld generate"):
        load_scene(path)


def test_a_replaced_scene_is_refused_even_after_it_was_verified(data_dir, tmp_path):
    folder = _copy(data_dir, tmp_path)
    MomWorldDataset(folder, TINY.data, "train")  # verified (and cached) as intact
    _replace(folder / DAMAGED)
    os.utime(folder / DAMAGED, ns=(1, 1))  # a new stamp even on a coarse clock
    with pytest.raises(SceneFileError, match="net-a-000.npz: content differs from the manifest"):
        MomWorldDataset(folder, TINY.data, "train")


def test_a_scene_changed_after_the_dataset_was_made_is_refused_on_load(data_dir, tmp_path):
    folder = _copy(data_dir, tmp_path)
    dataset = MomWorldDataset(folder, TINY.data, "train")
    _replace(folder / DAMAGED)
    os.utime(folder / DAMAGED, ns=(1, 1))
    with pytest.raises(SceneFileError, match="net-a-000.npz: content differs"):
        dataset.scene(0)


def test_each_file_is_hashed_once_per_process(data_dir, tmp_path, monkeypatch):
    folder = _copy(data_dir, tmp_path)
    hashed = []
    real = integrity._check
    monkeypatch.setattr(integrity, "_check", lambda p, *a: (hashed.append(Path(p).name),
                                                            real(p, *a)))
    first = MomWorldDataset(folder, TINY.data, "train")
    assert len(hashed) == len(first.entries) == 6
    second = MomWorldDataset(folder, TINY.data, "train")
    second.scene(0)
    assert len(hashed) == 6  # the same files, unchanged: not hashed again
    os.utime(folder / DAMAGED, ns=(1, 1))  # touched: hashed again (and still intact)
    MomWorldDataset(folder, TINY.data, "train")
    assert hashed[6:] == ["net-a-000.npz"]


def _zero_scorer(scene, t, vocab, interval):
    return np.zeros((len(vocab), 7))


@pytest.mark.parametrize("workers", [1, 2])
def test_targets_stops_cleanly_at_a_scene_damaged_during_the_run(workers, data_dir, tmp_path):
    folder = _copy(data_dir, tmp_path)
    cfg = TINY.data
    dataset = MomWorldDataset(folder, cfg, "train")
    vocab = arc_vocabulary(4, cfg.num_waypoints, cfg.waypoint_interval).numpy()
    integrity._VERIFIED.clear()  # as if verified long ago: the workers check again on load
    _truncate(folder / DAMAGED)
    with pytest.raises(TargetCacheError, match="net-a-000.npz.*momworld generate") as info:
        build_target_cache(dataset, vocab, workers=workers, shard_size=4, scorer=_zero_scorer)
    assert isinstance(info.value, DataError) and "Traceback" not in str(info.value)
    assert "finished shards are kept" in str(info.value)



def test_a_scene_damaged_after_the_checks_still_ends_in_one_line(data_dir, tmp_path,
                                                                 monkeypatch, capsys):
    """Damaged between the dataset's check and its loading: the entry point reports it."""
    import momworld.data.vocab as vocab_module

    folder = _copy(data_dir, tmp_path)
    real = vocab_module.ego_futures

    def damaging(dataset):
        integrity._VERIFIED.clear()
        _flip_byte(folder / DAMAGED)
        return real(dataset)

    monkeypatch.setattr(vocab_module, "ego_futures", damaging)
    code, err = _run_cli(COMMANDS["vocab"](folder), monkeypatch, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert DAMAGED in err and "momworld generate" in err


def test_a_damaged_scene_in_a_dataloader_worker_stays_one_line(data_dir, tmp_path):
    from torch.utils.data import DataLoader

    from momworld.data.collate import collate

    folder = _copy(data_dir, tmp_path)
    dataset = MomWorldDataset(folder, TINY.data, "train")
    integrity._VERIFIED.clear()
    _truncate(folder / DAMAGED)
    loader = DataLoader(dataset, batch_size=2, num_workers=1, collate_fn=collate)
    with pytest.raises(SceneFileError) as info:
        next(iter(loader))
    message = str(info.value)
    assert len(message.splitlines()) == 1 and "Traceback" not in message, message
    assert message.startswith(str(folder / DAMAGED)) and "momworld generate" in message
