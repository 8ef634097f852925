"""The PDM scoring convention of the cached targets is part of every shard key."""

from __future__ import annotations

import momworld.data.target_cache as target_cache
from momworld.config import preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.data.target_cache import CacheSpec
from momworld.model.example_inputs import arc_vocabulary

CFG = preset_config("tiny").data


def test_another_scoring_convention_changes_every_shard_key(data_dir, monkeypatch):
    vocab = arc_vocabulary(3, CFG.num_waypoints, CFG.waypoint_interval).numpy()
    dataset = MomWorldDataset(data_dir, CFG, "train")
    navsim = CacheSpec.for_dataset(dataset, vocab, shard_size=4)
    monkeypatch.setattr(target_cache, "TARGET_CONVENTION", "momworld")
    other = CacheSpec.for_dataset(dataset, vocab, shard_size=4)
    assert len(navsim.shard_keys) == len(other.shard_keys) > 0
    assert not set(navsim.shard_keys) & set(other.shard_keys)
    assert navsim.samples_sha256 == other.samples_sha256  # the samples themselves are the same
