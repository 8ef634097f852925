"""Target cache shards follow their scenes' content, and damaged shards are found and redone."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import read_manifest, write_manifest
from momworld.data.scene_io import save_scene
from momworld.data.target_build import build_target_cache
from momworld.data.target_cache import SPEC_NAME, TargetCache, TargetCacheError, cache_folder
from momworld.data.target_shards import shard_paths
from momworld.model.example_inputs import arc_vocabulary
from scene_factories import synthetic_scene

CFG = preset_config("tiny").data
SHARD = 4


def _speed_scorer(scene, t, vocab, interval):
    """Depends on the scene's content: the ego speed at t, squashed into [0, 1]."""
    value = np.tanh(abs(float(scene.ego.speed[t])) / 10.0)
    return np.full((len(vocab), 7), value)


@pytest.fixture()
def world(data_dir, tmp_path):
    folder = tmp_path / "data"
    shutil.copytree(data_dir, folder)
    vocab = arc_vocabulary(3, CFG.num_waypoints, CFG.waypoint_interval).numpy()
    dataset = MomWorldDataset(folder, CFG, "train")
    report = build_target_cache(dataset, vocab, shard_size=SHARD, scorer=_speed_scorer)
    assert report.shards_done >= 3
    return folder, vocab


def _shards_of_scene(dataset, scene_index: int) -> set[int]:
    return {i // SHARD for i in range(len(dataset)) if dataset.sample_key(i)[0] == scene_index}


def test_a_regenerated_scene_invalidates_only_its_shards(world):
    folder, vocab = world
    manifest = read_manifest(folder)
    entry = manifest.scenes[0]
    scene = synthetic_scene(entry.network, 55, entry.frames, ego_speed=3.0)  # other content
    scene.metadata.scene_id = entry.scene_id
    entry.sha256 = hashlib.sha256(save_scene(scene, folder / entry.file)).hexdigest()
    write_manifest(folder, manifest)
    dataset = MomWorldDataset(folder, CFG, "train")
    touched = _shards_of_scene(dataset, 0)
    total = -(-len(dataset) // SHARD)
    assert 0 < len(touched) < total
    with pytest.raises(TargetCacheError, match="scenes changed since.*momworld targets"):
        TargetCache(folder, vocab, dataset)
    again = build_target_cache(dataset, vocab, shard_size=SHARD, scorer=_speed_scorer)
    assert (again.shards_done, again.shards_skipped) == (len(touched), total - len(touched))
    assert again.shards_stale == len(touched) and "stale or damaged" in again.summary()
    cache = TargetCache(folder, vocab, dataset)
    for i in range(len(dataset)):
        scene_index, t = dataset.sample_key(i)
        expected = _speed_scorer(dataset.scene(scene_index), t, vocab, 0.5)
        np.testing.assert_allclose(cache(i), expected, atol=0.5 / 254 + 1e-6)


def test_a_truncated_shard_is_named_by_the_reader_and_recomputed_by_targets(world):
    folder, vocab = world
    path = shard_paths(cache_folder(folder, vocab), 1)["scores"]
    good = path.read_bytes()
    path.write_bytes(good[:-5])
    dataset = MomWorldDataset(folder, CFG, "train")
    with pytest.raises(TargetCacheError, match=r"shard-00001.scores.npy: truncated.*"
                                               r"rerun `momworld targets`"):
        TargetCache(folder, vocab, dataset)
    again = build_target_cache(dataset, vocab, shard_size=SHARD, scorer=_speed_scorer)
    assert (again.shards_done, again.shards_stale) == (1, 1)
    assert path.read_bytes() == good
    TargetCache(folder, vocab, dataset)(SHARD)  # readable again


@pytest.mark.parametrize("damage", ["garbage", "wrong shape"])
def test_a_damaged_shard_array_is_recomputed(damage, world):
    folder, vocab = world
    path = shard_paths(cache_folder(folder, vocab), 0)["imitation"]
    if damage == "garbage":
        path.write_bytes(b"not numpy")
    else:
        np.save(path, np.zeros((SHARD, len(vocab) + 1), np.float16))
    dataset = MomWorldDataset(folder, CFG, "train")
    with pytest.raises(TargetCacheError, match="shard-00000.imitation.npy"):
        TargetCache(folder, vocab, dataset)
    again = build_target_cache(dataset, vocab, shard_size=SHARD, scorer=_speed_scorer)
    assert (again.shards_done, again.shards_stale) == (1, 1)
    TargetCache(folder, vocab, dataset)


def test_a_cache_of_the_older_format_is_rebuilt_not_refused(world):
    folder, vocab = world
    out = cache_folder(folder, vocab)
    spec = json.loads((out / SPEC_NAME).read_text())
    spec["format_version"] = 1
    del spec["shard_keys"]
    (out / SPEC_NAME).write_text(json.dumps(spec))
    for done in out.glob("*.done.json"):
        marker = json.loads(done.read_text())
        del marker["samples_sha256"]
        done.write_text(json.dumps(marker))
    dataset = MomWorldDataset(folder, CFG, "train")
    with pytest.raises(TargetCacheError, match="format version 1.*momworld targets"):
        TargetCache(folder, vocab, dataset)
    again = build_target_cache(dataset, vocab, shard_size=SHARD, scorer=_speed_scorer)
    assert again.shards_skipped == 0 and again.shards_done == again.shards_stale
    TargetCache(folder, vocab, dataset)


def test_shards_of_a_shorter_sample_list_are_removed(world):
    folder, vocab = world
    manifest = read_manifest(folder)
    manifest.scenes = [e for e in manifest.scenes if not e.scene_id.startswith("net-d")]
    write_manifest(folder, manifest)
    dataset = MomWorldDataset(folder, CFG, "train")
    build_target_cache(dataset, vocab, shard_size=SHARD, scorer=_speed_scorer)
    out = cache_folder(folder, vocab)
    shards = {int(p.name[6:11]) for p in Path(out).glob("shard-*")}
    assert shards == set(range(-(-len(dataset) // SHARD)))
    TargetCache(folder, vocab, dataset)


def test_train_names_a_truncated_shard_before_training(data_dir, tmp_path, monkeypatch, capsys):
    import sys

    from momworld.cli.main import main

    folder = tmp_path / "data"
    shutil.copytree(data_dir, folder)
    tiny = preset_config("tiny")
    vocab = arc_vocabulary(tiny.model.scorer.num_candidates, CFG.num_waypoints,
                           CFG.waypoint_interval).numpy()
    np.save(folder / "vocab.npy", vocab)
    build_target_cache(MomWorldDataset(folder, CFG, "train"), vocab, shard_size=SHARD,
                       scorer=_speed_scorer)
    path = shard_paths(cache_folder(folder, vocab), 2)["scores"]
    path.write_bytes(path.read_bytes()[:-50])
    monkeypatch.setattr(sys, "argv", ["momworld", "train", str(folder), "--preset", "tiny",
                                      "--out", str(tmp_path / "run"), "--accelerator", "cpu"])
    with pytest.raises(SystemExit) as info:
        main()
    err = capsys.readouterr().err
    assert info.value.code == 2 and len(err.strip().splitlines()) == 1, err
    assert "shard-00002.scores.npy: truncated" in err and "momworld targets" in err
    assert not (tmp_path / "run").exists()
