"""Target cache rows follow their samples: when samples are added in front of the others (as
`momworld aggregate` does: its scenes sort before the expert's), every shard after the first
insertion holds other samples, yet only the new samples are scored."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from momworld.config import preset_config
from momworld.data.dataset import MomWorldDataset
from momworld.data.manifest import SceneEntry, read_manifest, write_manifest
from momworld.data.scene_io import save_scene
from momworld.data.target_build import build_target_cache, reusable_rows
from momworld.data.target_cache import TargetCache, cache_folder
from momworld.data.target_shards import shard_paths
from momworld.model.example_inputs import arc_vocabulary
from scene_factories import synthetic_scene

CFG = preset_config("tiny").data
SHARD = 4


class CountingScorer:
    """The ego speed at t squashed into [0, 1], per entry a little apart; counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, scene, t, vocab, interval):
        self.calls += 1
        value = np.tanh(abs(float(scene.ego.speed[t])) / 10.0)
        return np.clip(value + 0.01 * np.arange(len(vocab))[:, None] * np.ones(7), 0, 1)


def _add_scenes_in_front(folder, count: int, network: str) -> int:
    """Add `count` scenes whose ids sort before every other one; returns their samples."""
    manifest = read_manifest(folder)
    for k in range(count):
        scene = synthetic_scene(network, 70 + k)
        scene.metadata.scene_id = f"a-new-{k:03d}"
        rel = f"scenes/{scene.metadata.scene_id}.npz"
        data = save_scene(scene, folder / rel)
        manifest.scenes.append(SceneEntry(scene.metadata.scene_id, rel, network,
                                          scene.num_steps, hashlib.sha256(data).hexdigest(),
                                          70 + k, 6.0))
    write_manifest(folder, manifest)
    dataset = MomWorldDataset(folder, CFG, "train")
    return sum(1 for i in range(len(dataset))
               if dataset.entries[dataset.sample_key(i)[0]].scene_id.startswith("a-new-"))


@pytest.fixture()
def world(data_dir, tmp_path):
    folder = tmp_path / "data"
    shutil.copytree(data_dir, folder)
    vocab = arc_vocabulary(3, CFG.num_waypoints, CFG.waypoint_interval).numpy()
    build_target_cache(MomWorldDataset(folder, CFG, "train"), vocab, shard_size=SHARD,
                       scorer=CountingScorer())
    return folder, vocab


def _rows(folder, vocab):
    dataset = MomWorldDataset(folder, CFG, "train")
    cache = TargetCache(folder, vocab, dataset)
    return [(cache(i), cache.imitation_distance(i)) for i in range(len(dataset))]


def test_samples_added_in_front_score_only_the_new_ones(world, tmp_path):
    folder, vocab = world
    before = len(MomWorldDataset(folder, CFG, "train"))
    network = MomWorldDataset(folder, CFG, "train").entries[0].network  # a training network
    new = _add_scenes_in_front(folder, 2, network)
    dataset = MomWorldDataset(folder, CFG, "train")
    assert len(dataset) == before + new and new > SHARD
    scorer = CountingScorer()
    report = build_target_cache(dataset, vocab, shard_size=SHARD, scorer=scorer)
    # every shard moved, so every one was redone, but only the new samples were scored
    assert report.shards_done == -(-len(dataset) // SHARD) and report.shards_skipped == 0
    assert scorer.calls == report.samples == new
    assert report.reused == before and "reused from earlier shards" in report.summary()
    # the same rows as a cache built from nothing
    fresh = tmp_path / "fresh"
    shutil.copytree(folder, fresh, ignore=shutil.ignore_patterns("targets"))
    build_target_cache(MomWorldDataset(fresh, CFG, "train"), vocab, shard_size=SHARD,
                       scorer=CountingScorer())
    for (s, m), (s2, m2) in zip(_rows(folder, vocab), _rows(fresh, vocab)):
        np.testing.assert_array_equal(s, s2)
        np.testing.assert_array_equal(m, m2)


def test_a_shard_whose_arrays_do_not_match_its_marker_is_not_reused(world):
    folder, vocab = world
    cache = cache_folder(folder, vocab)
    paths = shard_paths(cache, 0)
    marker = json.loads(paths["done"].read_text())
    assert len(marker["samples"]) == SHARD and marker["rows_sha256"]
    assert len(reusable_rows(cache, len(vocab))) == len(MomWorldDataset(folder, CFG, "train"))
    # arrays replaced after the marker was written (e.g. a run killed between the two)
    scores = np.load(paths["scores"])
    np.save(paths["scores"], (scores + 1).astype(np.uint8))
    rows = reusable_rows(cache, len(vocab))
    assert not set(marker["samples"]) & set(rows)
    network = MomWorldDataset(folder, CFG, "train").entries[0].network
    new = _add_scenes_in_front(folder, 1, network)
    scorer = CountingScorer()
    build_target_cache(MomWorldDataset(folder, CFG, "train"), vocab, shard_size=SHARD,
                       scorer=scorer)
    assert scorer.calls == new + SHARD  # the new samples and the tampered shard's


def test_markers_written_before_they_listed_samples_learn_them_on_the_next_run(world):
    folder, vocab = world
    cache = cache_folder(folder, vocab)
    for done in cache.glob("shard-*.done.json"):  # as an older momworld wrote them
        marker = json.loads(done.read_text())
        done.write_text(json.dumps({k: marker[k] for k in ("start", "stop", "samples_sha256")}))
    assert reusable_rows(cache, len(vocab)) == {}
    dataset = MomWorldDataset(folder, CFG, "train")
    report = build_target_cache(dataset, vocab, shard_size=SHARD, scorer=CountingScorer())
    assert report.samples == 0 and report.shards_skipped == -(-len(dataset) // SHARD)
    assert len(reusable_rows(cache, len(vocab))) == len(dataset)
